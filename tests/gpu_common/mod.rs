//! Helpers of the GPU tests: a GPU backend or a plainly reported skip when no adapter exists,
//! and the GPU-versus-CPU comparison of whole outputs.
#![allow(dead_code)]

use std::sync::Arc;

use smartrefine::gpu::{AdapterRequirement, AttendKind, GpuBackend, adapter};
use smartrefine::model::Weights;
use smartrefine::scene::RefineOutput;

use crate::common::{ATOL, RTOL, assert_close, assert_exact, max_abs_err};

/// Whether a GPU test must fail rather than skip where no adapter exists
/// (`SMARTREFINE_REQUIRE_GPU=1`, which CI sets wherever it installed an adapter).
pub fn gpu_required() -> bool {
    std::env::var("SMARTREFINE_REQUIRE_GPU").is_ok_and(|v| v == "1")
}

/// A GPU backend on the best adapter; `None` (and a line saying so) only where no adapter
/// exists at all, and then a failure under `SMARTREFINE_REQUIRE_GPU=1`. An adapter that exists
/// but fails is a test failure.
pub fn gpu_backend(weights: &Arc<Weights>) -> Option<GpuBackend> {
    adapter_exists()
        .then(|| GpuBackend::new(weights.clone(), AdapterRequirement::Any).expect("GPU backend"))
}

/// `gpu_backend` with the attention kernel `attend` (`AttendKind::Tiled` compiles quickly on
/// software adapters).
pub fn gpu_backend_with(weights: &Arc<Weights>, attend: AttendKind) -> Option<GpuBackend> {
    adapter_exists().then(|| {
        GpuBackend::with_attend(weights.clone(), AdapterRequirement::Any, attend)
            .expect("GPU backend with the chosen attention kernel")
    })
}

/// Whether a wgpu adapter exists; where none does, says so (a skip), or fails under
/// `SMARTREFINE_REQUIRE_GPU=1`.
fn adapter_exists() -> bool {
    if adapter::list().is_empty() {
        assert!(
            !gpu_required(),
            "SMARTREFINE_REQUIRE_GPU=1, but there is no wgpu adapter on this machine"
        );
        eprintln!("SKIPPED: no wgpu adapter on this machine (install mesa-vulkan-drivers)");
        return false;
    }
    true
}

/// GPU output against the CPU reference's: floats within tolerance, integers exact.
pub fn assert_outputs_match(what: &str, got: &RefineOutput, want: &RefineOutput) {
    let (s, k, t) = (want.agents(), want.modes, want.steps);
    let (n, i) = (want.segments, want.max_iterations);
    assert_eq!(
        got.iterations, want.iterations,
        "{what}: iterations per scene"
    );
    assert_exact(
        &format!("{what} edges"),
        &got.edges,
        &want.edges,
        &[s, i, n, k],
    );
    let per_traj = [s, k, t, 2];
    for (name, g, w, shape) in [
        ("traj", &got.traj, &want.traj, &per_traj[..]),
        ("scale", &got.scale, &want.scale, &per_traj[..]),
        ("pi", &got.pi, &want.pi, &[s, k][..]),
        ("scores", &got.scores, &want.scores, &[s, i + 1, k][..]),
    ] {
        assert_close(&format!("{what} {name}"), g, w, shape, ATOL, RTOL);
        eprintln!("{what} {name}: max |gpu - cpu| {:.3e}", max_abs_err(g, w));
    }
}
