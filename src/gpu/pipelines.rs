//! Compute pipelines: the WGSL sources (embedded at build time), the workgroup sizes (set here
//! as WGSL override constants, nowhere else), and bind-group layouts built from a list of slots.
//! Every pipeline is built once per backend.

use super::context::GpuContext;
use crate::error::Result;
use crate::model::HIDDEN;

/// Invocations per workgroup of the per-channel kernels (`CHANNELS` in WGSL): one per hidden
/// channel, and in `attend.wgsl` also the neighbours encoded per tile.
pub const CHANNELS: u32 = HIDDEN as u32;
/// Invocations per workgroup of `attend_lanes.wgsl` (`LANES` in WGSL): one neighbour each, one
/// subgroup per workgroup.
pub const LANES: u32 = 8;
/// Invocations per workgroup of the element-wise kernels (`ELEMENTS` in WGSL).
pub const ELEMENTS: u32 = 64;

/// Bytes reserved per params record in the params buffer (a multiple of every adapter's
/// uniform offset alignment, which WebGPU caps at 256).
pub const PARAMS_RECORD: u64 = 512;

const COMMON: &str = include_str!("../../shaders/common.wgsl");
pub const START: &str = include_str!("../../shaders/start.wgsl");
pub const ANCHORS: &str = include_str!("../../shaders/anchors.wgsl");
pub const ATTEND: &str = include_str!("../../shaders/attend.wgsl");
pub const ATTEND_IO: &str = include_str!("../../shaders/attend_io.wgsl");
pub const ATTEND_LANES: &str = include_str!("../../shaders/attend_lanes.wgsl");
pub const TILE: &str = include_str!("../../shaders/tile.wgsl");
pub const TILE_ROWS: &str = include_str!("../../shaders/tile_rows.wgsl");
pub const TILE_ROWS_SUBGROUP: &str = include_str!("../../shaders/tile_rows_subgroup.wgsl");
pub const UPDATE: &str = include_str!("../../shaders/update.wgsl");
pub const HEAD: &str = include_str!("../../shaders/head.wgsl");

/// What sits at one binding of group 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// The kernel's params struct, a `PARAMS_RECORD` window with a dynamic offset.
    Params,
    /// A read-only uniform window of `bytes` with a dynamic offset.
    Window { bytes: u64 },
    /// A storage buffer the kernel only reads.
    Read,
    /// A storage buffer the kernel writes.
    Write,
}

/// One compute pipeline and the layout its bind groups follow.
pub struct Kernel {
    pub label: &'static str,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    pub slots: Vec<(u32, Slot)>,
}

impl Kernel {
    /// Builds `source` (the shared helpers prepended when `with_common`) with entry point `main`.
    pub fn new(
        ctx: &GpuContext,
        label: &'static str,
        source: &str,
        with_common: bool,
        slots: &[(u32, Slot)],
    ) -> Result<Self> {
        let text = if with_common {
            format!("{COMMON}\n{source}")
        } else {
            source.to_string()
        };
        let entries: Vec<wgpu::BindGroupLayoutEntry> = slots
            .iter()
            .map(|&(binding, slot)| wgpu::BindGroupLayoutEntry {
                binding,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: match slot {
                    Slot::Params => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: None,
                    },
                    Slot::Window { .. } => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: None,
                    },
                    Slot::Read | Slot::Write => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: slot == Slot::Read,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                },
                count: None,
            })
            .collect();
        let constants: &[(&str, f64)] = &[
            ("CHANNELS", f64::from(CHANNELS)),
            ("ELEMENTS", f64::from(ELEMENTS)),
            ("LANES", f64::from(LANES)),
        ];
        let used: Vec<(&str, f64)> = constants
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
                slots: slots.to_vec(),
            }
        })
    }

    /// A bind group over `buffers`, one per slot in the order the slots were given.
    pub fn bind(&self, ctx: &GpuContext, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = self
            .slots
            .iter()
            .zip(buffers)
            .map(|(&(binding, slot), buffer)| {
                let size = match slot {
                    Slot::Params => wgpu::BufferSize::new(PARAMS_RECORD),
                    Slot::Window { bytes } => wgpu::BufferSize::new(bytes),
                    Slot::Read | Slot::Write => None,
                };
                wgpu::BindGroupEntry {
                    binding,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer,
                        offset: 0,
                        size,
                    }),
                }
            })
            .collect();
        ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(self.label),
            layout: &self.layout,
            entries: &entries,
        })
    }
}
