//! Compute budgets (`Policy::budget`, `--budget`): a batch never spends more than
//! floor(B x S + 1e-6) scene-iterations, each round refines the lowest-scored running scenes its
//! share pays for, the skip and stop rules still hold, a budget large enough is plain adaptive
//! refinement, a batch run in chunks keeps the bound chunk by chunk, and the reference, fused
//! and GPU paths agree.
//!
//! The rule is checked against the per-scene states of fixed runs on the same path: a scene's
//! scores and logits after i iterations do not depend on the schedule or the batch around it.

use crate::gpu_common;

use std::sync::Arc;

use crate::common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::fused::FusedCpuBackend;
use smartrefine::metrics::{probabilities, softmax};
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneBatch};
use smartrefine::schedule::{Backend, BudgetSplit, Iterated, Policy, ScoreReduce, refine};

/// Every scene's state after i = 0..=I iterations on the fused path.
struct States {
    k: usize,
    /// `[i]`: scores `[S, K]`, probabilities `[S, K]`, trajectories `[S, K, T, 2]`.
    scores: Vec<Vec<f32>>,
    prob: Vec<Vec<f32>>,
    traj: Vec<Vec<f32>>,
}

impl States {
    fn of(weights: &Arc<Weights>, batch: &SceneBatch) -> Self {
        let (s, k, n) = (batch.scenes(), batch.modes, weights.config.iterations);
        let mut backend = FusedCpuBackend::new(weights.clone());
        let fixed: Vec<RefineOutput> = (1..=n)
            .map(|i| refine(&mut backend, &weights.config, batch, &Policy::fixed(i)).unwrap())
            .collect();
        let last = &fixed[n - 1];
        let scores = (0..=n)
            .map(|i| {
                (0..s)
                    .flat_map(|sc| last.scores[(sc * (n + 1) + i) * k..][..k].to_vec())
                    .collect()
            })
            .collect();
        let mut prob = vec![probabilities(batch, None)];
        prob.extend(
            fixed
                .iter()
                .map(|o| o.pi.chunks_exact(k).flat_map(softmax).collect()),
        );
        let mut traj = vec![batch.traj.clone()];
        traj.extend(fixed.iter().map(|o| o.traj.clone()));
        Self {
            k,
            scores,
            prob,
            traj,
        }
    }

    fn reduced(&self, policy: &Policy, scene: usize, state: usize) -> f32 {
        let at = scene * self.k..(scene + 1) * self.k;
        policy
            .reduce
            .apply(&self.scores[state][at.clone()], &self.prob[state][at])
    }
}

/// What a run's decisions exercised, summed over runs.
#[derive(Debug, Default)]
struct Seen {
    skipped: usize,
    stopped_by_score: usize,
    dropped_by_budget: usize,
}

/// Walks the rounds of `out` and checks each against the rule; returns what happened.
fn check_rounds(what: &str, policy: &Policy, out: &RefineOutput, st: &States) -> Seen {
    let s = out.agents();
    let n = policy.max_iterations;
    let ran = |scene: usize| out.iterations[scene] as usize;
    let mut seen = Seen::default();
    let mut running: Vec<usize> = (0..s)
        .filter(|&sc| policy.refines(st.reduced(policy, sc, 0)))
        .collect();
    seen.skipped += s - running.len();
    let total = policy.total_budget(s);
    let mut remaining = total;
    for i in 0..n {
        let refined: Vec<usize> = (0..s).filter(|&sc| ran(sc) > i).collect();
        assert!(
            refined.iter().all(|sc| running.contains(sc)),
            "{what} round {i}: refined {refined:?}, running {running:?}"
        );
        match remaining.as_mut() {
            Some(r) => {
                let quota = policy.round_quota(*r, n - i) as usize;
                assert_eq!(
                    refined.len(),
                    running.len().min(quota),
                    "{what} round {i}: remaining {r}, quota {quota}"
                );
                let key = |sc: usize| (st.reduced(policy, sc, i), sc);
                for &a in &refined {
                    for &b in running.iter().filter(|b| !refined.contains(b)) {
                        let (ka, kb) = (key(a), key(b));
                        assert!(
                            ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1)).is_lt(),
                            "{what} round {i}: scene {a} ({}) refined before {b} ({})",
                            ka.0,
                            kb.0
                        );
                    }
                }
                seen.dropped_by_budget += running.len() - refined.len();
                *r -= refined.len() as u64;
            }
            None => assert_eq!(refined, running, "{what} round {i}"),
        }
        running = refined
            .iter()
            .copied()
            .filter(|&sc| {
                let go = policy.continues(st.reduced(policy, sc, i), st.reduced(policy, sc, i + 1));
                seen.stopped_by_score += usize::from(!go && i + 1 < n);
                go
            })
            .collect();
    }
    let spent: u64 = out.iterations.iter().map(|&i| i as u64).sum();
    if let Some(total) = total {
        assert!(spent <= total, "{what}: spent {spent} of {total}");
    }
    // Every scene returns its state after the iterations it ran.
    let (k, per) = (st.k, out.modes * out.steps * 2);
    for sc in 0..s {
        let r = ran(sc);
        assert_eq!(
            out.traj[sc * per..(sc + 1) * per],
            st.traj[r][sc * per..(sc + 1) * per],
            "{what}: scene {sc} traj after {r}"
        );
        let scores = &out.scores[sc * (n + 1) * k..(sc + 1) * (n + 1) * k];
        for i in 0..=n {
            let got = &scores[i * k..(i + 1) * k];
            if i <= r {
                assert_eq!(
                    got,
                    &st.scores[i][sc * k..(sc + 1) * k],
                    "{what}: {sc} q{i}"
                );
            } else {
                assert!(got.iter().all(|q| q.is_nan()), "{what}: {sc} q{i} NaN");
            }
        }
    }
    seen
}

