//! Compute pipelines: the WGSL sources (embedded at build time), the workgroup sizes (set here
//! as WGSL override constants, nowhere else), and pipelines with bind-group layouts built from
//! each kernel's binding table (`bindings`).
//! Every pipeline is built once per backend.

use super::bindings::{self, Access, Binding, Resource};
use super::context::GpuContext;
use super::prelude::prelude;
use crate::error::{Error, Result};
use crate::model::HIDDEN;

/// Invocations per workgroup of the per-channel kernels (`CHANNELS` in WGSL): one per hidden
/// channel, and in `attend.wgsl` also the neighbours encoded per tile.
pub const CHANNELS: u32 = HIDDEN as u32;
/// Invocations per workgroup of `attend_neighbours.wgsl` (`SUBGROUP_WIDTH` in WGSL): one neighbour each, one
/// subgroup per workgroup.
pub const SUBGROUP_WIDTH: u32 = 8;
/// Invocations per workgroup of the element-wise kernels (`ELEMENTS` in WGSL).
pub const ELEMENTS: u32 = 64;

/// The override constants every pipeline is built with (each kernel gets those it declares).
pub const OVERRIDES: [(&str, f64); 3] = [
    ("CHANNELS", CHANNELS as f64),
    ("ELEMENTS", ELEMENTS as f64),
    ("SUBGROUP_WIDTH", SUBGROUP_WIDTH as f64),
];

pub use super::bindings::PARAMS_RECORD;

const COMMON: &str = include_str!("../../shaders/common.wgsl");
pub const START: &str = include_str!("../../shaders/start.wgsl");
pub const ANCHORS: &str = include_str!("../../shaders/anchors.wgsl");
pub const ATTEND: &str = include_str!("../../shaders/attend.wgsl");
pub const GEOMETRY: &str = include_str!("../../shaders/geometry.wgsl");
pub const ATTEND_IO: &str = include_str!("../../shaders/attend_io.wgsl");
pub const ATTEND_NEIGHBOURS: &str = include_str!("../../shaders/attend_neighbours.wgsl");
pub const TILE: &str = include_str!("../../shaders/tile.wgsl");
pub const TILE_ROWS: &str = include_str!("../../shaders/tile_rows.wgsl");
pub const TILE_ROWS_SUBGROUP: &str = include_str!("../../shaders/tile_rows_subgroup.wgsl");
pub const TILE_HALF: &str = include_str!("../../shaders/tile_half.wgsl");
pub const TILE_HALF_ROWS: &str = include_str!("../../shaders/tile_half_rows.wgsl");
pub const TILE_HALF_ROWS_SUBGROUP: &str =
    include_str!("../../shaders/tile_half_rows_subgroup.wgsl");
pub const UPDATE: &str = include_str!("../../shaders/update.wgsl");
pub const HEAD: &str = include_str!("../../shaders/head.wgsl");
pub const INTERACT: &str = include_str!("../../shaders/interact.wgsl");
pub const INTERACT_APPLY: &str = include_str!("../../shaders/interact_apply.wgsl");

/// A kernel's entry in the op table.
#[derive(Debug, Clone, Copy)]
pub struct KernelOp {
    /// The label its pipeline, its cost (`gpu_cost`) and its stage's kernel go by.
    pub label: &'static str,
    /// Its binding table (the per-neighbour attention kernel has its own, `PER_NEIGHBOUR_BINDINGS`).
    pub bindings: &'static [Binding],
    /// How many workgroups a dispatch over some rows (scenes or active scenes) takes.
    pub grid: Grid,
    /// The buffer it writes that its stage reads back (`gpu::trace`).
    pub output: Resource,
}

/// A kernel's workgroup count rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grid {
    /// One workgroup per (mode, row): `[K, rows, 1]`.
    PerMode,
    /// `ELEMENTS` invocations per workgroup, one per (row, mode).
    Elements,
}

