//! The joint model (docs/joint.md) on the GPU: the interaction kernels and the per-scene
//! scheduling reproduce the PyTorch twin on the joint fixture (scenes of 1, 2, 8 and 30
//! agents, av2 sizes, five fixed iterations: within 5e-4 + 1e-4 |ref| per element, neighbour
//! counts exact), the f64 reference on it, and the fused CPU path (fixed, adaptive, under a
//! budget, in chunks of whole scenes); permuting a scene's agents permutes the outputs; a scene
//! of one agent is the official model bit for bit; a scene over `MAX_JOINT_AGENTS` is refused
//! naming it. One GPU backend (the tiled attention kernel, quick to compile on software
//! adapters) serves every test of this binary, and the fixed run of the whole fixture is made
//! once.

mod common;
mod gpu_common;

use std::sync::{Arc, Mutex, OnceLock};

use common::{Expected, assert_official, assert_same, grouped, permuted, rows, scenes, weights};
use gpu_common::assert_outputs_match;
use smartrefine::Error;
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::engine::{Device, Engine};
use smartrefine::gpu::{AttendKind, GpuBackend};
use smartrefine::model::{MAX_JOINT_AGENTS, Weights};
use smartrefine::scene::{RefineOutput, SceneBatch};
use smartrefine::schedule::{Backend, Policy, refine};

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

/// The whole fixture, its five fixed iterations on the GPU (made once; `None`: no adapter).
fn fixture_on_gpu() -> Option<&'static RefineOutput> {
    static OUT: OnceLock<Option<RefineOutput>> = OnceLock::new();
    OUT.get_or_init(|| {
        let iterations = backend().0.config.iterations;
        on_gpu(&scenes("joint"), &Policy::fixed(iterations), None)
    })
    .as_ref()
}

fn on_device(
    weights: &Weights,
    device: Device,
    batch: &SceneBatch,
    policy: &Policy,
) -> RefineOutput {
    let mut engine = Engine::new(weights.clone(), device).expect("engine");
    engine.refine(batch, policy).expect("cpu refine")
}

/// The fixture's scenes of 1, 2 and 8 agents (the 30-agent scene runs in the fixed tests).
fn small_scenes() -> SceneBatch {
    let batch = scenes("joint").select(&[0, 1, 2]);
    assert_eq!(batch.agents(), 11);
    batch
}

#[test]
fn the_gpu_equals_the_pytorch_twin() {
    let Some(out) = fixture_on_gpu() else {
        return;
    };
    // A t* flipped at one of the 30-agent scene's near-ties (the fixture's `closest_gap`)
    // would move the outputs past the tolerance; the CPU paths show none flips there.
    assert_official("gpu joint", out, "joint");
    assert!(Expected::load("joint").file.shape("closest").is_some());
}

#[test]
fn the_gpu_equals_the_reference_and_the_fused_path_on_the_fixture() {
    let Some(gpu) = fixture_on_gpu() else {
        return;
    };
    let (weights, batch) = (&backend().0, scenes("joint"));
    let policy = Policy::fixed(weights.config.iterations);
    for device in [Device::Reference, Device::Cpu] {
        let cpu = on_device(weights, device, &batch, &policy);
        assert_outputs_match(&format!("joint fixed, gpu vs {device}"), gpu, &cpu);
    }
}

#[test]
fn the_gpu_equals_the_fused_path_adaptive_under_a_budget_and_in_chunks() {
    let batch = small_scenes();
    let weights = backend().0.clone();
    let n = weights.config.iterations;
    for (name, policy, cap) in [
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
        let cpu = on_device(&weights, Device::Cpu, &batch, &policy);
        assert_outputs_match(&format!("joint {name}"), &gpu, &cpu);
    }
}

#[test]
fn permuting_the_agents_of_a_scene_permutes_the_outputs() {
    // The scenes of 2 and 8 agents, reversed and rotated.
    let batch = scenes("joint").select(&[1, 2]);
    let policy = Policy::fixed(2);
    let Some(base) = on_gpu(&batch, &policy, None) else {
        return;
    };
    let reverse = |n: usize| (0..n).rev().collect::<Vec<_>>();
    let rotate = |n: usize| (0..n).map(|i| (i + 1) % n).collect::<Vec<_>>();
    for (name, order) in [
        ("reversed", &reverse as &dyn Fn(usize) -> Vec<usize>),
        ("rotated", &rotate),
    ] {
        let (moved, agents) = permuted(&batch, order);
        let out = on_gpu(&moved, &policy, None).expect("the adapter found before");
        // The softmax sums run in agent order: the last bits may move, nothing else.
        assert_outputs_match(&format!("gpu {name}"), &out, &rows(&base, &agents));
    }
}

#[test]
fn a_scene_of_one_agent_is_the_official_model_bit_for_bit() {
    let (weights, _) = backend();
    // The fixture's one-agent scene, and one of the 8-agent scene's agents alone.
    let joint = scenes("joint");
    let alone = joint.select(&[0]);
    let eight = joint.select(&[2]).one_agent_scenes().select(&[3]);
    let Some(mut official) =
        gpu_common::gpu_backend_with(&Arc::new(weights.official()), AttendKind::Tiled)
    else {
        return;
    };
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
    let is_the_size_error = |e: Error| match e {
        Error::Tensor {
            tensor, problem, ..
        } => {
            assert_eq!(tensor, "agent_offsets");
            assert!(
                problem.contains("scene 0 has 65 agents") && problem.contains("64"),
                "{problem}"
            );
        }
        other => panic!("expected the size error, got {other}"),
    };
    match refine(gpu, &weights.config, &big, &Policy::fixed(1)) {
        Err(e) => is_the_size_error(e),
        Ok(_) => panic!("a scene of 65 agents was refined"),
    }
    // Straight to the backend too (no driver in between).
    match gpu.start(&big, 1) {
        Err(e) => is_the_size_error(e),
        Ok(_) => panic!("the backend started a scene of 65 agents"),
    }
}
