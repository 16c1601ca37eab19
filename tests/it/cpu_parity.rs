//! The CPU reference path against the official model's outputs (tests/fixtures, made by running
//! the official code): fixed iterations, adaptive stopping, batch independence.

use crate::common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::schedule::{Policy, refine};

#[test]
fn fixed_iterations_reproduce_the_official_outputs() {
    for case in CASES {
        let weights = weights(case);
        let batch = scenes(case);
        let config = weights.config.clone();
        let mut backend = CpuBackend::new(weights);
        let out = refine(
            &mut backend,
            &config,
            &batch,
            &Policy::fixed(config.iterations),
        )
        .unwrap();
        let expected = Expected::load(case);
        for name in ["traj", "scale", "pi", "scores"] {
            let (shape, want) = expected.f32(name);
            let got = match name {
                "traj" => &out.traj,
                "scale" => &out.scale,
                "pi" => &out.pi,
                _ => &out.scores,
            };
            assert_close(&format!("{case} {name}"), got, &want, &shape, ATOL, RTOL);
            eprintln!("{case} {name}: max |err| {:.3e}", max_abs_err(got, &want));
        }
        let (edge_shape, _) = (expected.file.shape("edges").unwrap().to_vec(), ());
        assert_exact(
            &format!("{case} edges"),
            &out.edges,
            &expected.i32("edges"),
            &edge_shape,
        );
        assert!(
            out.iterations
                .iter()
                .all(|&i| i as usize == config.iterations)
        );
    }
}
