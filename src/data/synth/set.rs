//! Synthetic scene sets: scenes `0..count` of a seed, generated in blocks and assembled into a
//! scene batch by the shared builder (`batch_builder`), with the ground truth (every future step
//! valid) and the provenance (config, seed, backbone); and sets of scenes with several interacting
//! agents (`traffic_set`), as multi-agent batches.

use rayon::prelude::*;

use super::{AgentCount, SynthConfig, SynthScene, TrafficScene, generate_range, generate_traffic};
use crate::data::backbone::Backbone;
use crate::data::batch_builder::{SceneInput, build_batch, build_multi_agent_batch};
use crate::scene::SceneBatch;

/// A synthetic scene batch with what each scene is about.
pub struct SynthSet {
    /// The horizon preset the scenes were generated with.
    pub config: SynthConfig,
    /// The scene batch, scene s being `scenes[s]`.
    pub batch: SceneBatch,
    /// The generated scenes, in batch order.
    pub scenes: Vec<SynthScene>,
}

/// Scenes `0..count` of the set drawn with `seed`, with the default backbone's proposals,
/// features and probabilities, the history and the ground truth (every future step valid).
pub fn synthetic_set(config: SynthConfig, count: usize, seed: u64) -> SynthSet {
    synthetic_set_with(config, count, seed, Backbone::default(), &mut |_| {})
}

/// `synthetic_set` with the proposals of `backbone`, calling `progress` with the number of
/// scenes generated after each block.
pub fn synthetic_set_with(
    config: SynthConfig,
    count: usize,
    seed: u64,
    backbone: Backbone,
    progress: &mut dyn FnMut(usize),
) -> SynthSet {
    let mut scenes = Vec::with_capacity(count);
    while scenes.len() < count {
        let start = scenes.len();
        scenes.extend(generate_range(
            config,
            seed,
            start..(start + 512).min(count),
        ));
        progress(scenes.len());
    }
    let mut batch = scene_batch(config, &scenes, backbone);
    batch.metadata.insert("seed".into(), seed.to_string());
    SynthSet {
        config,
        batch,
        scenes,
    }
}

/// Assembles generated scenes into a batch with the proposals of `backbone`.
pub fn scene_batch(config: SynthConfig, scenes: &[SynthScene], backbone: Backbone) -> SceneBatch {
    let inputs: Vec<SceneInput> = scenes
        .iter()
        .map(|s| SceneInput {
            history: &s.history,
            history_valid: None,
            graph: &s.graph,
            lanes: &s.lanes,
            origin: [s.origin[0] as f32, s.origin[1] as f32],
            heading: s.heading as f32,
            future: Some((&s.future, None)),
            identity: None,
        })
        .collect();
    let source = [
        ("source", "smartrefine synth".to_string()),
        ("config", config.name.to_string()),
    ];
    build_batch(&inputs, config.future_steps, backbone, &source)
}

/// A synthetic batch of scenes with several agents each, with what each scene is about.
pub struct TrafficSet {
    /// The horizon preset the scenes were generated with.
    pub config: SynthConfig,
    /// The multi-agent batch (`agent_offsets`), scene s being `scenes[s]`.
    pub batch: SceneBatch,
    /// The generated scenes, in batch order.
    pub scenes: Vec<TrafficScene>,
}

/// Scenes `0..count` of the set drawn with `seed`, each with `agents` interacting agents, as a
/// multi-agent batch (`agent_offsets`; one copy of the lane points per scene) with every
/// agent's own proposals of `backbone`, history and ground truth; `progress` is called with the
/// number of scenes generated after each block.
pub fn traffic_set(
    config: SynthConfig,
    count: usize,
    seed: u64,
    agents: AgentCount,
    backbone: Backbone,
    progress: &mut dyn FnMut(usize),
) -> TrafficSet {
    let mut scenes: Vec<TrafficScene> = Vec::with_capacity(count);
    while scenes.len() < count {
        let start = scenes.len();
        let block: Vec<TrafficScene> = (start..(start + 256).min(count))
            .into_par_iter()
            .map(|i| generate_traffic(config, seed, i as u64, agents))
            .collect();
        scenes.extend(block);
        progress(scenes.len());
    }
    let mut batch = traffic_batch(config, &scenes, backbone);
    batch.metadata.insert("seed".into(), seed.to_string());
    batch.metadata.insert("agents".into(), agents.to_string());
    TrafficSet {
        config,
        batch,
        scenes,
    }
}

/// Assembles generated traffic scenes into a multi-agent batch with the proposals of
/// `backbone`.
pub fn traffic_batch(
    config: SynthConfig,
    scenes: &[TrafficScene],
    backbone: Backbone,
) -> SceneBatch {
    let mut offsets = vec![0];
    let mut inputs = Vec::new();
    for scene in scenes {
        for a in &scene.agents {
            inputs.push(SceneInput {
                history: &a.history,
                history_valid: None,
                graph: &a.graph,
                lanes: &scene.lanes,
                origin: [a.origin[0] as f32, a.origin[1] as f32],
                heading: a.heading as f32,
                future: Some((&a.future, None)),
                identity: None,
            });
        }
        offsets.push(inputs.len());
    }
    let source = [
        ("source", "smartrefine synth".to_string()),
        ("config", config.name.to_string()),
    ];
    build_multi_agent_batch(&inputs, &offsets, config.future_steps, backbone, &source)
}
