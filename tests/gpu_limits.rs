//! The GPU path under tighter adapters than this machine's: WebGPU's default limits (16 KiB of
//! workgroup memory: the kernels that fit run and match the CPU, the others are refused naming
//! the limit), the downlevel limits (refused, naming the limit), and the subgroup width the
//! driver was asked for (`LP_NATIVE_VECTOR_WIDTH` on lavapipe: CI runs the GPU parity tests at
//! 4, 8 and 16 invocations).

mod common;
mod gpu_common;

use common::*;
use gpu_common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::gpu::{AdapterRequirement, AttendKind, GpuBackend};
use smartrefine::schedule::{Policy, refine};

#[test]
fn default_limits_run_the_kernels_that_fit_and_name_the_limit_otherwise() {
    let weights = weights("argo1");
    let Some(auto) = gpu_backend(&weights) else {
        return;
    };
    let fits = auto.attend_kind() == AttendKind::PerNeighbour;
    drop(auto);
    let capped = GpuBackend::with_limits(
        weights.clone(),
        AdapterRequirement::Any,
        &wgpu::Limits::default(),
    );
    if fits {
        // The per-neighbour kernel (software adapters, 8-wide subgroups) needs about 6 KiB.
        let mut gpu = capped.expect("the per-neighbour kernel fits WebGPU's default limits");
        let batch = scenes("argo1");
        let policy = Policy::fixed(weights.config.iterations);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        let mut cpu = CpuBackend::new(weights.clone());
        let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match("argo1 under default limits", &got, &want);
    } else {
        let err = capped
            .err()
            .expect("the tiled kernel needs more than 16 KiB")
            .to_string();
        assert!(
            err.contains("`attend` kernel")
                && err.contains("max_compute_workgroup_storage_size = 16384")
                && err.contains("Device::Cpu"),
            "{err}"
        );
    }
    let downlevel = GpuBackend::with_limits(
        weights.clone(),
        AdapterRequirement::Any,
        &wgpu::Limits::downlevel_defaults(),
    );
    let err = downlevel
        .err()
        .expect("4 storage buffers are too few")
        .to_string();
    assert!(
        err.contains("max_storage_buffers_per_shader_stage = 4") && err.contains("need 8"),
        "{err}"
    );
}

/// Where lavapipe was asked for a vector width (`LP_NATIVE_VECTOR_WIDTH` bits), the device runs
/// subgroups of width / 32 invocations, and the kernels chosen follow what was queried: the
/// per-neighbour kernel only at 8.
#[test]
fn the_subgroup_width_is_queried_not_assumed() {
    let weights = weights("argo1");
    let Some(gpu) = gpu_backend(&weights) else {
        return;
    };
    let width = gpu.subgroup_size();
    eprintln!(
        "{}: subgroups {width:?}, {:?} kernel",
        gpu.adapter(),
        gpu.attend_kind()
    );
    if gpu.attend_kind() == AttendKind::PerNeighbour {
        assert_eq!(width, Some(8));
    }
    let software = gpu.adapter().device_type == wgpu::DeviceType::Cpu;
    if let (true, Ok(bits)) = (software, std::env::var("LP_NATIVE_VECTOR_WIDTH")) {
        let bits: u32 = bits.parse().expect("LP_NATIVE_VECTOR_WIDTH in bits");
        assert_eq!(width, Some(bits / 32), "lavapipe at {bits}-bit vectors");
    }
}
