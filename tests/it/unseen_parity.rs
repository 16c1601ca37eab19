//! Parity with the official outputs on batches the engine was not developed on: denser synthetic
//! scenes and the segment counts N = 1, 3, 5, 6 (tests/fixtures/unseen/README.md).

use crate::common::*;
use crate::gpu_common::gpu_backend;
use smartrefine::cpu::CpuBackend;
use smartrefine::fused::FusedCpuBackend;
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, read_batch};
use smartrefine::schedule::{Backend, Policy, refine};
use smartrefine::tensor_file::TensorFile;

const SEGMENTS: [usize; 4] = [1, 3, 5, 6];

fn check(path: &str, n: usize, out: &RefineOutput) {
    let expected =
        TensorFile::open(&fixture(&format!("unseen/n{n}.expected.safetensors"))).unwrap();
    for (name, got) in [
        ("traj", &out.traj),
        ("scale", &out.scale),
        ("pi", &out.pi),
        ("scores", &out.scores),
    ] {
        let want = expected.f32(name).unwrap();
        assert_close(
            &format!("{path} N={n} {name}"),
            got,
            &want.data,
            &want.shape,
            ATOL,
            RTOL,
        );
        eprintln!(
            "{path} N={n} {name}: max |err| {:.2e}",
            max_abs_err(got, &want.data)
        );
    }
}

fn run(backend: &mut dyn Backend, n: usize) -> RefineOutput {
    let weights = Weights::load(&fixture(&format!("unseen/n{n}.weights.safetensors"))).unwrap();
    let batch = read_batch(&fixture("unseen/scenes.safetensors")).unwrap();
    refine(backend, &weights.config, &batch, &Policy::fixed(5)).unwrap()
}

#[test]
fn reference_and_fused_paths_reproduce_unseen_official_outputs() {
    for n in SEGMENTS {
        let weights = std::sync::Arc::new(
            Weights::load(&fixture(&format!("unseen/n{n}.weights.safetensors"))).unwrap(),
        );
        assert_eq!(weights.config.segments, n);
        check(
            "reference",
            n,
            &run(&mut CpuBackend::new(weights.clone()), n),
        );
        check("fused", n, &run(&mut FusedCpuBackend::new(weights), n));
    }
}

#[test]
fn gpu_path_reproduces_unseen_official_outputs() {
    for n in SEGMENTS {
        let weights = std::sync::Arc::new(
            Weights::load(&fixture(&format!("unseen/n{n}.weights.safetensors"))).unwrap(),
        );
        let Some(mut gpu) = gpu_backend(&weights) else {
            return;
        };
        let got = run(&mut gpu, n);
        check("gpu", n, &got);
        // Retrieval decided exactly as on the CPU.
        let want = run(&mut FusedCpuBackend::new(weights), n);
        let (s, i, k) = (want.agents(), want.max_iterations, want.modes);
        assert_exact(
            &format!("gpu N={n} edges"),
            &got.edges,
            &want.edges,
            &[s, i, n, k],
        );
    }
}
