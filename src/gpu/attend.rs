//! Dispatcher of the retrieval/attention kernels: exact radius retrieval, edge encoding in the
//! anchor frame and multi-head cross-attention with an online softmax, fused per anchor, for one
//! segment block. Two kernels compute it: `shaders/attend.wgsl` (tiles of neighbours in
//! workgroup memory, one invocation per channel; every adapter) and `shaders/attend_lanes.wgsl`
//! (one invocation per neighbour, the per-neighbour weights compiled into the code, one pipeline
//! per segment block; software adapters with 8-wide subgroups, where it is several times faster).

use bytemuck::{Pod, Zeroable};

use super::context::GpuContext;
use super::neighbour_code::{neighbour_code, splice};
use super::pipelines::{
    ATTEND, ATTEND_IO, ATTEND_LANES, Kernel, LANES, Slot, TILE, TILE_ROWS, TILE_ROWS_SUBGROUP,
};
use super::weights::{BlockAt, LinearAt, MlpAt, NEIGHBOUR_STRIDE_BYTES, NEIGHBOUR_WORDS, NormAt};
use crate::error::{Error, Result};
use crate::model::{HIDDEN, ModelConfig, Weights};

/// Heads the kernel's workgroup arrays have room for.
pub const MAX_HEADS: usize = 8;

/// Workgroup memory the kernel declares, bytes: attend.wgsl's arrays (activation tile, weights,
/// folded keys, flag combinations, inputs, queue, scan, softmax state), tile_rows.wgsl's row
/// partials (absent from the subgroup variant) and common.wgsl's reduction and staging arrays.
pub const WORKGROUP_BYTES: u32 =
    16384 + 2048 + 2048 + 3072 + 1024 + 256 + 512 + 256 + 96 + 12 + 2048 + 256 + 1024;

/// Mirrors `AttendParams` in attend.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct AttendParams {
    /// K.
    pub modes: u32,
    /// N.
    pub segments: u32,
    /// s, the block run.
    pub segment: u32,
    /// i, 0-based.
    pub iteration: u32,
    /// I', rows of `edges` per scene.
    pub max_iterations: u32,
    pub heads: u32,
    /// H / heads.
    pub head_dim: u32,
    /// `1 / sqrt(head_dim)`.
    pub key_scale: f32,
    pub origin_mlp: MlpAt,
    /// Offsets of the second-layer biases of `module_list.0` and `.1`, words.
    pub lane_bias: [u32; 2],
    /// Always 0: the shader's rounding fence (`rounded` in attend.wgsl).
    pub fence: u32,
    pub _pad: u32,
    pub norm1: NormAt,
    pub lin_q: LinearAt,
    /// Row-major.
    pub lin_k: LinearAt,
    pub lin_v: LinearAt,
}

/// Bindings: params, weights, neighbour weights, lanes, scenes, anchors, x, attended, edges, weights again as vec4 (9).
const SLOTS: [(u32, Slot); 10] = [
    (0, Slot::Params),
    (1, Slot::Read),
    (
        2,
        Slot::Window {
            bytes: NEIGHBOUR_WORDS as u64 * 4,
        },
    ),
    (3, Slot::Read),
    (4, Slot::Read),
    (5, Slot::Read),
    (6, Slot::Read),
    (7, Slot::Write),
    (8, Slot::Write),
    (9, Slot::Read),
];

/// Which retrieval/attention kernel a backend runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttendKind {
    /// `Lanes` where the adapter runs on the CPU (a software adapter) with 8-wide subgroups,
    /// else `Tiled`.
    Auto,
    /// attend.wgsl, on every adapter.
    Tiled,
    /// attend_lanes.wgsl, where the adapter has subgroups exactly `LANES` wide.
    Lanes,
}

/// The built kernel(s): one for every segment block, or one per block.
pub enum AttendKernels {
    Tiled(Kernel),
    Lanes(Vec<Kernel>),
}

