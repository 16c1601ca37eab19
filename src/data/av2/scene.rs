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
use super::map::Av2Map;
use super::scenario::Scenario;
use super::track::{agent_track, focal_at_present, scene_lanes, to_agent};
use super::{LANE_RADIUS, PRESENT};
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

/// Builds the scene of `scenario`'s focal track on `map`; `path` and `map_path` name the files
/// in errors.
pub fn focal_scene(
    scenario: &Scenario,
    map: &Av2Map,
    path: &str,
    map_path: &str,
) -> Result<FocalScene, Av2Error> {
    let (focal, offset) = focal_at_present(scenario, path)?;
    let agent = agent_track(scenario, focal, offset, map);
    let (lanes, lane_segments) = scene_lanes(map, std::slice::from_ref(&agent), offset);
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
        identity: agent.identity,
        object_type: agent.object_type,
        heading: agent.heading,
        history: agent.history,
        history_valid: agent.history_valid,
        future: agent.future,
        future_valid: agent.future_valid,
        lanes,
        lane_segments,
        graph: agent.graph,
    })
}
