//! Adaptive refinement (Algorithm 1) on the CPU path against the official per-iteration outputs:
//! a scene that stops after iteration n must equal the official state after n iterations, for
//! every score reduction (top and weighted weigh the modes by the batch's probabilities before
//! refinement - uniform in the fixtures - and by the softmax of the iteration's logits after).
//! The stop rule is the paper's (`StopRule::Fall`), which the official outputs follow.

use crate::common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::metrics::softmax;
use smartrefine::scene::RefineOutput;
use smartrefine::schedule::{Policy, ScoreReduce, StopRule, refine};

/// Algorithm 1 applied to the official scores and logits (`pi_iter` [S, I, K]): the iterations
/// each scene should run.
fn expected_iterations(
    scores: &[f32],
    pi_iter: &[f32],
    s: usize,
    i1: usize,
    k: usize,
    policy: &Policy,
) -> usize {
    let reduced = |i: usize| {
        let prob = if i == 0 {
            vec![1.0 / k as f32; k]
        } else {
            softmax(&pi_iter[(s * (i1 - 1) + i - 1) * k..][..k])
        };
        policy
            .reduce
            .apply(&scores[(s * i1 + i) * k..(s * i1 + i + 1) * k], &prob)
    };
    if policy.fixed {
        return policy.max_iterations;
    }
    if reduced(0) > policy.threshold {
        return 0;
    }
    for n in 1..=policy.max_iterations {
        if n == policy.max_iterations || reduced(n) < reduced(n - 1) {
            return n;
        }
    }
    unreachable!()
}

/// Checks every scene of `out` against the official state after its iteration count; returns
/// the counts of (skipped, stopped early, ran to the end).
pub(crate) fn check_against_official(
    case: &str,
    out: &RefineOutput,
    policy: &Policy,
) -> (usize, usize, usize) {
    let e = Expected::load(case);
    let (scores_shape, scores) = e.f32("scores");
    let (s_n, i1, k) = (scores_shape[0], scores_shape[1], scores_shape[2]);
    let (traj_shape, traj_iter) = e.f32("traj_iter");
    let (_, scale_iter) = e.f32("scale_iter");
    let (_, pi_iter) = e.f32("pi_iter");
    let edges = e.i32("edges");
    let t = traj_shape[3];
    let (per, n_seg) = (k * t * 2, out.segments);
    let mut tally = (0, 0, 0);
    for s in 0..s_n {
        let n = expected_iterations(&scores, &pi_iter, s, i1, k, policy);
        assert_eq!(
            out.iterations[s] as usize, n,
            "{case} scene {s}: iterations"
        );
        match n {
            0 => tally.0 += 1,
            n if n < policy.max_iterations => tally.1 += 1,
            _ => tally.2 += 1,
        }
        let at = |what: &str| format!("{case} scene {s} after {n} iterations: {what}");
        let traj_want = &traj_iter[(s * i1 + n) * per..][..per];
        assert_close(
            &at("traj"),
            &out.traj[s * per..][..per],
            traj_want,
            &[k, t, 2],
            ATOL,
            RTOL,
        );
        if n == 0 {
            assert!(
                out.scale[s * per..][..per].iter().all(|v| v.is_nan()),
                "{}",
                at("scale NaN")
            );
            assert!(
                out.pi[s * k..][..k].iter().all(|&v| v == 0.0),
                "{}",
                at("pi 0")
            );
        } else {
            let i = i1 - 1;
            let scale_want = &scale_iter[(s * i + n - 1) * per..][..per];
            assert_close(
                &at("scale"),
                &out.scale[s * per..][..per],
                scale_want,
                &[k, t, 2],
                ATOL,
                RTOL,
            );
            let pi_want = &pi_iter[(s * i + n - 1) * k..][..k];
            assert_close(&at("pi"), &out.pi[s * k..][..k], pi_want, &[k], ATOL, RTOL);
        }
        let m = out.max_iterations;
        for i in 0..=m {
            let got = &out.scores[(s * (m + 1) + i) * k..][..k];
            if i <= n {
                assert_close(
                    &at(&format!("scores[{i}]")),
                    got,
                    &scores[(s * i1 + i) * k..][..k],
                    &[k],
                    ATOL,
                    RTOL,
                );
            } else {
                assert!(
                    got.iter().all(|v| v.is_nan()),
                    "{}",
                    at(&format!("scores[{i}] NaN"))
                );
            }
        }
        for i in 0..m {
            let got = &out.edges[(s * m + i) * n_seg * k..][..n_seg * k];
            if i < n {
                assert_exact(
                    &at(&format!("edges[{i}]")),
                    got,
                    &edges[(s * (i1 - 1) + i) * n_seg * k..][..n_seg * k],
                    &[n_seg, k],
                );
            } else {
                assert!(
                    got.iter().all(|&v| v == 0),
                    "{}",
                    at(&format!("edges[{i}] zero"))
                );
            }
        }
    }
    tally
}