impl Grid {
    pub fn workgroups(self, rows: usize, modes: usize) -> [u32; 3] {
        match self {
            Grid::PerMode => [modes as u32, rows as u32, 1],
            Grid::Elements => [(rows * modes).div_ceil(ELEMENTS as usize) as u32, 1, 1],
        }
    }
}

/// A kernel before it is built: its label, its whole WGSL text and its binding table.
pub struct KernelSpec {
    pub label: &'static str,
    pub source: String,
    pub bindings: &'static [Binding],
}

impl KernelSpec {
    /// `parts` joined after the shared constants (`prelude`) and the shared helpers
    /// (`common.wgsl`) when `with_common`.
    pub fn new(
        label: &'static str,
        with_common: bool,
        parts: &[&str],
        bindings: &'static [Binding],
    ) -> Self {
        let prelude = prelude();
        let mut all = Vec::with_capacity(parts.len() + 2);
        all.push(prelude.as_str());
        if with_common {
            all.push(COMMON);
        }
        all.extend_from_slice(parts);
        Self {
            label,
            source: all.join("\n"),
            bindings,
        }
    }
}

/// One compute pipeline and the layout its bind groups follow.
pub struct Kernel {
    pub label: &'static str,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    pub bindings: &'static [Binding],
}

impl Kernel {
    /// Builds `spec` with entry point `main`.
    pub fn new(ctx: &GpuContext, spec: KernelSpec) -> Result<Self> {
        let KernelSpec {
            label,
            source: text,
            bindings,
        } = spec;
        // A table that disagrees with the WGSL would bind the wrong buffers without any
        // validation error: refuse it here, naming the binding. And a kernel whose workgroup
        // memory the device does not offer is refused naming the limit.
        let need = bindings::inspect(label, &text, bindings, &OVERRIDES)?;
        let offered = ctx.limits.max_compute_workgroup_storage_size;
        if need > offered {
            return Err(Error::Device(format!(
                "the `{label}` kernel needs {need} bytes of workgroup memory, but adapter {} \
                 offers max_compute_workgroup_storage_size = {offered}; the CPU path (Device::Cpu) runs anywhere",
                ctx.adapter
            )));
        }
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
            .iter()
            .map(|b| wgpu::BindGroupLayoutEntry {
                binding: b.at,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: match b.access {
                    Access::Window { .. } => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: None,
                    },
                    Access::Read | Access::Write => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: b.access == Access::Read,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                },
                count: None,
            })
            .collect();
        let used: Vec<(&str, f64)> = OVERRIDES
            .iter()
            .copied()
            .filter(|(name, _)| text.contains(&format!("override {name}")))
            .collect();
        ctx.checked(&format!("building the `{label}` kernel"), |device| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(text.into()),
            });
            let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &entries,
            });
            let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(label),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &used,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            });
            Kernel {
                label,
                pipeline,
                layout,
                bindings,
            }
        })
    }

    /// The bind group over the buffers `buffer` gives for each resource of the table.
    pub fn bind<'a>(
        &self,
        ctx: &GpuContext,
        buffer: impl Fn(Resource) -> &'a wgpu::Buffer,
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = self
            .bindings
            .iter()
            .map(|b| wgpu::BindGroupEntry {
                binding: b.at,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: buffer(b.resource),
                    offset: 0,
                    size: match b.access {
                        Access::Window { bytes } => wgpu::BufferSize::new(bytes),
                        Access::Read | Access::Write => None,
                    },
                }),
            })
            .collect();
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(self.label),
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// Records one dispatch of `workgroups` over `group`, its windows at `offsets` (in binding
    /// order).
    pub fn record(
        &self,
        pass: &mut wgpu::ComputePass,
        group: &wgpu::BindGroup,
        offsets: &[u32],
        workgroups: [u32; 3],
    ) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, group, offsets);
        pass.dispatch_workgroups(workgroups[0], workgroups[1], workgroups[2]);
    }
}
