//! Many Argoverse 2 scenarios into one scene batch: each folder read and built in parallel (a
//! folder that cannot be read is skipped with its reason), then the built-in backbone's
//! proposals, features and probabilities, the history, the ground truth where the future
//! exists, and every scene's identity: one agent per scene (the focal track, `av2_batch`), or
//! every scored agent of each scenario over its scene's one map (`av2_scored_batch`).

use std::path::PathBuf;

use rayon::prelude::*;

use std::path::Path;

use super::agents::ScoredScene;
use super::error::Av2Error;
use super::scene::FocalScene;
use super::{FUTURE_STEPS, load, load_scored};
use crate::data::backbone::Backbone;
use crate::data::batch_builder::{SceneInput, build_batch};
use crate::scene::{LanePoints, SceneBatch};

/// What a run over scenario folders produced: focal scenes, or (`load_all_scored`) scored ones.
#[derive(Debug, Clone)]
pub struct Loaded<S = FocalScene> {
    /// The scenes built, in the order of their folders.
    pub scenes: Vec<S>,
    /// The folder of each scene.
    pub dirs: Vec<PathBuf>,
    /// Folders skipped, with why.
    pub skipped: Vec<(PathBuf, Av2Error)>,
}

impl<S> Default for Loaded<S> {
    fn default() -> Self {
        Self {
            scenes: Vec::new(),
            dirs: Vec::new(),
            skipped: Vec::new(),
        }
    }
}

/// Reads every folder of `dirs` (in parallel), calling `progress` with the count done after
/// each block of folders.
pub fn load_all(dirs: &[PathBuf], progress: &mut dyn FnMut(usize)) -> Loaded {
    load_each(dirs, progress, &|dir| load(dir).map(|s| s.scene))
}

/// `load_all` for every scored agent of each scenario (`scored_scene`).
pub fn load_all_scored(dirs: &[PathBuf], progress: &mut dyn FnMut(usize)) -> Loaded<ScoredScene> {
    load_each(dirs, progress, &|dir| load_scored(dir).map(|s| s.1))
}

fn load_each<S: Send>(
    dirs: &[PathBuf],
    progress: &mut dyn FnMut(usize),
    read: &(dyn Fn(&Path) -> Result<S, Av2Error> + Sync),
) -> Loaded<S> {
    let mut loaded = Loaded::default();
    let mut done = 0;
    for block in dirs.chunks(256) {
        let results: Vec<Result<S, Av2Error>> = block.par_iter().map(|dir| read(dir)).collect();
        for (dir, result) in block.iter().zip(results) {
            match result {
                Ok(scene) => {
                    loaded.scenes.push(scene);
                    loaded.dirs.push(dir.clone());
                }
                Err(e) => loaded.skipped.push((dir.clone(), e)),
            }
        }
        done += block.len();
        progress(done);
    }
    loaded
}

/// The scene batch of `scenes`: K = 6 proposals of `backbone` of T = 60 steps (run on the
/// stored f32 history and its validity, so that running it again reproduces them), D = 128
/// features, `prob`, `history` [S, 50, 2], `gt` / `gt_valid` when at least one scene has a
/// future (scenes without one get `gt_valid` 0), and `ids`.
pub fn av2_batch(scenes: &[FocalScene], backbone: Backbone) -> SceneBatch {
    let inputs: Vec<SceneInput> = scenes
        .iter()
        .map(|s| SceneInput {
            history: &s.history,
            history_valid: Some(&s.history_valid),
            graph: &s.graph,
            lanes: &s.lanes,
            origin: [0.0, 0.0],
            heading: s.heading,
            future: s
                .future
                .as_deref()
                .map(|f| (f, Some(s.future_valid.as_slice()))),
            identity: Some(s.identity.clone()),
        })
        .collect();
    let source = [
        ("source", "smartrefine av2".to_string()),
        ("config", "av2".to_string()),
    ];
    build_batch(&inputs, FUTURE_STEPS, backbone, &source)
}

/// Scored scenes as a multi-agent batch: one row of every per-agent tensor per agent (scene by
/// scene, in each scene's order: the focal track first), each agent's own proposals of
/// `backbone` from its own history and lane graph (one call per agent, as `av2_batch` makes
/// them), its ground truth where it has a future, and its identity (scenario and track); the
/// lane points once per scene. Returns the batch and its agent offsets `[S + 1]` (scene s owns
/// agents `offsets[s]..offsets[s + 1]`).
pub fn av2_scored_batch(scenes: &[ScoredScene], backbone: Backbone) -> (SceneBatch, Vec<usize>) {
    let none = LanePoints::default();
    let inputs: Vec<SceneInput> = scenes
        .iter()
        .flat_map(|s| &s.agents)
        .map(|a| SceneInput {
            history: &a.history,
            history_valid: Some(&a.history_valid),
            graph: &a.graph,
            // The map goes in once per scene below.
            lanes: &none,
            origin: a.origin,
            heading: a.heading,
            future: a
                .future
                .as_deref()
                .map(|f| (f, Some(a.future_valid.as_slice()))),
            identity: Some(a.identity.clone()),
        })
        .collect();
    let source = [
        ("source", "smartrefine av2".to_string()),
        ("config", "av2".to_string()),
        ("agents", "scored".to_string()),
    ];
    let mut batch = build_batch(&inputs, FUTURE_STEPS, backbone, &source);
    batch.lanes = LanePoints::default();
    batch.lane_offsets = vec![0];
    let mut offsets = vec![0];
    for scene in scenes {
        batch.lanes.extend_from(&scene.lanes, 0..scene.lanes.len());
        batch.lane_offsets.push(batch.lanes.len());
        offsets.push(offsets[offsets.len() - 1] + scene.agents.len());
    }
    (batch, offsets)
}
