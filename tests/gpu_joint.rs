//! The joint model (docs/joint.md) on the GPU: the interaction kernel and the per-scene
//! scheduling reproduce the PyTorch twin on the joint fixture (scenes of 1, 2, 8 and 30
//! agents, av2 sizes, five fixed iterations: within 5e-4 + 1e-4 |ref| per element, neighbour
//! counts exact) and the fused CPU path (fixed, adaptive, under a budget, in chunks of whole
//! scenes); a scene of one agent is the official model bit for bit; a scene over
//! `MAX_JOINT_AGENTS` is refused naming it. One GPU backend (the tiled attention kernel,
//! quick to compile on software adapters) serves every test of this binary.

mod common;
mod gpu_common;

use std::sync::{Arc, Mutex, OnceLock};

use common::{Expected, assert_official, assert_same, grouped, scenes, weights};
use gpu_common::assert_outputs_match;
use smartrefine::Error;
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::engine::{Device, Engine};
use smartrefine::gpu::{AttendKind, GpuBackend};
use smartrefine::model::{MAX_JOINT_AGENTS, Weights};
use smartrefine::scene::{RefineOutput, SceneBatch};
use smartrefine::schedule::{Policy, refine};

/// The joint fixture's weights and the one GPU backend built for them (`None`: no adapter).
fn backend() -> &'static (Arc<Weights>, Mutex<Option<GpuBackend>>) {
    static GPU: OnceLock<(Arc<Weights>, Mutex<Option<GpuBackend>>)> = OnceLock::new();
    GPU.get_or_init(|| {
        let weights = weights("joint");
        assert!(weights.is_joint());
        let gpu = gpu_common::gpu_backend_with(&weights, AttendKind::Tiled);
        (weights, Mutex::new(gpu))
    })
}

/// `batch` refined on the shared GPU backend under `policy` (in chunks of at most `cap`
/// scenes); `None` without an adapter.
fn on_gpu(batch: &SceneBatch, policy: &Policy, cap: Option<usize>) -> Option<RefineOutput> {
    let (weights, gpu) = backend();
    let mut guard = gpu.lock().unwrap_or_else(|e| e.into_inner());
    let gpu = guard.as_mut()?;
    gpu.set_scene_cap(cap);
    let out = refine(gpu, &weights.config, batch, policy);
    gpu.set_scene_cap(None);
    Some(out.expect("gpu joint refine"))
}

fn on_cpu(weights: &Weights, batch: &SceneBatch, policy: &Policy) -> RefineOutput {
    let mut engine = Engine::new(weights.clone(), Device::Cpu).expect("engine");
    engine.refine(batch, policy).expect("fused refine")
}

#[test]
fn the_gpu_equals_the_pytorch_twin() {
    let batch = scenes("joint");
    let iterations = backend().0.config.iterations;
    let Some(out) = on_gpu(&batch, &Policy::fixed(iterations), None) else {
        return;
    };
    // A t* flipped at one of the 30-agent scene's near-ties (the fixture's `closest_gap`)
    // would move the outputs past the tolerance; the fused path shows none flips on CPU.
    assert_official("gpu joint", &out, "joint");
    assert!(Expected::load("joint").file.shape("closest").is_some());
}

#[test]
fn the_gpu_equals_the_fused_path_fixed_adaptive_budget_and_in_chunks() {
    let batch = scenes("joint");
    let weights = backend().0.clone();
    let n = weights.config.iterations;
    for (name, policy, cap) in [
        ("fixed", Policy::fixed(n), None),
        ("adaptive", Policy::default_adaptive(n), None),
        ("budget 2", Policy::fixed(n).with_budget(2.0), None),
        (
            "adaptive, chunks of 2 scenes",
            Policy::default_adaptive(n),
            Some(2),
        ),
    ] {
        let Some(gpu) = on_gpu(&batch, &policy, cap) else {
            return;
        };
        let cpu = on_cpu(&weights, &batch, &policy);
        assert_outputs_match(&format!("joint {name}"), &gpu, &cpu);
    }
}

#[test]
fn a_scene_of_one_agent_is_the_official_model_bit_for_bit() {
    let (weights, _) = backend();
    // The fixture's one-agent scene, and one of the 8-agent scene's agents alone.
    let joint = scenes("joint");
    let alone = joint.select(&[0]);
    let eight = joint.select(&[2]).one_agent_scenes().select(&[3]);
    let Some(official) =
        gpu_common::gpu_backend_with(&Arc::new(weights.official()), AttendKind::Tiled)
    else {
        return;
    };
    let mut official = official;
    for (what, batch) in [("scene 0", &alone), ("an agent of scene 2", &eight)] {
        for policy in [Policy::fixed(3), Policy::default_adaptive(3)] {
            let Some(got) = on_gpu(batch, &policy, None) else {
                return;
            };
            let want = refine(&mut official, &weights.config, batch, &policy).expect("official");
            assert_same(&format!("one agent, {what}"), &got, &want);
        }
    }
}

#[test]
fn a_scene_over_the_limit_is_refused_naming_it() {
    let set = traffic_set(
        SynthConfig::AV2,
        MAX_JOINT_AGENTS + 2,
        13,
        AgentCount { min: 1, max: 1 },
        Backbone::Kinematic,
        &mut |_| {},
    );
    let big = grouped(&set.batch, &[MAX_JOINT_AGENTS + 1, 1]);
    let (weights, gpu) = backend();
    let mut guard = gpu.lock().unwrap_or_else(|e| e.into_inner());
    let Some(gpu) = guard.as_mut() else {
        return;
    };
    match refine(gpu, &weights.config, &big, &Policy::fixed(1)) {
        Err(Error::Tensor {
            tensor, problem, ..
        }) => {
            assert_eq!(tensor, "agent_offsets");
            assert!(
                problem.contains("scene 0 has 65 agents") && problem.contains("64"),
                "{problem}"
            );
        }
        Err(other) => panic!("expected the size error, got {other}"),
        Ok(_) => panic!("a scene of 65 agents was refined"),
    }
    // Straight to the backend too (no driver in between).
    use smartrefine::schedule::Backend;
    assert!(gpu.start(&big, 1).is_err());
}