fn run(case: &str, policy: &Policy) -> RefineOutput {
    let weights = weights(case);
    let config = weights.config.clone();
    refine(
        &mut CpuBackend::new(weights),
        &config,
        &scenes(case),
        policy,
    )
    .unwrap()
}

#[test]
fn adaptive_outputs_equal_the_official_state_at_each_scenes_stop() {
    // Thresholds chosen from the official scores so that every kind of decision occurs.
    // (case, threshold, reduction, expected (skipped, stopped early, ran all 5)), the counts
    // worked out from the official scores.
    let cases = [
        ("argo1", 0.7, ScoreReduce::Mean, (2, 6, 0)),
        ("av2", 0.79, ScoreReduce::Mean, (4, 3, 1)),
        ("av2", 0.85, ScoreReduce::Min, (0, 6, 2)),
        ("bench32", 0.4, ScoreReduce::Mean, (14, 18, 0)),
        ("argo1", 0.7, ScoreReduce::Top, (5, 3, 0)),
        ("av2", 0.79, ScoreReduce::Weighted, (4, 3, 1)),
        ("bench32", 0.4, ScoreReduce::Top, (9, 22, 1)),
        ("bench32", 0.45, ScoreReduce::Weighted, (8, 24, 0)),
    ];
    for (case, threshold, reduce, want) in cases {
        let policy = Policy {
            threshold,
            reduce,
            stop: StopRule::Fall,
            ..Policy::adaptive(threshold, 5)
        };
        let out = run(case, &policy);
        let tally = check_against_official(case, &out, &policy);
        eprintln!("{case} Q={threshold} {reduce}: {tally:?} (skipped, stopped early, ran all 5)");
        assert_eq!(tally, want, "{case} Q={threshold} {reduce}");
    }
}

#[test]
fn a_smaller_iteration_budget_stops_every_scene_there() {
    let policy = Policy {
        reduce: ScoreReduce::Max,
        stop: StopRule::Fall,
        ..Policy::adaptive(1.0, 2)
    };
    let out = run("bench32", &policy);
    assert_eq!(out.max_iterations, 2);
    check_against_official("bench32", &out, &policy);
    let fixed = Policy::fixed(3);
    let out = run("argo1", &fixed);
    assert!(out.iterations.iter().all(|&i| i == 3));
    check_against_official(
        "argo1",
        &out,
        &Policy {
            threshold: f32::INFINITY,
            ..Policy::fixed(3)
        },
    );
}

#[test]
fn a_scene_gives_the_same_result_alone_and_in_the_full_batch() {
    let weights = weights("av2");
    let config = weights.config.clone();
    let batch = scenes("av2");
    let policy = Policy {
        reduce: ScoreReduce::Mean,
        stop: StopRule::Fall,
        ..Policy::adaptive(0.79, 5)
    };
    let mut backend = CpuBackend::new(weights);
    let full = refine(&mut backend, &config, &batch, &policy).unwrap();
    let per = batch.modes * batch.steps * 2;
    for s in 0..batch.scenes() {
        let alone = refine(&mut backend, &config, &batch.select(&[s]), &policy).unwrap();
        assert_eq!(alone.iterations[0], full.iterations[s], "scene {s}");
        assert_eq!(
            alone.traj,
            full.traj[s * per..(s + 1) * per],
            "scene {s} traj"
        );
        assert_eq!(
            alone.pi,
            full.pi[s * batch.modes..(s + 1) * batch.modes],
            "scene {s} pi"
        );
        let e = alone.edges.len();
        assert_eq!(
            alone.edges,
            full.edges[s * e..(s + 1) * e],
            "scene {s} edges"
        );
    }
}
