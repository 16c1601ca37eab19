//! The geometry every compute path shares: frames, anchors, radii and radius retrieval
//! (docs/model.md, "Frames" and iteration steps 1-3), and the per-scene spatial index that answers
//! retrieval exactly as the linear scan does (`lane_index`; the GPU path's order-keeping box
//! hierarchy, `lane_boxes`). Retrieval is decided in f32 exactly
//! as the official code decides it: trajectories stay f32, the scene-frame transform and every
//! distance are f32, the test is a strict `<`. The joint model's pair geometry (`pairs`, the
//! closest step of two agents of one world) is decided the same way.

mod lane_boxes;
mod lane_index;
mod pairs;

pub use lane_boxes::{
    BOX_CHUNK, BOX_MARGIN, BOX_SLACK, LaneBox, LaneBoxes, WalkCost, box_may_hold,
};
pub use lane_index::LaneIndex;
pub use pairs::{PairGeometry, closest_step, pair_geometry, squared_distance, step_displacement};

use crate::model::ModelConfig;

/// A mode's trajectory `[T, 2]` (agent frame) moved to the scene frame: `R(phi) y + o`.
pub fn to_scene_frame(mode_traj: &[f32], origin: [f32; 2], heading: f32) -> Vec<[f32; 2]> {
    let (s, c) = heading.sin_cos();
    mode_traj
        .chunks_exact(2)
        .map(|p| {
            [
                p[0] * c - p[1] * s + origin[0],
                p[0] * s + p[1] * c + origin[1],
            ]
        })
        .collect()
}

/// Path length of a mode's trajectory `[T, 2]`, starting from the agent at the origin.
pub fn path_length(mode_traj: &[f32]) -> f32 {
    let mut prev = [0.0f32, 0.0];
    let mut total = 0.0f32;
    for p in mode_traj.chunks_exact(2) {
        total += distance([p[0], p[1]], prev);
        prev = [p[0], p[1]];
    }
    total
}

/// Euclidean distance in f32.
pub fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// An anchor: a point of the scene-frame trajectory and the heading of the step that reaches it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub position: [f32; 2],
    /// `atan2` of the last displacement, radians.
    pub heading: f32,
}

/// Segment `segment`'s anchor on a scene-frame trajectory.
pub fn anchor(scene_traj: &[[f32; 2]], config: &ModelConfig, segment: usize) -> Anchor {
    let e = config.segment_end(segment);
    let (p, q) = (scene_traj[e], scene_traj[e - 1]);
    Anchor {
        position: p,
        heading: (p[1] - q[1]).atan2(p[0] - q[0]),
    }
}

/// Indices (into `positions`) of every point strictly closer than `radius` to `centre`.
pub fn neighbours(positions: &[[f32; 2]], centre: [f32; 2], radius: f32) -> Vec<usize> {
    let mut found = Vec::new();
    neighbours_into(positions, centre, radius, 0, &mut found);
    found.into_iter().map(|j| j as usize).collect()
}

/// `neighbours`, writing `first + index` into `out` (cleared first): the one definition of
/// retrieval every CPU path shares, so their neighbour sets agree exactly.
pub fn neighbours_into(
    positions: &[[f32; 2]],
    centre: [f32; 2],
    radius: f32,
    first: usize,
    out: &mut Vec<u32>,
) {
    out.clear();
    for (j, p) in positions.iter().enumerate() {
        if distance(*p, centre) < radius {
            out.push((first + j) as u32);
        }
    }
}

/// Rotates `v` by `-theta`, from the scene frame into a frame whose x axis points along `theta`.
pub fn rotate_into(v: [f64; 2], theta: f32) -> [f64; 2] {
    let (s, c) = f64::from(theta).sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_frame_rotates_then_translates() {
        let p = to_scene_frame(
            &[1.0, 0.0, 0.0, 2.0],
            [10.0, 5.0],
            std::f32::consts::FRAC_PI_2,
        );
        assert!((p[0][0] - 10.0).abs() < 1e-6 && (p[0][1] - 6.0).abs() < 1e-6);
        assert!((p[1][0] - 8.0).abs() < 1e-6 && (p[1][1] - 5.0).abs() < 1e-6);
    }

    #[test]
    fn path_length_starts_at_the_agent() {
        assert_eq!(path_length(&[3.0, 4.0, 3.0, 5.0]), 6.0);
    }

    #[test]
    fn retrieval_is_strict() {
        let pts = [[1.0, 0.0], [2.0, 0.0], [0.0, 1.999], [3.0, 3.0]];
        assert_eq!(neighbours(&pts, [0.0, 0.0], 2.0), vec![0, 2]);
    }

    #[test]
    fn rotate_into_aligns_the_heading_with_x() {
        let v = rotate_into([0.0, 1.0], std::f32::consts::FRAC_PI_2);
        assert!((v[0] - 1.0).abs() < 1e-7 && v[1].abs() < 1e-7);
    }
}
