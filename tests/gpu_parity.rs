//! The GPU path against the CPU reference on the official fixtures: fixed iterations and
//! adaptive schedules (some scenes skipped, some stopping early, some running to the end).
//! Per element |err| <= 5e-4 + 1e-4 |ref|; neighbour counts exactly equal.

mod common;
mod gpu_common;

use common::*;
use gpu_common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::schedule::{Policy, ScoreReduce, StopRule, refine};

#[test]
fn fixtures_fixed_iterations_match_the_cpu_and_the_official_outputs() {
    for case in CASES {
        let weights = weights(case);
        let Some(mut gpu) = gpu_backend(&weights) else {
            return;
        };
        let batch = scenes(case);
        let policy = Policy::fixed(weights.config.iterations);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        let mut cpu = CpuBackend::new(weights.clone());
        let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match(case, &got, &want);
        // And against the official outputs directly.
        let expected = Expected::load(case);
        let (shape, traj) = expected.f32("traj");
        assert_close(
            &format!("{case} official traj"),
            &got.traj,
            &traj,
            &shape,
            ATOL,
            RTOL,
        );
        let edge_shape = expected.file.shape("edges").unwrap().to_vec();
        assert_exact(
            &format!("{case} official edges"),
            &got.edges,
            &expected.i32("edges"),
            &edge_shape,
        );
    }
}

/// A threshold halfway between two neighbouring initial scores near the median, so that about
/// half of the scenes skip and no score sits close to it.
fn threshold_between_scores(initial: &[f32]) -> f32 {
    let mut q = initial.to_vec();
    q.sort_by(f32::total_cmp);
    let (best, _) = q
        .windows(2)
        .enumerate()
        .map(|(i, w)| (i, w[1] - w[0]))
        .filter(|(i, _)| *i >= q.len() / 4 && *i < q.len() * 3 / 4)
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    (q[best] + q[best + 1]) / 2.0
}

#[test]
fn fixtures_adaptive_schedules_match_the_cpu_and_count_dispatched_units() {
    let mut seen = [false; 3]; // skipped, stopped early, ran to the end
    for case in CASES {
        let weights = weights(case);
        let Some(mut gpu) = gpu_backend(&weights) else {
            return;
        };
        let batch = scenes(case);
        let i = weights.config.iterations;
        let mut cpu = CpuBackend::new(weights.clone());
        let probe = refine(&mut cpu, &weights.config, &batch, &Policy::fixed(i)).unwrap();
        let k = batch.modes;
        let q0: Vec<f32> = (0..batch.scenes())
            .map(|s| {
                let row = &probe.scores[s * (i + 1) * k..][..k];
                row.iter().sum::<f32>() / k as f32
            })
            .collect();
        // The paper's stop rule: on these untrained fixture weights the scores barely move, so
        // the default plateau rule would stop every scene after one iteration.
        let policy = Policy {
            reduce: ScoreReduce::Mean,
            stop: StopRule::Fall,
            ..Policy::adaptive(threshold_between_scores(&q0), i)
        };
        let before = gpu.stats();
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match(&format!("{case} adaptive"), &got, &want);
        let units: i64 = got.iterations.iter().map(|&n| i64::from(n)).sum();
        let dispatched = gpu.stats().scene_iterations - before.scene_iterations;
        assert_eq!(
            dispatched as i64, units,
            "{case}: dispatched (scene, iteration) units"
        );
        for &n in &got.iterations {
            seen[if n == 0 {
                0
            } else if (n as usize) < i {
                1
            } else {
                2
            }] = true;
        }
        eprintln!("{case}: iterations per scene {:?}", got.iterations);
    }
    assert_eq!(
        seen, [true; 3],
        "the schedules should skip some scenes, stop some early and run some to the end"
    );
}

#[test]
fn an_all_skipped_batch_dispatches_no_refinement_work() {
    let weights = weights("argo1");
    let Some(mut gpu) = gpu_backend(&weights) else {
        return;
    };
    let batch = scenes("argo1");
    let policy = Policy::adaptive(-1.0, weights.config.iterations);
    let out = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
    assert!(out.iterations.iter().all(|&n| n == 0));
    let stats = gpu.stats();
    assert_eq!(stats.scene_iterations, 0);
    assert_eq!(stats.refinement_dispatches, 0);
    assert_eq!(
        stats.submissions, 2,
        "the initial scores and the final read-back only"
    );
    assert_eq!(
        out.traj, batch.traj,
        "skipped scenes return their proposals"
    );
}

