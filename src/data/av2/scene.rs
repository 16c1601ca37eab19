//! One Argoverse 2 scenario as a scene: the focal track's history and future in its agent frame,
//! the map's lane points near it in the scene frame, and the scene's identity.
//!
//! Frames. The scene frame is the world (city) frame translated so that the focal agent at step
//! 49 is the origin: scene = world - `world_offset`, no rotation (so `agent_origin` is (0, 0)
//! and headings are world headings). Lane points keep f32 precision there (about 1e-5 m at
//! 150 m), where world coordinates of 1e3-1e4 m would lose millimetres. The agent frame has its
//! origin at the focal agent at step 49 and x along its heading: the `heading` column of that
//! row (the dataset's own estimate, which official AV2 pipelines use too), rounded to the f32
//! stored in `agent_heading` before rotating, so that files and submissions agree exactly.
//!
//! Steps. 0..=49 are the history, 50..=109 the future. The focal track must have a row at step
//! 49. Missing history steps are marked invalid for the backbone and stored filled (linear
//! between the observations around them, the first observation held before it). Future steps
//! without a row are `gt_valid` = 0; a scenario without any future row (the test split) has no
//! ground truth.

use super::error::Av2Error;
use super::lane_graph::{lane_graph, shown_to};
use super::map::{Av2Map, turn_directions};
use super::scenario::{Scenario, Track};
use super::{FUTURE_STEPS, HISTORY_STEPS, LANE_RADIUS, PRESENT};
use crate::data::lane_graph::LaneGraph;
use crate::scene::{LanePoints, SceneIdentity};

/// The focal agent's past and future and the lanes around it, ready for the backbone.
#[derive(Debug, Clone, PartialEq)]
pub struct FocalScene {
    /// Which scenario this is, and its scene frame in the world.
    pub identity: SceneIdentity,
    /// The focal track's `object_type` (vehicle, pedestrian, ...).
    pub object_type: String,
    /// Agent heading at step 49 (world = scene frame), as stored.
    pub heading: f32,
    /// `[HISTORY_STEPS]` agent frame, steps 0..=49; the last is the origin.
    pub history: Vec<[f64; 2]>,
    /// `[HISTORY_STEPS]`: whether the track has a row at each history step (others are filled).
    pub history_valid: Vec<bool>,
    /// `[FUTURE_STEPS]` agent frame, steps 50..=109 (0 where not valid); None without any
    /// future row.
    pub future: Option<Vec<[f64; 2]>>,
    /// `[FUTURE_STEPS]`: whether the track has a row at each future step.
    pub future_valid: Vec<bool>,
    /// Lane points within `LANE_RADIUS` of the agent, scene frame.
    pub lanes: LanePoints,
    /// Lane segments with at least one point kept.
    pub lane_segments: usize,
    /// The map's lane graph near the agent, agent frame (what the lanes backbone drives on).
    pub graph: LaneGraph,
}

impl FocalScene {
    /// The agent frame of this scene applied to a world point.
    pub fn world_to_agent(&self, p: [f64; 2]) -> [f64; 2] {
        to_agent(self.identity.world_offset, f64::from(self.heading), p)
    }
}

pub(super) fn to_agent(origin: [f64; 2], heading: f64, p: [f64; 2]) -> [f64; 2] {
    let (sin, cos) = heading.sin_cos();
    let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
    [cos * dx + sin * dy, -sin * dx + cos * dy]
}

