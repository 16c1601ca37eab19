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
use super::map::Av2Map;
use super::scenario::Scenario;
use super::track::{AgentTrack, agent_track, focal_at_present, scene_lanes};
use super::{LANE_RADIUS, PRESENT};
use crate::scene::LanePoints;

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
    let (focal, offset) = focal_at_present(scenario, path)?;
    let scored = scenario
        .tracks
        .iter()
        .filter(|t| t.category == SCORED_CATEGORY);
    let mut agents = vec![agent_track(scenario, focal, offset, map)];
    let mut left_out = 0;
    for track in scored {
        match track.at(PRESENT) {
            Some(s) if s.position.iter().all(|v| v.is_finite()) && s.heading.is_finite() => {
                agents.push(agent_track(scenario, track, offset, map));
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