/// The kernels for any adapter (no subgroup operations) on the same adapter: the same outputs
/// as the CPU reference, so both kinds of kernels stay covered wherever subgroups exist.
#[test]
fn kernels_without_subgroups_match_the_cpu() {
    for case in ["argo1", "av2"] {
        let weights = weights(case);
        if gpu_backend(&weights).is_none() {
            return;
        }
        let mut gpu = smartrefine::gpu::GpuBackend::without_subgroups(
            weights.clone(),
            smartrefine::gpu::AdapterRequirement::Any,
        )
        .unwrap();
        let batch = scenes(case);
        let policy = Policy::fixed(weights.config.iterations);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        let mut cpu = CpuBackend::new(weights.clone());
        let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match(&format!("{case} without subgroups"), &got, &want);
    }
}

/// Both retrieval/attention kernels on the same adapter: the tiled one (what hardware GPUs run)
/// and the one-neighbour-per-invocation one with the weights compiled in (what software
/// adapters with 8-wide subgroups run), each against the CPU reference.
#[test]
fn both_attention_kernels_match_the_cpu() {
    use smartrefine::gpu::{AdapterRequirement, AttendKind, GpuBackend};
    let weights = weights("argo1");
    let Some(auto) = gpu_backend(&weights) else {
        return;
    };
    if auto.adapter().device_type == wgpu::DeviceType::Cpu {
        // Where a software adapter offers 8-wide subgroups its default is the per-neighbour kernel.
        let lanes = GpuBackend::with_attend(
            weights.clone(),
            AdapterRequirement::Any,
            AttendKind::PerNeighbour,
        );
        assert_eq!(
            lanes.is_ok(),
            auto.attend_kind() == AttendKind::PerNeighbour,
            "a software adapter that can run the per-neighbour kernel uses it by default"
        );
    }
    // A short job takes the tiled kernel everywhere (it compiles in seconds); one just long
    // enough takes what a job of unknown length takes.
    use smartrefine::gpu::{GpuOptions, SHORT_JOB_SCENES};
    for (scenes, want) in [
        (8, AttendKind::Tiled),
        (SHORT_JOB_SCENES - 1, AttendKind::Tiled),
        (SHORT_JOB_SCENES, auto.attend_kind()),
    ] {
        let options = GpuOptions {
            expected_scenes: Some(scenes),
            ..GpuOptions::default()
        };
        let gpu = GpuBackend::open(weights.clone(), AdapterRequirement::Any, &options).unwrap();
        assert_eq!(gpu.attend_kind(), want, "a job of {scenes} scenes");
    }
    let batch = scenes("argo1");
    let policy = Policy::fixed(weights.config.iterations);
    let mut cpu = CpuBackend::new(weights.clone());
    let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
    for kind in [AttendKind::Tiled, AttendKind::PerNeighbour] {
        let Ok(mut gpu) = GpuBackend::with_attend(weights.clone(), AdapterRequirement::Any, kind)
        else {
            eprintln!("{kind:?} kernel unavailable on this adapter");
            continue;
        };
        assert_eq!(gpu.attend_kind(), kind);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match(&format!("argo1 {kind:?} kernel"), &got, &want);
    }
}

/// Kernel by kernel against the CPU twins (tiled kernel, two iterations, the second over part
/// of the batch): a difference is reported by the first kernel whose output differs (anchors,
/// attend s, update s, trajectories, head), not only by the final trajectories.
#[test]
fn every_kernel_matches_its_cpu_twin_stage_by_stage() {
    use smartrefine::cpu::stages::{CpuTrace, first_difference};
    use smartrefine::gpu::{AdapterRequirement, AttendKind, GpuBackend};
    use smartrefine::schedule::Backend;
    let weights = weights("argo1");
    if gpu_backend(&weights).is_none() {
        return;
    }
    let mut gpu =
        GpuBackend::with_attend(weights.clone(), AdapterRequirement::Any, AttendKind::Tiled)
            .unwrap();
    let batch = scenes("argo1");
    let iterations = weights.config.iterations;
    let (mut cpu, want_scores) = CpuTrace::start(&weights, &batch, iterations);
    let got_scores = gpu.start(&batch, iterations).unwrap();
    assert_close(
        "initial scores",
        &got_scores,
        &want_scores,
        &[want_scores.len()],
        ATOL,
        RTOL,
    );
    let all: Vec<u32> = (0..batch.scenes() as u32).collect();
    let some: Vec<u32> = all.iter().copied().filter(|s| s % 3 != 1).collect();
    for (iteration, active) in [(0, &all), (1, &some)] {
        let want = cpu.iterate(iteration, active);
        let (iterated, got) = gpu.iterate_traced(iteration, active).unwrap();
        if let Some(what) = first_difference(&want, &got, ATOL, RTOL) {
            panic!("iteration {iteration}: {what}");
        }
        let head = &want.last().unwrap().values;
        assert_close(
            "scores",
            &iterated.scores,
            &head[..head.len() / 2],
            &[head.len() / 2],
            ATOL,
            RTOL,
        );
    }
}
