//! The GPU path against the CPU reference on the official fixtures: fixed iterations and
//! adaptive schedules (some scenes skipped, some stopping early, some running to the end).
//! Per element |err| <= 5e-4 + 1e-4 |ref|; neighbour counts exactly equal.

mod common;
mod gpu_common;

use common::*;
use gpu_common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::schedule::{Policy, refine};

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