impl AttendKernels {
    pub fn build(ctx: &GpuContext, weights: &Weights, kind: AttendKind) -> Result<Self> {
        let lanes_fit = ctx.subgroup_size == Some(LANES);
        let lanes = match kind {
            AttendKind::Auto => lanes_fit && ctx.adapter.device_type == wgpu::DeviceType::Cpu,
            AttendKind::Tiled => false,
            AttendKind::Lanes if lanes_fit => true,
            AttendKind::Lanes => {
                return Err(Error::Device(format!(
                    "the one-neighbour-per-invocation kernel needs subgroups of exactly {LANES}                      invocations; adapter {} has {:?}",
                    ctx.adapter, ctx.subgroup_size
                )));
            }
        };
        if !lanes {
            return tiled(ctx).map(Self::Tiled);
        }
        let heads = weights.config.num_heads;
        weights
            .blocks
            .iter()
            .map(|block| {
                let code = neighbour_code(block, heads)?;
                let body = splice(ATTEND_LANES, &code)?;
                Kernel::new(
                    ctx,
                    "attend_lanes",
                    &format!("{ATTEND_IO}\n{body}"),
                    true,
                    &SLOTS,
                )
            })
            .collect::<Result<Vec<_>>>()
            .map(Self::Lanes)
    }

    /// The kernel of segment block `segment`.
    pub fn for_segment(&self, segment: usize) -> &Kernel {
        match self {
            Self::Tiled(k) => k,
            Self::Lanes(ks) => &ks[segment.min(ks.len() - 1)],
        }
    }

    /// Every distinct kernel (one bind group each).
    pub fn all(&self) -> Vec<&Kernel> {
        match self {
            Self::Tiled(k) => vec![k],
            Self::Lanes(ks) => ks.iter().collect(),
        }
    }

    pub fn kind(&self) -> AttendKind {
        match self {
            Self::Tiled(_) => AttendKind::Tiled,
            Self::Lanes(_) => AttendKind::Lanes,
        }
    }
}

fn tiled(ctx: &GpuContext) -> Result<Kernel> {
    // LayerNorm row sums by subgroup operations where a subgroup is exactly one row group of
    // the register tiles (8 invocations); elsewhere through workgroup memory.
    let rows = if ctx.subgroup_size == Some(8) {
        TILE_ROWS_SUBGROUP
    } else {
        TILE_ROWS
    };
    Kernel::new(
        ctx,
        "attend",
        &format!("{TILE}\n{rows}\n{ATTEND_IO}\n{ATTEND}"),
        true,
        &SLOTS,
    )
}

pub fn params(
    config: &ModelConfig,
    block: &BlockAt,
    segment: usize,
    iteration: usize,
    max_iterations: usize,
    modes: usize,
) -> AttendParams {
    let head_dim = HIDDEN / config.num_heads;
    AttendParams {
        modes: modes as u32,
        segments: config.segments as u32,
        segment: segment as u32,
        iteration: iteration as u32,
        max_iterations: max_iterations as u32,
        heads: config.num_heads as u32,
        head_dim: head_dim as u32,
        key_scale: 1.0 / (head_dim as f32).sqrt(),
        origin_mlp: block.origin_mlp,
        lane_bias: block.lane_bias,
        fence: 0,
        _pad: 0,
        norm1: block.norm1,
        lin_q: block.lin_q,
        lin_k: block.lin_k,
        lin_v: block.lin_v,
    }
}

/// One workgroup per (mode, active scene); the neighbour window of block `segment`.
pub fn record(
    pass: &mut wgpu::ComputePass,
    kernels: &AttendKernels,
    groups: &[wgpu::BindGroup],
    params_at: u32,
    segment: usize,
    active: u32,
    modes: u32,
) {
    pass.set_pipeline(&kernels.for_segment(segment).pipeline);
    let window = (segment as u64 * NEIGHBOUR_STRIDE_BYTES) as u32;
    pass.set_bind_group(
        0,
        &groups[segment.min(groups.len() - 1)],
        &[params_at, window],
    );
    pass.dispatch_workgroups(modes, active, 1);
}