/// Builds the scene of `scenario`'s focal track on `map`; `path` and `map_path` name the files
/// in errors.
pub fn focal_scene(
    scenario: &Scenario,
    map: &Av2Map,
    path: &str,
    map_path: &str,
) -> Result<FocalScene, Av2Error> {
    let track = scenario.focal(path)?;
    let bad = |problem: String| Av2Error::BadFocalTrack {
        path: path.to_string(),
        track: track.id.clone(),
        problem,
    };
    let now = track.at(PRESENT).ok_or_else(|| Av2Error::GapAtPresent {
        path: path.to_string(),
        track: track.id.clone(),
        step: PRESENT,
        observed: track
            .states
            .iter()
            .filter(|s| s.timestep <= PRESENT)
            .count(),
    })?;
    if !(now.position.iter().all(|v| v.is_finite()) && now.heading.is_finite()) {
        return Err(bad(format!(
            "position ({}, {}) or heading {} at step {PRESENT} is not finite",
            now.position[0], now.position[1], now.heading
        )));
    }
    let offset = now.position;
    let heading = now.heading as f32;
    let frame = |p: [f64; 2]| to_agent(offset, f64::from(heading), p);

    let (history, history_valid) = steps(track, 0, HISTORY_STEPS, &frame);
    let history = fill_gaps(&history, &history_valid);
    let (future, future_valid) = steps(track, HISTORY_STEPS, FUTURE_STEPS, &frame);
    let has_future = future_valid.iter().any(|&v| v);

    let turns = turn_directions(map);
    let mut lanes = LanePoints::default();
    let mut lane_segments = 0;
    let r2 = LANE_RADIUS * LANE_RADIUS;
    for (lane, &turn) in map.lanes.iter().zip(&turns) {
        if !shown_to(&track.object_type, &lane.lane_type) {
            continue;
        }
        let before = lanes.len();
        for w in lane.centerline.windows(2) {
            let (p, q) = (w[0], w[1]);
            let (dx, dy) = (p[0] - offset[0], p[1] - offset[1]);
            if dx * dx + dy * dy > r2 {
                continue;
            }
            lanes.positions.push([dx as f32, dy as f32]);
            lanes
                .vectors
                .push([(q[0] - p[0]) as f32, (q[1] - p[1]) as f32]);
            lanes.is_intersection.push(u8::from(lane.is_intersection));
            lanes.turn_direction.push(turn);
            // AV2 maps carry no traffic controls.
            lanes.traffic_control.push(0);
        }
        lane_segments += usize::from(lanes.len() > before);
    }
    if lanes.is_empty() {
        return Err(Av2Error::NoLanesNearby {
            scenario: path.to_string(),
            map: map_path.to_string(),
            radius: LANE_RADIUS,
            step: PRESENT,
            x: offset[0],
            y: offset[1],
        });
    }
    Ok(FocalScene {
        identity: SceneIdentity {
            scenario_id: scenario.scenario_id.clone(),
            track_id: track.id.clone(),
            world_offset: offset,
            city: scenario.city.clone(),
        },
        object_type: track.object_type.clone(),
        heading,
        history,
        history_valid,
        future: has_future.then(|| {
            future
                .iter()
                .zip(&future_valid)
                .map(|(&p, &v)| if v { p } else { [0.0; 2] })
                .collect()
        }),
        future_valid,
        lanes,
        lane_segments,
        graph: lane_graph(map, &track.object_type, frame),
    })
}

/// Agent-frame positions of steps `first..first + count` and which are observed (a row with a
/// finite position).
pub(super) fn steps(
    track: &Track,
    first: usize,
    count: usize,
    frame: &impl Fn([f64; 2]) -> [f64; 2],
) -> (Vec<[f64; 2]>, Vec<bool>) {
    (first..first + count)
        .map(|step| match track.at(step) {
            Some(s) if s.position.iter().all(|v| v.is_finite()) => (frame(s.position), true),
            _ => ([0.0; 2], false),
        })
        .unzip()
}

/// Invalid steps filled linearly between the valid ones around them; before the first valid
/// step, the first valid position. Needs the last step valid.
pub(super) fn fill_gaps(points: &[[f64; 2]], valid: &[bool]) -> Vec<[f64; 2]> {
    let known: Vec<usize> = (0..points.len()).filter(|&i| valid[i]).collect();
    (0..points.len())
        .map(|i| {
            if valid[i] {
                return points[i];
            }
            let after = known.iter().copied().find(|&k| k > i);
            let before = known.iter().copied().rev().find(|&k| k < i);
            match (before, after) {
                (Some(a), Some(b)) => {
                    let f = (i - a) as f64 / (b - a) as f64;
                    let (p, q) = (points[a], points[b]);
                    [p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])]
                }
                (None, Some(b)) => points[b],
                (Some(a), None) => points[a],
                (None, None) => [0.0; 2],
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_fill_linearly_and_hold_before_the_first_observation() {
        let points = [[9.0, 9.0], [0.0, 0.0], [9.0, 9.0], [2.0, 4.0], [3.0, 3.0]];
        let valid = [false, true, false, true, true];
        let filled = fill_gaps(&points, &valid);
        assert_eq!(
            filled,
            vec![[0.0, 0.0], [0.0, 0.0], [1.0, 2.0], [2.0, 4.0], [3.0, 3.0]]
        );
    }

    #[test]
    fn agent_frame_puts_the_heading_along_x() {
        let p = to_agent([10.0, 20.0], std::f64::consts::FRAC_PI_2, [10.0, 23.0]);
        assert!((p[0] - 3.0).abs() < 1e-12 && p[1].abs() < 1e-12);
    }
}
