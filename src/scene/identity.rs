//! Per-scene identity for scenes that come from a dataset: which scenario and track a scene is,
//! and where its scene frame lies in the dataset's world (city) frame, so that predictions can
//! be written back in world coordinates. Stored in a scene-batch file as the JSON metadata value
//! `scene_ids` (one object per scene, in scene order); `SceneBatch::select` keeps it aligned.

use serde::{Deserialize, Serialize};

use crate::tensor_file::TensorProblem;

/// The metadata key a batch file keeps the identities under.
pub const SCENE_IDS_KEY: &str = "scene_ids";

/// Who and where one scene is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneIdentity {
    /// The dataset's scenario id.
    pub scenario_id: String,
    /// The track the scene predicts (the focal track).
    pub track_id: String,
    /// World (city) coordinates of the scene frame's origin: world = scene + `world_offset`.
    /// The scene frame is the world frame translated, never rotated, so headings agree.
    pub world_offset: [f64; 2],
    /// Where the scenario was recorded (informational; may be empty).
    #[serde(default)]
    pub city: String,
}

impl SceneIdentity {
    /// World coordinates of a point given in the agent frame of a scene whose agent stands at
    /// `origin` (scene frame) with `heading`.
    pub fn agent_to_world(&self, origin: [f32; 2], heading: f32, p: [f32; 2]) -> [f64; 2] {
        let (sin, cos) = (f64::from(heading).sin(), f64::from(heading).cos());
        let (x, y) = (f64::from(p[0]), f64::from(p[1]));
        [
            self.world_offset[0] + f64::from(origin[0]) + cos * x - sin * y,
            self.world_offset[1] + f64::from(origin[1]) + sin * x + cos * y,
        ]
    }
}

/// The JSON value stored under `SCENE_IDS_KEY`.
pub fn ids_to_json(ids: &[SceneIdentity]) -> String {
    // Serialising plain strings and finite floats cannot fail; an empty list is the fallback.
    serde_json::to_string(ids).unwrap_or_else(|_| "[]".into())
}

/// Parses the value stored under `SCENE_IDS_KEY` for a batch of `scenes` scenes; the error
/// says what is wrong with it.
pub fn ids_from_json(text: &str, scenes: usize) -> Result<Vec<SceneIdentity>, String> {
    let ids: Vec<SceneIdentity> =
        serde_json::from_str(text).map_err(|e| format!("not a list of scene identities: {e}"))?;
    check_ids(&ids, scenes).map_err(|p| p.problem)?;
    Ok(ids)
}

/// One identity per scene, with finite offsets.
pub fn check_ids(ids: &[SceneIdentity], scenes: usize) -> Result<(), TensorProblem> {
    if ids.len() != scenes {
        return Err(TensorProblem::new(
            SCENE_IDS_KEY,
            format!("{} identities for {scenes} scenes", ids.len()),
        ));
    }
    if let Some(i) = ids
        .iter()
        .position(|id| !id.world_offset.iter().all(|v| v.is_finite()))
    {
        return Err(TensorProblem::new(
            SCENE_IDS_KEY,
            format!(
                "scene {i} ({}) has a non-finite world offset",
                ids[i].scenario_id
            ),
        ));
    }
    Ok(())
}
