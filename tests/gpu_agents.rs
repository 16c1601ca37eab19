//! Multi-agent scene batches on the GPU: every agent of every scene is refined, the map (lane
//! points) is uploaded once per scene and each agent's record points at its scene's range, and
//! the agents compute, bit for bit, what they compute as one-agent scenes with that map (fixed
//! and adaptive, in one chunk and in chunks of whole scenes); and they reproduce the official
//! model run agent by agent (tests/fixtures/agents).

mod common;
mod gpu_common;

use common::{assert_official, assert_same, fixture, grouped, scenes};
use smartrefine::model::Weights;
use smartrefine::schedule::{Policy, refine};
use std::sync::Arc;

/// 32 agents of bench32 in scenes of 1 to 5 agents.
const SIZES: [usize; 10] = [1, 3, 2, 5, 4, 1, 4, 3, 5, 4];

#[test]
fn agents_sharing_a_map_on_the_gpu_equal_one_agent_scenes() {
    let weights =
        Arc::new(Weights::load(&fixture("bench32.weights.safetensors")).expect("weights"));
    let Some(mut gpu) = gpu_common::gpu_backend(&weights) else {
        return;
    };
    let multi = grouped(&scenes("bench32"), &SIZES);
    let alone = multi.one_agent_scenes();
    assert_eq!((multi.scenes(), multi.agents()), (10, 32));
    assert!(multi.lanes.len() < alone.lanes.len());
    let config = &weights.config;
    for (name, policy) in [
        ("fixed", Policy::fixed(5)),
        ("adaptive", Policy::default_adaptive(5)),
    ] {
        let b = refine(&mut gpu, config, &alone, &policy).expect("one agent per scene");
        let a = refine(&mut gpu, config, &multi, &policy).expect("multi-agent");
        assert_eq!(a.agents(), 32);
        assert_same(&format!("gpu {name}"), &a, &b);
        // In chunks of whole scenes (at most 3 scenes, up to 13 agents, per chunk).
        gpu.set_scene_cap(Some(3));
        let chunked = refine(&mut gpu, config, &multi, &policy).expect("chunked");
        gpu.set_scene_cap(None);
        assert_same(&format!("gpu {name}, chunks of 3 scenes"), &chunked, &b);
    }
}

/// The official model agent by agent (tests/fixtures/agents, scenes of 1, 3 and 6 agents over
/// shared lanes): the GPU refines the multi-agent batch to the official outputs.
#[test]
fn agents_sharing_a_map_on_the_gpu_reproduce_the_official_model() {
    let weights = Arc::new(Weights::load(&fixture("agents.weights.safetensors")).expect("weights"));
    let Some(mut gpu) = gpu_common::gpu_backend(&weights) else {
        return;
    };
    let batch = scenes("agents");
    assert_eq!((batch.scenes(), batch.agents()), (3, 10));
    let out = refine(&mut gpu, &weights.config, &batch, &Policy::fixed(5)).expect("gpu");
    assert_official("agents gpu", &out, "agents");
}
