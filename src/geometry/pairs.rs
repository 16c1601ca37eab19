//! The geometry of a pair of agents of one world (docs/joint.md, "Geometry of a pair"): the step
//! of a segment where their trajectories come closest, decided in f32 with every product and
//! sum rounded on its own (as retrieval is), and the raw inputs of the pair feature at that step.
//! Every compute path takes `t*` from here, so they all decide it identically; what follows
//! `t*` (the rotation into the anchor frame, the distance) each path computes in its precision.

use std::ops::Range;

/// The closest approach of agents a (the query) and b (the source) within one segment, one
/// world; scene frame, f32 as the trajectories are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairGeometry {
    /// `t*`: the first step of the segment with the smallest squared distance.
    pub step: usize,
    /// `d2(t*)`, the squared distance at `t*`.
    pub d2: f32,
    /// `Ys[b, t*] - Ys[a, t*]`.
    pub relative: [f32; 2],
    /// `v[a, t*]`, the query's displacement of the step reaching `t*`.
    pub query_step: [f32; 2],
    /// `v[b, t*]`, the source's.
    pub source_step: [f32; 2],
}

/// `rounded(dx * dx) + rounded(dy * dy)` for `(dx, dy) = q - p`.
#[inline(always)]
pub fn squared_distance(p: [f32; 2], q: [f32; 2]) -> f32 {
    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
    dx * dx + dy * dy
}

/// `t*` and `d2(t*)` of two scene-frame trajectories over `steps` (ties: the earlier step).
/// Symmetric in the two trajectories.
#[inline(always)]
pub fn closest_step(a: &[[f32; 2]], b: &[[f32; 2]], steps: Range<usize>) -> (usize, f32) {
    let mut best = (steps.start, f32::INFINITY);
    for t in steps {
        let d2 = squared_distance(a[t], b[t]);
        // A strict `<`: ties keep the earlier step; a NaN never wins (the first step stays).
        if d2 < best.1 {
            best = (t, d2);
        }
    }
    best
}

/// The displacement of the step reaching `t` on a scene-frame trajectory that starts at
/// `origin` (`Ys[-1] = o`).
#[inline(always)]
pub fn step_displacement(traj: &[[f32; 2]], origin: [f32; 2], t: usize) -> [f32; 2] {
    let previous = if t == 0 { origin } else { traj[t - 1] };
    [traj[t][0] - previous[0], traj[t][1] - previous[1]]
}

/// The pair geometry of query `a` (trajectory and origin) and source `b` over `steps`.
pub fn pair_geometry(
    (a, origin_a): (&[[f32; 2]], [f32; 2]),
    (b, origin_b): (&[[f32; 2]], [f32; 2]),
    steps: Range<usize>,
) -> PairGeometry {
    let (step, d2) = closest_step(a, b, steps);
    PairGeometry {
        step,
        d2,
        relative: [b[step][0] - a[step][0], b[step][1] - a[step][1]],
        query_step: step_displacement(a, origin_a, step),
        source_step: step_displacement(b, origin_b, step),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_closest_step_is_the_first_of_the_smallest_distances() {
        let a = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]];
        let b = [[0.0, 5.0], [1.0, 1.0], [2.0, 1.0], [3.0, 4.0]];
        assert_eq!(
            closest_step(&a, &b, 0..4),
            (1, 1.0),
            "a tie keeps the earlier step"
        );
        assert_eq!(closest_step(&b, &a, 0..4), (1, 1.0), "symmetric");
        assert_eq!(
            closest_step(&a, &b, 2..4),
            (2, 1.0),
            "within the segment only"
        );
        let g = pair_geometry((&a, [-1.0, 0.0]), (&b, [0.0, 6.0]), 0..1);
        assert_eq!(g.step, 0);
        assert_eq!(g.relative, [0.0, 5.0]);
        assert_eq!(g.query_step, [1.0, 0.0], "from the agent's position now");
        assert_eq!(g.source_step, [0.0, -1.0]);
    }
}
