//! The joint model (docs/joint.md) on the CPU paths: its weights (family, parameters, bad
//! files), scenes of one agent equal the official model bit for bit, the fused path equals the
//! reference, permuting a scene's agents permutes the outputs, scene-level scheduling and its
//! budget, and the errors (a scene over the size limit, nothing written). Parity with
//! the PyTorch twin is in `joint_parity`.

use std::sync::{Arc, Mutex};

use crate::common::{
    ATOL, RTOL, assert_close, bits, grouped, max_abs_err, permuted, refine_on_cpu, rows, scratch,
    smartrefine,
};
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::engine::{Device, Engine};
use smartrefine::model::{MAX_JOINT_AGENTS, ModelFamily, Weights};
use smartrefine::scene::{RefineOutput, SceneBatch, write_batch};
use smartrefine::schedule::{AgentReduce, Backend, Iterated, Policy, refine};
use smartrefine::{Error, Result};

fn joint_weights(config: SynthConfig, seed: u64) -> Weights {
    Weights::initialised_of(config.model_config(), ModelFamily::Joint, seed)
}

/// `count` interacting synthetic scenes of `agents` agents (argo1 horizon, kinematic proposals).
fn traffic(count: usize, agents: AgentCount, seed: u64) -> SceneBatch {
    let set = traffic_set(
        SynthConfig::ARGO1,
        count,
        seed,
        agents,
        Backbone::Kinematic,
        &mut |_| {},
    );
    set.batch
}

fn agents(min: usize, max: usize) -> AgentCount {
    AgentCount { min, max }
}

fn run(weights: &Weights, device: Device, batch: &SceneBatch, policy: &Policy) -> RefineOutput {
    let mut engine = Engine::new(weights.clone(), device).expect("engine");
    engine.refine(batch, policy).expect("refine")
}

fn assert_same(what: &str, a: &RefineOutput, b: &RefineOutput) {
    assert_eq!(bits(&a.traj), bits(&b.traj), "{what}: traj");
    assert_eq!(bits(&a.scale), bits(&b.scale), "{what}: scale");
    assert_eq!(bits(&a.pi), bits(&b.pi), "{what}: pi");
    assert_eq!(bits(&a.scores), bits(&b.scores), "{what}: scores");
    assert_eq!(a.iterations, b.iterations, "{what}: iterations");
    assert_eq!(a.edges, b.edges, "{what}: edges");
}

fn assert_near(what: &str, want: &RefineOutput, got: &RefineOutput) {
    let a = want.agents();
    let (k, t) = (want.modes, want.steps);
    assert_close(
        &format!("{what} traj"),
        &got.traj,
        &want.traj,
        &[a, k, t, 2],
        ATOL,
        RTOL,
    );
    assert_close(
        &format!("{what} scale"),
        &got.scale,
        &want.scale,
        &[a, k, t, 2],
        ATOL,
        RTOL,
    );
    assert_close(
        &format!("{what} pi"),
        &got.pi,
        &want.pi,
        &[a, k],
        ATOL,
        RTOL,
    );
    let i = want.max_iterations;
    assert_close(
        &format!("{what} scores"),
        &got.scores,
        &want.scores,
        &[a, i + 1, k],
        ATOL,
        RTOL,
    );
    assert_eq!(got.iterations, want.iterations, "{what}: iterations");
    assert_eq!(got.edges, want.edges, "{what}: edges");
}

