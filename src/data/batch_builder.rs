//! The one place scenes become a scene batch, for every data source (synthetic scenes,
//! Argoverse 2): the built-in backbone runs on each scene's stored f32 history (and its
//! validity), so that running it again on a batch's history reproduces the batch's proposals;
//! the ground truth is kept where a scene has a future (scenes without one get `gt_valid` 0).

use rayon::prelude::*;

use super::backbone::{Backbone, FEATURES, MODES, Proposals, propose_stored};
use super::lane_graph::LaneGraph;
use crate::scene::{LanePoints, SceneBatch, SceneIdentity};

/// One scene as a data source hands it over: agent frame for the tracks, scene frame for the
/// lanes.
pub struct SceneInput<'a> {
    /// The agent's past, the last step now.
    pub history: &'a [[f64; 2]],
    /// Which history steps are observed (None: all).
    pub history_valid: Option<&'a [bool]>,
    /// The lane graph near the agent, agent frame (what the backbone drives on).
    pub graph: &'a LaneGraph,
    /// The lane points near the agent, scene frame.
    pub lanes: &'a LanePoints,
    /// The agent now, scene frame.
    pub origin: [f32; 2],
    /// The agent's heading now (rad, scene frame): the agent frame's x axis.
    pub heading: f32,
    /// The future, T steps, with which steps are observed (None: all); None where the source
    /// has no future.
    pub future: Option<(&'a [[f64; 2]], Option<&'a [bool]>)>,
    /// Which scene this is; the batch keeps `ids` only when every scene has one.
    pub identity: Option<SceneIdentity>,
}

/// The batch of `scenes`, T = `steps`, with `backbone`'s K = 6 proposals, features and
/// probabilities; `metadata` names the source. `ids` are kept when every scene has one.
pub fn build_batch(
    scenes: &[SceneInput],
    steps: usize,
    backbone: Backbone,
    metadata: &[(&str, String)],
) -> SceneBatch {
    build(scenes, None, steps, backbone, metadata)
}

/// A multi-agent batch: `agents` of every scene in order, scene s owning agents
/// `agent_offsets[s]..agent_offsets[s + 1]` (at least one each), whose lane points are those
/// of its first agent's `lanes` (the scene's, stored once); each agent gets the backbone's
/// proposals for itself alone. As `build_batch` otherwise.
pub fn build_multi_agent_batch(
    agents: &[SceneInput],
    agent_offsets: &[usize],
    steps: usize,
    backbone: Backbone,
    metadata: &[(&str, String)],
) -> SceneBatch {
    build(agents, Some(agent_offsets), steps, backbone, metadata)
}

fn build(
    scenes: &[SceneInput],
    agent_offsets: Option<&[usize]>,
    steps: usize,
    backbone: Backbone,
    metadata: &[(&str, String)],
) -> SceneBatch {
    let t = steps;
    let mut batch = SceneBatch::empty(MODES, t, FEATURES);
    let histories: Vec<Vec<f32>> = scenes
        .iter()
        .map(|s| {
            s.history
                .iter()
                .flat_map(|p| [p[0] as f32, p[1] as f32])
                .collect()
        })
        .collect();
    let proposals: Vec<Proposals> = histories
        .par_iter()
        .zip(scenes)
        .map(|(h, s)| propose_stored(backbone, h, s.history_valid, s.graph, t))
        .collect();
    let any_future = scenes.iter().any(|s| s.future.is_some());
    let mut gt = Vec::new();
    let mut gt_valid = Vec::new();
    let mut prob = Vec::with_capacity(scenes.len() * MODES);
    for (a, (scene, p)) in scenes.iter().zip(&proposals).enumerate() {
        batch.traj.extend_from_slice(&p.traj);
        batch.embed.extend_from_slice(&p.embed);
        prob.extend_from_slice(&p.prob);
        batch.agent_origin.push(scene.origin);
        batch.agent_heading.push(scene.heading);
        // Lane points once per scene: with its first agent.
        if agent_offsets.is_none_or(|o| o.binary_search(&a).is_ok()) {
            batch.lanes.extend_from(scene.lanes, 0..scene.lanes.len());
            batch.lane_offsets.push(batch.lanes.len());
        }
        if !any_future {
            continue;
        }
        match scene.future {
            Some((future, valid)) => {
                gt.extend(future.iter().flat_map(|p| [p[0] as f32, p[1] as f32]));
                match valid {
                    Some(v) => gt_valid.extend(v.iter().map(|&v| u8::from(v))),
                    None => gt_valid.extend(std::iter::repeat_n(1, t)),
                }
            }
            None => {
                gt.extend(std::iter::repeat_n(0.0, t * 2));
                gt_valid.extend(std::iter::repeat_n(0, t));
            }
        }
    }
    if any_future {
        batch.gt = Some(gt);
        batch.gt_valid = Some(gt_valid);
    }
    batch.prob = Some(prob);
    batch.history = Some(histories.concat());
    batch.agent_offsets = agent_offsets.map(<[usize]>::to_vec);
    if !scenes.is_empty() && scenes.iter().all(|s| s.identity.is_some()) {
        batch.ids = Some(scenes.iter().filter_map(|s| s.identity.clone()).collect());
    }
    for (key, value) in metadata {
        batch.metadata.insert(key.to_string(), value.clone());
    }
    batch
        .metadata
        .insert("backbone".into(), backbone.name().into());
    batch
}