/// Halfway between the two middle reduced initial scores: half of the scenes are skipped, and
/// no score sits on the threshold (where the paths' rounding could decide differently).
fn median_threshold(policy: &Policy, st: &States, scenes: usize) -> f32 {
    let mut q: Vec<f32> = (0..scenes).map(|s| st.reduced(policy, s, 0)).collect();
    q.sort_by(f32::total_cmp);
    (q[scenes / 2 - 1] + q[scenes / 2]) / 2.0
}

#[test]
fn budgets_bound_the_work_and_refine_the_lowest_scored_scenes_first() {
    let mut seen = Seen::default();
    let mut runs = 0;
    for (case, reductions) in [
        ("bench32", &[ScoreReduce::Min, ScoreReduce::Weighted][..]),
        ("argo1", &[ScoreReduce::Top][..]),
    ] {
        let weights = weights(case);
        let batch = scenes(case);
        let st = States::of(&weights, &batch);
        let mut backend = FusedCpuBackend::new(weights.clone());
        let n = weights.config.iterations;
        for &reduce in reductions {
            let base = Policy {
                reduce,
                ..Policy::adaptive(0.5, n)
            };
            let threshold = median_threshold(&base, &st, batch.scenes());
            for split in BudgetSplit::ALL {
                for budget in [0.0, 0.5, 1.0, 1.7, 2.0, 3.0] {
                    for fixed in [false, true] {
                        let policy = Policy {
                            threshold,
                            fixed,
                            split,
                            ..base.clone().with_budget(budget)
                        };
                        let what = format!(
                            "{case} {reduce} {split} B={budget}{}",
                            if fixed { " fixed" } else { "" }
                        );
                        let out = refine(&mut backend, &weights.config, &batch, &policy).unwrap();
                        let s = check_rounds(&what, &policy, &out, &st);
                        seen.skipped += s.skipped;
                        seen.stopped_by_score += s.stopped_by_score;
                        seen.dropped_by_budget += s.dropped_by_budget;
                        runs += 1;
                    }
                }
            }
        }
    }
    eprintln!("{runs} runs: {seen:?}");
    assert!(
        seen.skipped > 0 && seen.stopped_by_score > 0 && seen.dropped_by_budget > 0,
        "the runs should skip scenes, stop some on their score and drop some for the budget: \
         {seen:?}"
    );
}

#[test]
fn skip_and_stop_hold_under_a_budget() {
    let weights = weights("bench32");
    let batch = scenes("bench32");
    let st = States::of(&weights, &batch);
    let n = weights.config.iterations;
    let base = Policy::adaptive(0.5, n);
    let policy = Policy {
        threshold: median_threshold(&base, &st, batch.scenes()),
        ..base.with_budget(2.0)
    };
    let out = refine(
        &mut FusedCpuBackend::new(weights.clone()),
        &weights.config,
        &batch,
        &policy,
    )
    .unwrap();
    for s in 0..batch.scenes() {
        let ran = out.iterations[s] as usize;
        if st.reduced(&policy, s, 0) > policy.threshold {
            assert_eq!(ran, 0, "scene {s} is above the threshold: skipped");
        }
        for i in 1..ran {
            assert!(
                st.reduced(&policy, s, i) >= st.reduced(&policy, s, i - 1),
                "scene {s} ran iteration {} after its score fell at {i}",
                i + 1
            );
        }
    }
}

fn same_bits(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what} length");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x.to_bits(), y.to_bits(), "{what} element {i}: {x} vs {y}");
    }
}

fn same_outputs(what: &str, a: &RefineOutput, b: &RefineOutput) {
    assert_eq!(a.iterations, b.iterations, "{what} iterations");
    assert_eq!(a.edges, b.edges, "{what} edges");
    same_bits(&format!("{what} traj"), &a.traj, &b.traj);
    same_bits(&format!("{what} scale"), &a.scale, &b.scale);
    same_bits(&format!("{what} pi"), &a.pi, &b.pi);
    same_bits(&format!("{what} scores"), &a.scores, &b.scores);
}

