//! The stop rules (`Policy::stop`, `--stop-rule fall|plateau:M`): the iteration counts of a
//! scripted score sequence through the scheduler, and on every compute path (reference, fused,
//! GPU where an adapter exists) the counts the rule gives from the per-state scores of a fixed
//! run. The scheduler is device-independent; the real runs check that each path feeds it.

use crate::gpu_common;

use std::path::Path;
use std::sync::Arc;

use crate::common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::fused::FusedCpuBackend;
use smartrefine::metrics::{probabilities, softmax};
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneBatch};
use smartrefine::schedule::{Backend, Iterated, Policy, ScoreReduce, StopRule, refine};
use smartrefine::{Error, Result};

/// A backend whose scene s scores `script[s][i]` (every mode) after i iterations.
struct Scripted {
    script: Vec<Vec<f32>>,
    k: usize,
}

impl Backend for Scripted {
    fn describe(&self) -> String {
        "scripted".into()
    }
    fn start(&mut self, _batch: &SceneBatch, _max: usize) -> Result<Vec<f32>> {
        Ok(self
            .script
            .iter()
            .flat_map(|q| vec![q[0]; self.k])
            .collect())
    }
    fn iterate(&mut self, _b: &SceneBatch, iteration: usize, active: &[u32]) -> Result<Iterated> {
        let scenes = active
            .iter()
            .map(|&s| {
                (
                    vec![self.script[s as usize][iteration + 1]; self.k],
                    vec![0.0; self.k],
                )
            })
            .collect();
        Ok(Iterated::from_scenes(scenes))
    }
    fn finish(&mut self, _b: &SceneBatch, _out: &mut RefineOutput) -> Result<()> {
        Ok(())
    }
}

fn scripted_counts(script: &[Vec<f32>], stop: StopRule) -> Vec<i32> {
    let config = weights("argo1").config.clone();
    // A valid batch of the weights' sizes (the scheduler checks it), whose numbers the scripted
    // backend ignores.
    let (n, k, t, d) = (script.len(), 2, config.future_steps, config.embed_dim);
    let mut batch = SceneBatch::empty(k, t, d);
    batch.agent_heading = vec![0.0; n];
    batch.agent_origin = vec![[0.0; 2]; n];
    batch.traj = vec![0.0; n * k * t * 2];
    batch.embed = vec![0.0; n * k * d];
    batch.lane_offsets = vec![0; n + 1];
    assert_eq!(config.iterations, 5);
    let policy = Policy {
        stop,
        reduce: ScoreReduce::Max,
        ..Policy::adaptive(0.5, 5)
    };
    let mut backend = Scripted {
        script: script.to_vec(),
        k,
    };
    refine(&mut backend, &config, &batch, &policy)
        .unwrap()
        .iterations
}

#[test]
fn scripted_sequences_stop_where_each_rule_says() {
    let script = vec![
        vec![0.9, 0.9, 0.9, 0.9, 0.9, 0.9],    // skipped: q0 above 0.5
        vec![0.1, 0.2, 0.3, 0.25, 0.4, 0.5],   // falls after iteration 3
        vec![0.1, 0.15, 0.16, 0.17, 0.3, 0.4], // rises by 0.05, then 0.01
        vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6],    // rises by 0.1 every time
        vec![0.2, 0.2, 0.2, 0.2, 0.2, 0.2],    // flat: the paper's rule keeps going
        vec![0.4, 0.3, 0.9, 0.9, 0.9, 0.9],    // falls at once
    ];
    assert_eq!(scripted_counts(&script, StopRule::Fall), [0, 3, 5, 5, 5, 1]);
    assert_eq!(
        scripted_counts(&script, StopRule::Plateau(0.0)),
        [0, 3, 5, 5, 5, 1]
    );
    assert_eq!(
        scripted_counts(&script, StopRule::Plateau(0.02)),
        [0, 3, 2, 5, 1, 1]
    );
    assert_eq!(
        scripted_counts(&script, StopRule::Plateau(0.08)),
        [0, 3, 1, 5, 1, 1]
    );
    assert_eq!(
        scripted_counts(&script, StopRule::Plateau(0.15)),
        [0, 1, 1, 1, 1, 1]
    );
}

#[test]
fn a_bad_margin_is_an_error_naming_the_option() {
    let batch = scenes("argo1");
    let w = weights("argo1");
    let policy = Policy {
        stop: StopRule::Plateau(f32::NAN),
        ..Policy::default_adaptive(5)
    };
    let e = refine(&mut CpuBackend::new(w.clone()), &w.config, &batch, &policy).unwrap_err();
    assert!(
        matches!(e, Error::Input(_)) && e.to_string().contains("stop rule plateau:NaN"),
        "{e}"
    );
}

/// Iterations per scene that `policy` gives from the per-state scores of a fixed run.
fn expected_counts(batch: &SceneBatch, fixed: &RefineOutput, policy: &Policy) -> Vec<i32> {
    let (k, n) = (batch.modes, fixed.max_iterations);
    let prob0 = probabilities(batch, None);
    (0..batch.scenes())
        .map(|s| {
            let q = |i: usize| &fixed.scores[(s * (n + 1) + i) * k..][..k];
            let mut previous = policy.reduce.apply(q(0), &prob0[s * k..(s + 1) * k]);
            if !policy.refines(previous) {
                return 0;
            }
            for i in 1..=n {
                // The logits after iteration i are those of a run of i iterations; Max ignores
                // them.
                let current = policy.reduce.apply(q(i), &softmax(&vec![0.0; k]));
                if i == n || !policy.continues(previous, current) {
                    return i as i32;
                }
                previous = current;
            }
            n as i32
        })
        .collect()
}

/// The shipped argo1 weights (their trained scores make the rules differ on the fixture's scenes).
fn shipped_argo1() -> Arc<Weights> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/argo1-lanes.safetensors");
    Arc::new(Weights::load(&path).unwrap())
}

fn check_path(name: &str, backend: &mut dyn Backend) {
    let w = shipped_argo1();
    let batch = scenes("argo1");
    let fixed = refine(backend, &w.config, &batch, &Policy::fixed(5)).unwrap();
    let mut all = Vec::new();
    for stop in [
        StopRule::Fall,
        StopRule::Plateau(0.03),
        StopRule::Plateau(0.1),
    ] {
        let policy = Policy {
            stop,
            reduce: ScoreReduce::Max,
            ..Policy::adaptive(1.0, 5)
        };
        let got = refine(backend, &w.config, &batch, &policy).unwrap();
        let want = expected_counts(&batch, &fixed, &policy);
        eprintln!("{name} {stop}: {:?}", got.iterations);
        assert_eq!(got.iterations, want, "{name} {stop}");
        all.push(got.iterations);
    }
    assert!(
        all[0] != all[1] || all[1] != all[2],
        "{name}: the rules should differ on these scenes"
    );
}

#[test]
fn every_cpu_path_stops_by_the_rule() {
    let w = shipped_argo1();
    check_path("reference", &mut CpuBackend::new(w.clone()));
    check_path("fused", &mut FusedCpuBackend::new(w));
}

#[test]
fn the_gpu_path_stops_by_the_rule() {
    let w = shipped_argo1();
    if let Some(mut gpu) = gpu_common::gpu_backend(&w) {
        check_path("gpu", &mut gpu);
    }
}
