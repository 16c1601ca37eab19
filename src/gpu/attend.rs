//! Dispatcher of the retrieval/attention kernels: exact radius retrieval, edge encoding in the
//! anchor frame and multi-head cross-attention with an online softmax, fused per anchor, for one
//! segment block. Two kernels compute it: `shaders/attend.wgsl` (tiles of neighbours in
//! workgroup memory, one invocation per channel; every adapter: tiles of 64 neighbours, or of 32
//! where the adapter offers less workgroup memory than that needs, as WebGPU's default 16 KiB)
//! and `shaders/attend_neighbours.wgsl` (one invocation per neighbour, the per-neighbour weights
//! compiled into the code, one pipeline per segment block; software adapters with 8-wide
//! subgroups, where it is several times faster).

use bytemuck::{Pod, Zeroable};

use super::bindings::{self, Binding, Resource, read, window, write};
use super::context::GpuContext;
use super::neighbour_code::{neighbour_code, splice};
use super::pipelines::{
    ATTEND, ATTEND_IO, ATTEND_NEIGHBOURS, GEOMETRY, Grid, Kernel, KernelOp, KernelSpec, OVERRIDES,
    PARAMS_RECORD, SUBGROUP_WIDTH, TILE, TILE_HALF, TILE_HALF_ROWS, TILE_HALF_ROWS_SUBGROUP,
    TILE_ROWS, TILE_ROWS_SUBGROUP,
};
use super::weights::{AttentionAt, BlockAt, LaneEmbedAt, NEIGHBOUR_STRIDE_BYTES, NEIGHBOUR_WORDS};
use crate::error::{Error, Result};
use crate::model::{HIDDEN, ModelConfig, SegmentBlock, Weights};

pub use super::prelude::MAX_HEADS;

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
    /// The iteration comes per row, in its anchor record.
    pub _pad0: u32,
    /// I', rows of `edges` per scene.
    pub max_iterations: u32,
    pub heads: u32,
    /// H / heads.
    pub head_dim: u32,
    /// `1 / sqrt(head_dim)`.
    pub key_scale: f32,
    pub lane_embed: LaneEmbedAt,
    /// Always 0: the shader's rounding fence (`rounded` in attend_io.wgsl).
    pub fence: u32,
    pub _pad: u32,
    pub attention: AttentionAt,
}

/// One workgroup per (mode, active scene) anchor of one segment block; writes the attention
/// outputs (and the neighbour counts). Its tiled kernel's table; the per-neighbour kernel's is
/// `PER_NEIGHBOUR_BINDINGS`.
pub const OP: KernelOp = KernelOp {
    label: "attend",
    bindings: BINDINGS,
    grid: Grid::PerMode,
    output: Resource::Attended,
};

/// attend.wgsl's bindings: the block's per-neighbour weights in a uniform window at 2.
const BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(1, Resource::Weights),
    window(2, Resource::NeighbourWeights, NEIGHBOUR_WORDS as u64 * 4),
    read(3, Resource::Lanes),
    read(4, Resource::Scenes),
    read(5, Resource::Anchors),
    read(6, Resource::StateX),
    write(7, Resource::Attended),
    write(8, Resource::Edges),
    read(9, Resource::Weights4),
];

/// attend_neighbours.wgsl's bindings: attend.wgsl's without the neighbour weights, which its code
/// holds as literals.
pub const PER_NEIGHBOUR_BINDINGS: &[Binding] = &[
    BINDINGS[0],
    BINDINGS[1],
    BINDINGS[3],
    BINDINGS[4],
    BINDINGS[5],
    BINDINGS[6],
    BINDINGS[7],
    BINDINGS[8],
    BINDINGS[9],
];

/// Which retrieval/attention kernel a backend runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttendKind {
    /// `PerNeighbour` where the adapter runs on the CPU (a software adapter) with 8-wide subgroups
    /// and the job is long (`AttendJob`), else `Tiled`.
    Auto,
    /// attend.wgsl, on every adapter.
    Tiled,
    /// attend_neighbours.wgsl, where the adapter has subgroups exactly `SUBGROUP_WIDTH` wide.
    PerNeighbour,
}

/// The neighbour tiles of attend.wgsl: the tile file it is built with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tile {
    /// 64 neighbours per tile, 8 x 8 register blocks (tile.wgsl): 29 KiB of workgroup memory.
    Rows64,
    /// 32 neighbours per tile, 4 x 8 register blocks (tile_half.wgsl): within 16 KiB.
    Rows32,
}

impl Tile {
    /// Largest first: the order a backend tries them in.
    pub const ALL: [Tile; 2] = [Tile::Rows64, Tile::Rows32];

    /// Neighbours per tile.
    pub fn rows(self) -> u32 {
        match self {
            Tile::Rows64 => 64,
            Tile::Rows32 => 32,
        }
    }
}

/// Below this many scenes a job is short: on a software adapter `AttendKind::Auto` then takes the
/// tiled kernel. The per-neighbour kernel compiles for minutes the first time a weights file is
/// used and then runs about 2.4x faster: on lavapipe it pays for itself after about 270 scenes
/// (docs/performance.md, "The three kernels and the first run").
pub const SHORT_JOB_SCENES: usize = 256;

/// The kernel asked for and the job it is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AttendJob {
    pub kind: AttendKind,
    /// About how many scenes the backend will refine in all; `None`: a long job.
    pub expected_scenes: Option<usize>,
}

impl AttendJob {
    /// Whether `Auto` on a software adapter may take the per-neighbour kernel.
    fn long(self) -> bool {
        self.expected_scenes.is_none_or(|n| n >= SHORT_JOB_SCENES)
    }
}