#[test]
fn a_large_enough_budget_is_plain_adaptive_refinement() {
    let weights = weights("bench32");
    let batch = scenes("bench32");
    let n = weights.config.iterations;
    let mut backend = FusedCpuBackend::new(weights.clone());
    let mut run = |p: &Policy| refine(&mut backend, &weights.config, &batch, p).unwrap();
    for plain in [
        Policy::adaptive(0.4, n),
        Policy::fixed(n),
        Policy::adaptive(1.0, 3),
    ] {
        let want = run(&plain);
        for split in BudgetSplit::ALL {
            for budget in [plain.max_iterations as f32, 7.5] {
                let policy = Policy {
                    split,
                    ..plain.clone().with_budget(budget)
                };
                same_outputs(&format!("{policy:?}"), &run(&policy), &want);
            }
        }
    }
}

/// A backend that takes at most `cap` scenes at a time, so that the driver runs chunks.
struct Chunked<B> {
    inner: B,
    cap: usize,
}

impl<B: Backend> Backend for Chunked<B> {
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn max_batch_scenes(&self, _: &SceneBatch) -> usize {
        self.cap
    }
    fn start(&mut self, b: &SceneBatch, n: usize) -> smartrefine::Result<Vec<f32>> {
        self.inner.start(b, n)
    }
    fn iterate(&mut self, b: &SceneBatch, i: usize, a: &[u32]) -> smartrefine::Result<Iterated> {
        self.inner.iterate(b, i, a)
    }
    fn finish(&mut self, b: &SceneBatch, out: &mut RefineOutput) -> smartrefine::Result<()> {
        self.inner.finish(b, out)
    }
}

#[test]
fn a_chunked_batch_gives_each_chunk_the_budget_of_its_scenes() {
    let weights = weights("bench32");
    let batch = scenes("bench32");
    let policy = Policy::adaptive(1.0, weights.config.iterations).with_budget(1.5);
    let cap = 5;
    let mut chunked = Chunked {
        inner: FusedCpuBackend::new(weights.clone()),
        cap,
    };
    let out = refine(&mut chunked, &weights.config, &batch, &policy).unwrap();
    let spent: i32 = out.iterations.iter().sum();
    assert!(spent as u64 <= policy.total_budget(batch.scenes()).unwrap());
    let mut alone = FusedCpuBackend::new(weights.clone());
    let all: Vec<usize> = (0..batch.scenes()).collect();
    for (c, part) in all.chunks(cap).enumerate() {
        let want = refine(&mut alone, &weights.config, &batch.select(part), &policy).unwrap();
        let got: Vec<i32> = part.iter().map(|&s| out.iterations[s]).collect();
        assert_eq!(got, want.iterations, "chunk {c}");
        let chunk_spent: i32 = got.iter().sum();
        assert!(chunk_spent as u64 <= policy.total_budget(part.len()).unwrap());
    }
}

#[test]
fn reference_fused_and_gpu_agree_under_a_budget() {
    let weights = weights("argo1");
    let batch = scenes("argo1");
    let st = States::of(&weights, &batch);
    let n = weights.config.iterations;
    let base = Policy {
        reduce: ScoreReduce::Top,
        ..Policy::adaptive(0.5, n)
    };
    let policies = [
        Policy {
            threshold: median_threshold(&base, &st, batch.scenes()),
            ..base.clone().with_budget(1.5)
        },
        Policy {
            reduce: ScoreReduce::Weighted,
            threshold: 1.0,
            ..base.clone().with_budget(2.0)
        },
        Policy {
            reduce: ScoreReduce::Weighted,
            ..Policy::adaptive(1.0, n)
        },
    ];
    let mut reference = CpuBackend::new(weights.clone());
    let mut fused = FusedCpuBackend::new(weights.clone());
    // The tiled attention kernel: quick to compile on software adapters.
    let mut gpu = gpu_common::gpu_backend_with(&weights, smartrefine::gpu::AttendKind::Tiled);
    for policy in &policies {
        let want = refine(&mut reference, &weights.config, &batch, policy).unwrap();
        let got = refine(&mut fused, &weights.config, &batch, policy).unwrap();
        let what = format!("{} B={:?}", policy.reduce, policy.budget);
        assert_eq!(got.iterations, want.iterations, "fused {what}");
        assert_close(
            &format!("fused {what} traj"),
            &got.traj,
            &want.traj,
            &[got.traj.len()],
            ATOL,
            RTOL,
        );
        eprintln!("{what}: iterations {:?}", want.iterations);
        if let Some(gpu) = gpu.as_mut() {
            let got = refine(gpu, &weights.config, &batch, policy).unwrap();
            gpu_common::assert_outputs_match(&format!("gpu {what}"), &got, &want);
            // Chunks of 3 scenes on the GPU decide as chunks of 3 on the CPU.
            gpu.set_scene_cap(Some(3));
            let got = refine(gpu, &weights.config, &batch, policy).unwrap();
            gpu.set_scene_cap(None);
            let mut chunked = Chunked {
                inner: CpuBackend::new(weights.clone()),
                cap: 3,
            };
            let want = refine(&mut chunked, &weights.config, &batch, policy).unwrap();
            gpu_common::assert_outputs_match(&format!("gpu {what} chunks of 3"), &got, &want);
        }
    }
}
