//! The GPU path under tighter adapters than this machine's: WebGPU's default limits (16 KiB of
//! workgroup memory: the tiled kernel in 32-row tiles and the per-neighbour kernel run and match
//! the CPU; less workgroup memory than those need is refused naming the limit), the downlevel
//! limits (refused, naming the limit), and the subgroup width the driver was asked for
//! (`LP_NATIVE_VECTOR_WIDTH` on lavapipe: CI runs the GPU parity tests at 4, 8 and 16
//! invocations).

mod common;
mod gpu_common;

use common::*;
use gpu_common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::gpu::{AdapterRequirement, AttendKind, AttendTile, GpuBackend};
use smartrefine::schedule::{Policy, refine};

#[test]
fn default_limits_run_the_kernels_that_fit_and_name_the_limit_otherwise() {
    let weights = weights("argo1");
    let Some(auto) = gpu_backend(&weights) else {
        return;
    };
    let per_neighbour = auto.attend_kind() == AttendKind::PerNeighbour;
    if auto.attend_kind() == AttendKind::Tiled {
        // With the adapter's own limits (lavapipe and GL offer 32 KiB or more): 64-row tiles.
        assert_eq!(auto.attend_tile(), Some(AttendTile::Rows64));
    }
    drop(auto);
    let batch = scenes("argo1");
    let policy = Policy::fixed(weights.config.iterations);
    let mut cpu = CpuBackend::new(weights.clone());
    let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
    // The tiled kernel fits WebGPU's 16 KiB in 32-row tiles, on every adapter.
    let mut tiled = GpuBackend::with_attend_and_limits(
        weights.clone(),
        AdapterRequirement::Any,
        AttendKind::Tiled,
        &wgpu::Limits::default(),
    )
    .expect("the tiled kernel in 32-row tiles fits WebGPU's default limits");
    assert_eq!(tiled.attend_tile(), Some(AttendTile::Rows32));
    let got = refine(&mut tiled, &weights.config, &batch, &policy).unwrap();
    assert_outputs_match("argo1, 32-row tiles under default limits", &got, &want);
    drop(tiled);
    if per_neighbour {
        // The per-neighbour kernel (software adapters, 8-wide subgroups) needs about 6 KiB.
        let mut gpu = GpuBackend::with_limits(
            weights.clone(),
            AdapterRequirement::Any,
            &wgpu::Limits::default(),
        )
        .expect("the per-neighbour kernel fits WebGPU's default limits");
        assert_eq!(gpu.attend_kind(), AttendKind::PerNeighbour);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match("argo1 under default limits", &got, &want);
    }
    // Less workgroup memory than even 32-row tiles need: refused naming the limit.
    let tight = wgpu::Limits {
        max_compute_workgroup_storage_size: 12288,
        ..wgpu::Limits::default()
    };
    let err = GpuBackend::with_attend_and_limits(
        weights.clone(),
        AdapterRequirement::Any,
        AttendKind::Tiled,
        &tight,
    )
    .err()
    .expect("32-row tiles need more than 12 KiB")
    .to_string();
    assert!(
        err.contains("`attend` kernel")
            && err.contains("max_compute_workgroup_storage_size = 12288")
            && err.contains("Device::Cpu"),
        "{err}"
    );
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