/// The built kernel(s): one for every segment block, or one per block.
pub enum AttendKernels {
    Tiled(Kernel, Tile),
    PerNeighbour(Vec<Kernel>),
}

impl AttendKernels {
    pub fn build(ctx: &GpuContext, weights: &Weights, job: AttendJob) -> Result<Self> {
        let width_fits = ctx.subgroup_size == Some(SUBGROUP_WIDTH);
        let software = ctx.adapter.device_type == wgpu::DeviceType::Cpu;
        let per_neighbour = match job.kind {
            AttendKind::Auto => width_fits && software && job.long(),
            AttendKind::Tiled => false,
            AttendKind::PerNeighbour if width_fits => true,
            AttendKind::PerNeighbour => {
                return Err(Error::Device(format!(
                    "the per-neighbour kernel needs subgroups of exactly {SUBGROUP_WIDTH} invocations; \
                     adapter {} has {:?}",
                    ctx.adapter, ctx.subgroup_size
                )));
            }
        };
        if !per_neighbour {
            return tiled(ctx);
        }
        let heads = weights.config.num_heads;
        weights
            .blocks
            .iter()
            .map(|block| Kernel::new(ctx, per_neighbour_spec(block, heads)?))
            .collect::<Result<Vec<_>>>()
            .map(Self::PerNeighbour)
    }

    /// The position in `all` of segment block `segment`'s kernel, and the dynamic offset of
    /// its neighbour-weights window where it reads one (the tiled kernel).
    pub fn for_segment(&self, segment: usize) -> (usize, Option<u32>) {
        match self {
            Self::Tiled(..) => (0, Some((segment as u64 * NEIGHBOUR_STRIDE_BYTES) as u32)),
            Self::PerNeighbour(ks) => (segment.min(ks.len().saturating_sub(1)), None),
        }
    }

    /// Every distinct kernel (one bind group each).
    pub fn all(&self) -> Vec<&Kernel> {
        match self {
            Self::Tiled(k, _) => vec![k],
            Self::PerNeighbour(ks) => ks.iter().collect(),
        }
    }

    /// The tiles of the tiled kernel, where it runs.
    pub fn tile(&self) -> Option<Tile> {
        match self {
            Self::Tiled(_, tile) => Some(*tile),
            Self::PerNeighbour(_) => None,
        }
    }

    pub fn kind(&self) -> AttendKind {
        match self {
            Self::Tiled(..) => AttendKind::Tiled,
            Self::PerNeighbour(_) => AttendKind::PerNeighbour,
        }
    }
}

/// attend.wgsl with tiles `tile` and its LayerNorm row sums by subgroup operations
/// (`subgroup_rows`: where a subgroup is exactly one row group of the register tiles, 8
/// invocations) or through workgroup memory.
pub fn tiled_spec(subgroup_rows: bool, tile: Tile) -> KernelSpec {
    let (tiles, rows) = match (tile, subgroup_rows) {
        (Tile::Rows64, true) => (TILE, TILE_ROWS_SUBGROUP),
        (Tile::Rows64, false) => (TILE, TILE_ROWS),
        (Tile::Rows32, true) => (TILE_HALF, TILE_HALF_ROWS_SUBGROUP),
        (Tile::Rows32, false) => (TILE_HALF, TILE_HALF_ROWS),
    };
    KernelSpec::new(
        OP.label,
        true,
        &[tiles, rows, GEOMETRY, ATTEND_IO, ATTEND],
        BINDINGS,
    )
}

/// attend_neighbours.wgsl with the per-neighbour code of `block` spliced in.
pub fn per_neighbour_spec(block: &SegmentBlock, heads: usize) -> Result<KernelSpec> {
    let code = neighbour_code(block, heads)?;
    let body = splice(ATTEND_NEIGHBOURS, &code)?;
    Ok(KernelSpec::new(
        "attend_neighbours",
        true,
        &[GEOMETRY, ATTEND_IO, &body],
        PER_NEIGHBOUR_BINDINGS,
    ))
}

/// The tiled kernel with the largest tiles whose workgroup memory the adapter offers (the
/// smallest, refused naming the limit, where none fits).
fn tiled(ctx: &GpuContext) -> Result<AttendKernels> {
    let subgroup_rows = ctx.subgroup_size == Some(8);
    let offered = ctx.limits.max_compute_workgroup_storage_size;
    let tile = Tile::ALL
        .into_iter()
        .find(|&tile| {
            let spec = tiled_spec(subgroup_rows, tile);
            bindings::workgroup_bytes(spec.label, &spec.source, &OVERRIDES)
                .is_ok_and(|need| need <= offered)
        })
        .unwrap_or(Tile::Rows32);
    let kernel = Kernel::new(ctx, tiled_spec(subgroup_rows, tile))?;
    Ok(AttendKernels::Tiled(kernel, tile))
}

pub fn params(
    config: &ModelConfig,
    block: &BlockAt,
    segment: usize,
    max_iterations: usize,
    modes: usize,
) -> AttendParams {
    let head_dim = HIDDEN / config.num_heads;
    AttendParams {
        modes: modes as u32,
        segments: config.segments as u32,
        segment: segment as u32,
        _pad0: 0,
        max_iterations: max_iterations as u32,
        heads: config.num_heads as u32,
        head_dim: head_dim as u32,
        key_scale: 1.0 / (head_dim as f32).sqrt(),
        lane_embed: block.lane_embed,
        fence: 0,
        _pad: 0,
        attention: block.attention,
    }
}
