//! Every scored agent of an Argoverse 2 scenario (`--agents scored`): the focal track and each
//! scored track (object_category 3 and 2) that is valid at the present, over one map.
//!
//! Which agents. The focal track first (it must be valid at step 49, as in the focal scene),
//! then every track of category 2 with a row at step 49 whose position and heading are finite,
//! in the order the file first shows them. A scored track without such a row is left out and
//! counted (`left_out`): it has no present, so no agent frame.
//!
//! Frames. The scene frame is the focal scene's: the world translated so that the focal agent at
//! step 49 is the origin. Each agent has its own agent frame: its origin is its position at step
//! 49 in the scene frame, rounded to the f32 stored in `agent_origin`, and x runs along its own
//! `heading` at step 49, rounded to the f32 stored in `agent_heading`; its history, future and
//! lane graph are in that frame, so that files and submissions agree exactly. The focal agent's
//! frame is the focal scene's (origin (0, 0)), so its history, future and proposals are those of
//! `--agents focal`.
//!
//! The map. The scene's lane points (scene frame, once per scene) are those of the lane segments
//! shown to at least one of its agents (`shown_to`: what it drives on, vehicle lanes for
//! pedestrians), each step kept when it starts within `LANE_RADIUS` of at least one agent at
//! the present, in map order. Each agent's lane graph (what the lanes backbone drives on) is its
//! own: the segments its type drives on near it, in its frame.

use std::fmt;
use std::str::FromStr;

use super::error::Av2Error;
use super::lane_graph::{lane_graph, shown_to};
use super::map::{Av2Map, turn_directions};
use super::scenario::{Scenario, Track};
use super::scene::{fill_gaps, steps, to_agent};
use super::{FUTURE_STEPS, HISTORY_STEPS, LANE_RADIUS, PRESENT};
use crate::data::lane_graph::LaneGraph;
use crate::scene::{LanePoints, SceneIdentity};

/// `object_category` of a scored (non-focal) track.
pub const SCORED_CATEGORY: i64 = 2;

/// Which agents of a scenario become agents of its scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Agents {
    /// The focal track alone: one agent per scene (a one-agent batch, as before `--agents`).
    #[default]
    Focal,
    /// The focal track and every scored track valid at the present.
    Scored,
}

impl Agents {
    /// The name `--agents` and `read_av2(agents=...)` take.
    pub fn name(self) -> &'static str {
        match self {
            Self::Focal => "focal",
            Self::Scored => "scored",
        }
    }
}

impl FromStr for Agents {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "focal" => Ok(Self::Focal),
            "scored" => Ok(Self::Scored),
            _ => Err(format!("unknown agents `{s}` (expected focal or scored)")),
        }
    }
}

impl fmt::Display for Agents {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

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

/// A scenario's scored agents over its map.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredScene {
    /// The focal track first.
    pub agents: Vec<AgentTrack>,
    /// Lane points near any agent, scene frame.
    pub lanes: LanePoints,
    /// Lane segments with at least one point kept.
    pub lane_segments: usize,
    /// Scored tracks left out: no finite row at step 49.
    pub left_out: usize,
}

/// Builds the scored scene of `scenario` on `map`; `path` and `map_path` name the files in
/// errors (the focal track's problems are those of `focal_scene`).
pub fn scored_scene(
    scenario: &Scenario,
    map: &Av2Map,
    path: &str,
    map_path: &str,
) -> Result<ScoredScene, Av2Error> {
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
    let offset = now.position;
    let scored = scenario
        .tracks
        .iter()
        .filter(|t| t.category == SCORED_CATEGORY);
    let mut agents = vec![agent(scenario, focal, offset, map)];
    let mut left_out = 0;
    for track in scored {
        match track.at(PRESENT) {
            Some(s) if s.position.iter().all(|v| v.is_finite()) && s.heading.is_finite() => {
                agents.push(agent(scenario, track, offset, map));
            }
            _ => left_out += 1,
        }
    }
    let (lanes, lane_segments) = scene_lanes(map, &agents, offset);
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
    Ok(ScoredScene {
        agents,
        lanes,
        lane_segments,
        left_out,
    })
}

/// The agent of `track` (valid at the present) in a scene whose frame starts at world `offset`.
fn agent(scenario: &Scenario, track: &Track, offset: [f64; 2], map: &Av2Map) -> AgentTrack {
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
fn scene_lanes(map: &Av2Map, agents: &[AgentTrack], offset: [f64; 2]) -> (LanePoints, usize) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agents_parse_and_print() {
        for a in [Agents::Focal, Agents::Scored] {
            assert_eq!(a.name().parse::<Agents>(), Ok(a));
        }
        assert_eq!(Agents::default(), Agents::Focal);
        assert!(
            "all"
                .parse::<Agents>()
                .unwrap_err()
                .contains("focal or scored")
        );
    }
}