#[test]
fn joint_weights_name_their_family_count_their_parameters_and_round_trip() {
    let joint = joint_weights(SynthConfig::AV2, 1);
    assert_eq!(joint.family(), ModelFamily::Joint);
    assert_eq!(joint.parameter_count(), 514_558, "docs/joint.md");
    assert_eq!(joint.official().parameter_count(), 377_854, "docs/model.md");
    let dir = scratch("joint_weights_round_trip");
    let path = dir.join("joint.safetensors");
    joint.to_writer().write_atomic(&path).expect("write");
    assert_eq!(Weights::load(&path).expect("load"), joint);
    let official = dir.join("official.safetensors");
    joint
        .official()
        .to_writer()
        .write_atomic(&official)
        .expect("write");
    let loaded = Weights::load(&official).expect("load");
    assert_eq!(loaded.family(), ModelFamily::Official);

    let (ok, stdout, stderr) = smartrefine(&["info", "--weights", path.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("model            joint"), "{stdout}");
    assert!(stdout.contains("parameters       514558"), "{stdout}");
    let made = dir.join("made.safetensors");
    let (ok, stdout, stderr) = smartrefine(&[
        "init-weights",
        "--config",
        "av2",
        "--model",
        "joint",
        "--seed",
        "1",
        "--out",
        made.to_str().unwrap(),
    ]);
    assert!(
        ok && stdout.contains("joint") && stdout.contains("514558"),
        "{stdout}{stderr}"
    );
    assert_eq!(
        Weights::load(&made).expect("load"),
        joint,
        "init-weights makes the same model"
    );
}

#[test]
fn broken_joint_weights_are_refused_naming_the_tensor() {
    let dir = scratch("joint_broken_weights");
    let good = dir.join("good.safetensors");
    joint_weights(SynthConfig::ARGO1, 2)
        .to_writer()
        .write_atomic(&good)
        .expect("write");
    let mut raw = crate::common::RawFile::load(&good);
    let bad = dir.join("bad.safetensors");
    let check = |raw: &crate::common::RawFile, needles: &[&str]| {
        raw.save(&bad);
        let e = Weights::load(&bad).expect_err("refused").to_string();
        for n in needles {
            assert!(e.contains(n), "`{n}` not in: {e}");
        }
    };
    let name = "interact_encoder.1.lin_src.weight";
    let (_, data) = raw.get_f32(name);
    raw.set_f32(name, vec![64, 32], &data[..64 * 32]);
    check(&raw, &[name, "[64, 32]", "[64, 64]"]);
    raw.set_f32(name, vec![64, 64], &data);
    raw.remove("interact_encoder.0.edge_embed.0.weight");
    check(&raw, &["interact_encoder.0.edge_embed.0.weight", "missing"]);
    let mut raw = crate::common::RawFile::load(&good);
    raw.metadata.remove("model");
    check(&raw, &["interact_encoder.", "model = joint"]);
    raw.metadata.insert("model".into(), "braided".into());
    check(&raw, &["model", "braided"]);
}

#[test]
fn scenes_of_one_agent_compute_the_official_model_bit_for_bit() {
    let joint = joint_weights(SynthConfig::ARGO1, 3);
    let official = joint.official();
    let batch = traffic(6, agents(1, 1), 5);
    assert!(batch.scenes() == batch.agents());
    for device in [Device::Reference, Device::Cpu] {
        for (name, policy) in [
            ("fixed", Policy::fixed(5)),
            ("adaptive", Policy::default_adaptive(5)),
            ("budget 1.5", Policy::fixed(5).with_budget(1.5)),
        ] {
            let a = run(&joint, device, &batch, &policy);
            let b = run(&official, device, &batch, &policy);
            assert_same(&format!("{device} {name}"), &a, &b);
        }
    }
}

#[test]
fn the_interaction_acts_and_the_fused_path_equals_the_reference() {
    let joint = joint_weights(SynthConfig::ARGO1, 4);
    let batch = traffic(3, agents(2, 6), 7);
    assert!(batch.agents() > batch.scenes());
    let policy = Policy::fixed(5);
    let reference = run(&joint, Device::Reference, &batch, &policy);
    let fused = run(&joint, Device::Cpu, &batch, &policy);
    assert_near("fused vs reference", &reference, &fused);
    eprintln!(
        "joint fused vs reference: traj {:.2e}, scale {:.2e}, pi {:.2e}, scores {:.2e}",
        max_abs_err(&fused.traj, &reference.traj),
        max_abs_err(&fused.scale, &reference.scale),
        max_abs_err(&fused.pi, &reference.pi),
        max_abs_err(&fused.scores, &reference.scores)
    );
    let alone = run(&joint.official(), Device::Reference, &batch, &policy);
    let moved = max_abs_err(&reference.traj, &alone.traj);
    assert!(
        moved > 1e-3,
        "the interaction changes the trajectories ({moved})"
    );
}

#[test]
fn permuting_the_agents_of_a_scene_permutes_the_outputs() {
    let joint = joint_weights(SynthConfig::ARGO1, 6);
    let batch = traffic(3, agents(3, 5), 9);
    let reverse = |n: usize| (0..n).rev().collect::<Vec<_>>();
    let rotate = |n: usize| (0..n).map(|i| (i + 1) % n).collect::<Vec<_>>();
    for device in [Device::Reference, Device::Cpu] {
        let policy = Policy::fixed(5);
        let base = run(&joint, device, &batch, &policy);
        for (name, order) in [
            ("reversed", &reverse as &dyn Fn(usize) -> Vec<usize>),
            ("rotated", &rotate),
        ] {
            let (moved, agents) = permuted(&batch, order);
            let out = run(&joint, device, &moved, &policy);
            assert_near(&format!("{device} {name}"), &rows(&base, &agents), &out);
        }
    }
}

/// A backend that records the agents every iteration was asked for.
struct Recording<B: Backend> {
    inner: B,
    calls: Arc<Mutex<Vec<Vec<u32>>>>,
}

impl<B: Backend> Backend for Recording<B> {
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn joint(&self) -> bool {
        self.inner.joint()
    }
    fn start(&mut self, batch: &SceneBatch, max_iterations: usize) -> Result<Vec<f32>> {
        self.inner.start(batch, max_iterations)
    }
    fn iterate(
        &mut self,
        batch: &SceneBatch,
        iteration: usize,
        active: &[u32],
    ) -> Result<Iterated> {
        self.calls.lock().unwrap().push(active.to_vec());
        self.inner.iterate(batch, iteration, active)
    }
    fn finish(&mut self, batch: &SceneBatch, out: &mut RefineOutput) -> Result<()> {
        self.inner.finish(batch, out)
    }
}

fn recorded(
    weights: &Weights,
    batch: &SceneBatch,
    policy: &Policy,
) -> (RefineOutput, Vec<Vec<u32>>) {
    let calls = Arc::new(Mutex::new(Vec::new()));
    let mut backend = Recording {
        inner: smartrefine::fused::FusedCpuBackend::new(Arc::new(weights.clone())),
        calls: calls.clone(),
    };
    let out = refine(&mut backend, &weights.config, batch, policy).expect("refine");
    let calls = calls.lock().unwrap().clone();
    (out, calls)
}

/// The scenes an active list holds, checking that it holds each of them whole.
fn whole_scenes(batch: &SceneBatch, active: &[u32]) -> Vec<usize> {
    let mut scenes: Vec<usize> = active.iter().map(|&a| batch.scene_of(a as usize)).collect();
    scenes.dedup();
    let expect: Vec<u32> = scenes
        .iter()
        .flat_map(|&s| batch.agent_range(s).map(|a| a as u32))
        .collect();
    assert_eq!(active, expect.as_slice(), "whole scenes only");
    scenes
}

#[test]
fn a_scenes_agents_are_scheduled_together_and_a_budget_counts_agent_iterations() {
    let joint = joint_weights(SynthConfig::ARGO1, 8);
    let batch = traffic(8, agents(1, 5), 11);
    let (s, a) = (batch.scenes(), batch.agents());
    let (k, n) = (batch.modes, 5);

    // Fixed: every scene in every round.
    let (out, calls) = recorded(&joint, &batch, &Policy::fixed(n));
    assert_eq!(calls.len(), n);
    for c in &calls {
        assert_eq!(whole_scenes(&batch, c).len(), s, "every scene dispatched");
    }
    assert!(out.iterations.iter().all(|&i| i == n as i32));

    // Adaptive, each agent reduction: decisions per scene from the reduced agents' scores.
    for reduce in AgentReduce::ALL {
        for threshold in [0.3, 0.5, 0.7] {
            let policy = Policy {
                agents: reduce,
                stop: smartrefine::schedule::StopRule::Fall,
                ..Policy::adaptive(threshold, n)
            };
            let (out, calls) = recorded(&joint, &batch, &policy);
            let mut dispatched = vec![0; s];
            for c in &calls {
                for scene in whole_scenes(&batch, c) {
                    dispatched[scene] += 1;
                }
            }
            for scene in 0..s {
                let range = batch.agent_range(scene);
                for agent in range.clone() {
                    assert_eq!(out.iterations[agent], dispatched[scene], "scene {scene}");
                }
                let score = |agent: usize, it: usize| {
                    let q = &out.scores[(agent * (n + 1) + it) * k..][..k];
                    q.iter().copied().fold(f32::NEG_INFINITY, f32::max)
                };
                let scene_score = |it: usize| {
                    reduce.apply(&range.clone().map(|a| score(a, it)).collect::<Vec<_>>())
                };
                let skipped = scene_score(0) > threshold;
                assert_eq!(
                    dispatched[scene] == 0,
                    skipped,
                    "{reduce} {threshold}: scene {scene}"
                );
                // The paper's rule: ran on while the scene's score did not fall.
                let ran = dispatched[scene] as usize;
                for it in 1..ran {
                    assert!(
                        scene_score(it) >= scene_score(it - 1),
                        "scene {scene} went on after a fall"
                    );
                }
                if ran > 0 && ran < n {
                    assert!(
                        scene_score(ran) < scene_score(ran - 1),
                        "scene {scene} stopped without a fall"
                    );
                }
            }
        }
    }

    // A budget of B iterations per agent: at most floor(B x A) agent-iterations, whole scenes.
    for budget in [0.0f32, 0.5, 1.0, 2.5, 5.0] {
        let (out, calls) = recorded(&joint, &batch, &Policy::fixed(n).with_budget(budget));
        let spent: i64 = out.iterations.iter().map(|&i| i64::from(i)).sum();
        let dispatched: usize = calls.iter().map(|c| c.len()).sum();
        assert_eq!(spent as usize, dispatched);
        let allowed = (f64::from(budget) * a as f64 + 1e-6).floor() as i64;
        assert!(spent <= allowed, "budget {budget}: {spent} > {allowed}");
        for c in &calls {
            whole_scenes(&batch, c);
        }
        if budget >= 5.0 {
            assert_eq!(
                spent,
                (a * n) as i64,
                "a budget that pays for everything spends it"
            );
        }
        if budget == 1.0 {
            assert!(
                spent > 0,
                "a budget of one iteration per agent refines something"
            );
        }
    }
}

#[test]
fn a_scene_over_the_limit_is_refused_and_nothing_is_written() {
    let joint = joint_weights(SynthConfig::ARGO1, 9);
    // 66 agents as one scene of 65 and one of 1.
    let big = grouped(&traffic(66, agents(1, 1), 13), &[MAX_JOINT_AGENTS + 1, 1]);
    let small = traffic(1, agents(2, 2), 13);
    for device in [Device::Reference, Device::Cpu] {
        let mut engine = Engine::new(joint.clone(), device).expect("engine");
        match engine.refine(&big, &Policy::fixed(1)) {
            Err(Error::Tensor {
                tensor, problem, ..
            }) => {
                assert_eq!(tensor, "agent_offsets");
                assert!(
                    problem.contains("scene 0 has 65 agents") && problem.contains("64"),
                    "{problem}"
                );
            }
            Err(other) => panic!("{device}: expected the size error, got {other}"),
            Ok(_) => panic!("{device}: a scene of 65 agents was refined"),
        }
        engine
            .refine(&small, &Policy::fixed(1))
            .expect("a scene of two is fine");
    }
    // The official model refines agents alone: no limit.
    run(
        &joint.official(),
        Device::Cpu,
        &big.select(&[0]),
        &Policy::fixed(1),
    );

    // (The GPU refuses it too: tests/gpu_joint.rs.)
    let dir = scratch("joint_refused_writes_nothing");
    let (weights, scenes, out) = (
        dir.join("joint.safetensors"),
        dir.join("big.safetensors"),
        dir.join("out.safetensors"),
    );
    joint.to_writer().write_atomic(&weights).expect("write");
    write_batch(&big, &scenes).expect("write");
    let (ok, _, stderr) = refine_on_cpu(
        weights.to_str().unwrap(),
        scenes.to_str().unwrap(),
        out.to_str().unwrap(),
        &[],
    );
    assert!(!ok && stderr.contains("65 agents"), "{stderr}");
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(
        !out.exists() && left.len() == 2,
        "nothing written: {left:?}"
    );
}
