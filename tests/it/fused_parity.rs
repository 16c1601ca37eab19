//! The fused CPU path against the reference path and the official outputs, for every
//! instruction set this processor runs.

use crate::common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::fused::{FusedCpuBackend, Isa};
use smartrefine::schedule::{Policy, ScoreReduce, refine};

fn isas() -> Vec<Isa> {
    let mut v = vec![Isa::Portable];
    for isa in [Isa::Avx2, Isa::Avx512] {
        if FusedCpuBackend::with_isa(weights("argo1"), isa).isa() == isa {
            v.push(isa);
        }
    }
    v
}

#[test]
fn fused_matches_the_official_outputs_and_the_reference() {
    for case in CASES {
        let w = weights(case);
        let config = w.config.clone();
        let batch = scenes(case);
        let policy = Policy::fixed(config.iterations);
        let reference = refine(&mut CpuBackend::new(w.clone()), &config, &batch, &policy).unwrap();
        let expected = Expected::load(case);
        for isa in isas() {
            let mut fused = FusedCpuBackend::with_isa(w.clone(), isa);
            let out = refine(&mut fused, &config, &batch, &policy).unwrap();
            for (name, got, reference) in [
                ("traj", &out.traj, &reference.traj),
                ("scale", &out.scale, &reference.scale),
                ("pi", &out.pi, &reference.pi),
                ("scores", &out.scores, &reference.scores),
            ] {
                let (shape, want) = expected.f32(name);
                let what = format!("{case} {} {name}", isa.name());
                assert_close(
                    &format!("{what} vs official"),
                    got,
                    &want,
                    &shape,
                    ATOL,
                    RTOL,
                );
                assert_close(
                    &format!("{what} vs reference"),
                    got,
                    reference,
                    &shape,
                    ATOL,
                    RTOL,
                );
                eprintln!(
                    "{what}: max |err| {:.2e} vs official, {:.2e} vs reference",
                    max_abs_err(got, &want),
                    max_abs_err(got, reference)
                );
            }
            let shape = expected.file.shape("edges").unwrap().to_vec();
            assert_exact(
                &format!("{case} {} edges", isa.name()),
                &out.edges,
                &expected.i32("edges"),
                &shape,
            );
        }
    }
}

#[test]
fn fused_adaptive_decisions_match_the_reference() {
    for (case, threshold) in [("argo1", 0.7), ("av2", 0.79), ("bench32", 0.4)] {
        let w = weights(case);
        let config = w.config.clone();
        let batch = scenes(case);
        let policy = Policy {
            reduce: ScoreReduce::Mean,
            ..Policy::adaptive(threshold, config.iterations)
        };
        let reference = refine(&mut CpuBackend::new(w.clone()), &config, &batch, &policy).unwrap();
        let out = refine(&mut FusedCpuBackend::new(w), &config, &batch, &policy).unwrap();
        assert_eq!(out.iterations, reference.iterations, "{case}");
        assert_exact(
            &format!("{case} edges"),
            &out.edges,
            &reference.edges,
            &[out.edges.len()],
        );
        assert_close(
            &format!("{case} traj"),
            &out.traj,
            &reference.traj,
            &[out.traj.len()],
            ATOL,
            RTOL,
        );
        assert_close(
            &format!("{case} scores"),
            &out.scores,
            &reference.scores,
            &[out.scores.len()],
            ATOL,
            RTOL,
        );
    }
}
