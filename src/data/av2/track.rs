//! One track of a scenario in its own agent frame (`AgentTrack`: history, future, lane graph),
//! and the lane points a scene holds for its agents. The focal scene (`scene.rs`) and the scored
//! scene (`agents.rs`) are both built from these.
//!
//! An agent frame has its origin at the track's position at step 49, rounded to the f32 stored
//! in `agent_origin` (scene frame), and x along its heading at step 49, rounded to the f32
//! stored in `agent_heading`, so that files and submissions agree exactly. Missing history steps
//! are marked invalid and stored filled (linear between the observations around them, the first
//! observation held before it); future steps without a row are invalid.

use super::error::Av2Error;
use super::lane_graph::{lane_graph, shown_to};
use super::map::{Av2Map, turn_directions};
use super::scenario::{Scenario, Track};
use super::{FUTURE_STEPS, HISTORY_STEPS, LANE_RADIUS, PRESENT};
use crate::data::lane_graph::LaneGraph;
use crate::scene::{LanePoints, SceneIdentity};

/// One agent of a scored scene: its past and future in its own agent frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentTrack {
    /// The scenario, this agent's track and the scene's world offset.
    pub identity: SceneIdentity,
    /// vehicle, pedestrian, cyclist, ...
    pub object_type: String,
    /// 3 for the focal track, 2 for a scored one.
    pub category: i64,
    /// Position at step 49, scene frame, as stored.
    pub origin: [f32; 2],
    /// Heading at step 49 (world = scene frame), as stored.
    pub heading: f32,
    /// `[HISTORY_STEPS]` agent frame, steps 0..=49; the last is the origin.
    pub history: Vec<[f64; 2]>,
    /// Which history steps are observed (the others are filled, as in the focal scene).
    pub history_valid: Vec<bool>,
    /// `[FUTURE_STEPS]` agent frame (0 where not valid); None without any future row.
    pub future: Option<Vec<[f64; 2]>>,
    /// Which future steps are observed.
    pub future_valid: Vec<bool>,
    /// The map's lane graph near the agent, agent frame.
    pub graph: LaneGraph,
}

/// The focal track of `scenario` and its world position at the present, which must be there and
/// finite (`path` names the file in errors).
pub(super) fn focal_at_present<'a>(
    scenario: &'a Scenario,
    path: &str,
) -> Result<(&'a Track, [f64; 2]), Av2Error> {
    let focal = scenario.focal(path)?;
    let now = focal.at(PRESENT).ok_or_else(|| Av2Error::GapAtPresent {
        path: path.to_string(),
        track: focal.id.clone(),
        step: PRESENT,
        observed: focal
            .states
            .iter()
            .filter(|s| s.timestep <= PRESENT)
            .count(),
    })?;
    if !(now.position.iter().all(|v| v.is_finite()) && now.heading.is_finite()) {
        return Err(Av2Error::BadFocalTrack {
            path: path.to_string(),
            track: focal.id.clone(),
            problem: format!(
                "position ({}, {}) or heading {} at step {PRESENT} is not finite",
                now.position[0], now.position[1], now.heading
            ),
        });
    }
    Ok((focal, now.position))
}

/// The agent of `track` (valid at the present) in a scene whose frame starts at world `offset`.
pub(super) fn agent_track(
    scenario: &Scenario,
    track: &Track,
    offset: [f64; 2],
    map: &Av2Map,
) -> AgentTrack {
    let now = track.at(PRESENT).map_or([0.0; 2], |s| s.position);
    let heading = track.at(PRESENT).map_or(0.0, |s| s.heading) as f32;
    // (0, 0) for the focal track, whose position is `offset`.
    let origin = [(now[0] - offset[0]) as f32, (now[1] - offset[1]) as f32];
    // The frame of the stored origin and heading (world = offset + origin), exactly.
    let world_origin = [
        offset[0] + f64::from(origin[0]),
        offset[1] + f64::from(origin[1]),
    ];
    let frame = |p: [f64; 2]| to_agent(world_origin, f64::from(heading), p);
    let (history, history_valid) = steps(track, 0, HISTORY_STEPS, &frame);
    let history = fill_gaps(&history, &history_valid);
    let (future, future_valid) = steps(track, HISTORY_STEPS, FUTURE_STEPS, &frame);
    let has_future = future_valid.iter().any(|&v| v);
    AgentTrack {
        identity: SceneIdentity {
            scenario_id: scenario.scenario_id.clone(),
            track_id: track.id.clone(),
            world_offset: offset,
            city: scenario.city.clone(),
        },
        object_type: track.object_type.clone(),
        category: track.category,
        origin,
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
        graph: lane_graph(map, &track.object_type, frame),
    }
}

/// The lane points shown to some agent within `LANE_RADIUS` of some agent (scene frame), and
/// how many segments they come from.
pub(super) fn scene_lanes(
    map: &Av2Map,
    agents: &[AgentTrack],
    offset: [f64; 2],
) -> (LanePoints, usize) {
    let turns = turn_directions(map);
    let centres: Vec<[f64; 2]> = agents
        .iter()
        .map(|a| {
            [
                offset[0] + f64::from(a.origin[0]),
                offset[1] + f64::from(a.origin[1]),
            ]
        })
        .collect();
    let r2 = LANE_RADIUS * LANE_RADIUS;
    let mut lanes = LanePoints::default();
    let mut segments = 0;
    for (lane, &turn) in map.lanes.iter().zip(&turns) {
        if !agents
            .iter()
            .any(|a| shown_to(&a.object_type, &lane.lane_type))
        {
            continue;
        }
        let before = lanes.len();
        for w in lane.centerline.windows(2) {
            let (p, q) = (w[0], w[1]);
            let near = centres.iter().any(|c| {
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                dx * dx + dy * dy <= r2
            });
            if !near {
                continue;
            }
            lanes
                .positions
                .push([(p[0] - offset[0]) as f32, (p[1] - offset[1]) as f32]);
            lanes
                .vectors
                .push([(q[0] - p[0]) as f32, (q[1] - p[1]) as f32]);
            lanes.is_intersection.push(u8::from(lane.is_intersection));
            lanes.turn_direction.push(turn);
            // AV2 maps carry no traffic controls.
            lanes.traffic_control.push(0);
        }
        segments += usize::from(lanes.len() > before);
    }
    (lanes, segments)
}

/// World point `p` in the frame at world `origin` with x along `heading`.
pub(super) fn to_agent(origin: [f64; 2], heading: f64, p: [f64; 2]) -> [f64; 2] {
    let (sin, cos) = heading.sin_cos();
    let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
    [cos * dx + sin * dy, -sin * dx + cos * dy]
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
