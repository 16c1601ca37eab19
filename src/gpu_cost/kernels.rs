//! FLOPs and device-memory bytes of each GPU kernel for a run's counts, read off the shaders'
//! access patterns (`shaders/*.wgsl`); dispatches per iteration counted from the iteration's
//! stages (`cpu::stages::Stage::iteration`, the GPU's op list, `src/gpu/ops.rs`).
//!
//! - `flops` are what the kernel executes (multiply-adds x 2, as `crate::flops` counts them;
//!   norms, activations, exponentials and the retrieval's distance tests are not counted).
//!   They equal the model's share (`model_flops`) except in `attend`, which folds the keys into
//!   the query, applies the values once to the weighted mean, runs the origin MLP once per
//!   anchor and always encodes whole tiles (64 rows, or 32 within WebGPU's default limits,
//!   `RunCounts::tile_rows`); the `model_flops` of the five kernels sum to
//!   `crate::flops::Work::flops`.
//! - `bytes_dram`: every workgroup's reads and writes go to device memory, weights included
//!   (each workgroup reads every weight it applies once, `attend` its per-neighbour weights once
//!   per tile; a workgroup's repeated reads of one word hit its own cache); lane points are 24-byte records and the retrieval's reads of their positions
//!   move whole records (consecutive invocations, 32-byte sectors).
//! - `bytes_l2`: the same, but the weights and a scene's lane points come from device memory
//!   once per dispatch (the L2 cache holds them for the other workgroups); activations and state
//!   are read and written once either way.
//! - `critical_flops`: summed over dispatches, the FLOPs of the dispatch's largest workgroup
//!   (for `attend`, its anchor with the most tiles, counted as full tiles): a dispatch lasts at
//!   least as long as its slowest workgroup.

use super::counts::{RunCounts, TILE_ROWS};
use crate::cpu::stages::Stage;
use crate::flops::MultiplyAdds;
use crate::model::{HIDDEN, ModelConfig};

const F32: u64 = 4;
// Record sizes and the neighbour region as the GPU path lays them out; this module builds
// without the `gpu` feature, so `gpu::mirror`'s tests check each against the kernels' own.
/// Bytes of a lane-point record (`Lane`).
pub const LANE_RECORD: u64 = 24;
/// Bytes of a scene record (`Scene`).
pub const SCENE_RECORD: u64 = 32;
/// Bytes of an anchor record (`Anchor`).
pub const ANCHOR_RECORD: u64 = 32;
/// Bytes of an active-list entry (`gpu::upload::ActiveRow`: row, iteration, radius factor).
pub const ACTIVE_ROW: u64 = 16;
/// Bytes of a params record.
pub const PARAMS_RECORD: u64 = 512;
/// vec4s of a block's neighbour region read per tile (all but the categorical tables) and once
/// per anchor (the tables; per tile with 32-row tiles, which add them row by row),
/// `attend.wgsl` / `weights.rs`.
pub const NEIGHBOUR_TILE_VEC4: u64 = 3312;
pub const NEIGHBOUR_TABLE_VEC4: u64 = 112;

/// Dispatches of the kernel `label` in one iteration of `segments` blocks.
fn per_iteration(label: &str, segments: u64) -> u64 {
    Stage::iteration(segments as usize)
        .filter(|s| s.kernel() == Some(label))
        .count() as u64
}

/// Dispatches (and params records) of one iteration of `segments` blocks.
fn ops_per_iteration(segments: u64) -> u64 {
    Stage::iteration(segments as usize)
        .filter(|s| s.kernel().is_some())
        .count() as u64
}

/// One kernel's work over a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KernelCost {
    pub kernel: &'static str,
    pub dispatches: u64,
    pub workgroups: u64,
    pub model_flops: u64,
    pub flops: u64,
    pub bytes_l2: u64,
    pub bytes_dram: u64,
    pub critical_flops: u64,
}

/// Host-device traffic over the bus and the synchronous submissions (each ends in a readback).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HostCost {
    pub submissions: u64,
    pub upload_bytes: u64,
    pub readback_bytes: u64,
}

/// Words of a Linear (weight and bias).
fn linear(inputs: u64, outputs: u64) -> u64 {
    inputs * outputs + outputs
}

/// Words of `Linear(inputs, H) -> LayerNorm -> ReLU -> Linear(H, outputs)`.
fn mlp(inputs: u64, outputs: u64) -> u64 {
    let h = HIDDEN as u64;
    linear(inputs, h) + 2 * h + linear(h, outputs)
}

/// The five kernels' costs, in dispatch order.
pub fn kernel_costs(config: &ModelConfig, embed_dim: usize, c: &RunCounts) -> Vec<KernelCost> {
    let h = HIDDEN as u64;
    let (k, n) = (c.modes, c.segments);
    let t = config.future_steps as u64;
    let d = embed_dim as u64;
    let heads = config.num_heads as u64;
    let out = 2 * config.steps_per_segment() as u64;
    let m = MultiplyAdds::of(&config_with_embed(config, embed_dim));
    let anchors = c.anchors();
    let units = c.scene_iterations * k;
    let it = c.iteration_dispatches;

    // start: one workgroup per (scene, mode); also clears `edges`.
    let start_words = linear(d, h) + 2 * linear(h, 3 * h) + mlp(h, 1) + h;
    let start_act = F32 * (d + 2 * h + 1);
    let start_wg = c.scenes * k;
    let start_flops = 2 * m.per_mode_start;
    let start = KernelCost {
        kernel: "start",
        dispatches: c.batches,
        workgroups: start_wg,
        model_flops: start_wg * start_flops,
        flops: start_wg * start_flops,
        bytes_l2: c.batches * start_words * F32 + start_wg * start_act + c.edge_slots * F32,
        bytes_dram: start_wg * (start_words * F32 + start_act) + c.edge_slots * F32,
        critical_flops: c.batches * start_flops,
    };

    // anchors: one invocation per (active scene, mode): active index, scene record, the
    // trajectory, N anchor records written. Geometry only, no multiply-adds counted.
    let anchor_bytes = units * (F32 + SCENE_RECORD + 2 * t * F32 + n * ANCHOR_RECORD);
    let anchor = KernelCost {
        kernel: "anchors",
        dispatches: it * per_iteration("anchors", n),
        workgroups: c.anchor_groups,
        model_flops: 0,
        flops: 0,
        bytes_l2: anchor_bytes,
        bytes_dram: anchor_bytes,
        critical_flops: 0,
    };

    // attend: one workgroup per anchor.
    let prologue_words = 2 * h + linear(h, h) + h * h + mlp(2, h) + 2 * h;
    let lin_v = linear(h, h);
    // 64-row tiles read the categorical tables once per anchor, smaller ones once per tile.
    let rows = if c.tile_rows == 0 {
        TILE_ROWS
    } else {
        c.tile_rows
    };
    let tables_per_tile = rows < TILE_ROWS;
    let table_words = 4 * NEIGHBOUR_TABLE_VEC4;
    let (anchor_tables, tile_words) = if tables_per_tile {
        (0, 4 * (NEIGHBOUR_TILE_VEC4 + NEIGHBOUR_TABLE_VEC4))
    } else {
        (table_words, 4 * NEIGHBOUR_TILE_VEC4)
    };
    let prologue_macs = 3 * h * h + 2 * h;
    let tile_macs = 2 * rows * 2 * h + 3 * rows * h * h + heads * rows * h;
    let quad_macs = 8 * h * 4;
    let attend_act = ANCHOR_RECORD + SCENE_RECORD + 2 * h * F32 + F32;
    let attend_dispatches = it * per_iteration("attend", n);
    let attend = KernelCost {
        kernel: "attend",
        dispatches: attend_dispatches,
        workgroups: anchors,
        model_flops: 2 * (c.neighbours * m.per_neighbour + anchors * h * h),
        flops: 2
            * (anchors * prologue_macs
                + c.anchors_with_neighbours * h * h
                + c.tiles * tile_macs
                + c.tile_quads * quad_macs),
        bytes_l2: attend_dispatches
            * (prologue_words + lin_v + table_words + 4 * NEIGHBOUR_TILE_VEC4)
            * F32
            + anchors * attend_act
            + c.lanes_per_dispatch * LANE_RECORD,
        bytes_dram: (anchors * (prologue_words + anchor_tables)
            + c.anchors_with_neighbours * lin_v
            + c.tiles * tile_words)
            * F32
            + anchors * attend_act
            + (c.lanes_scanned + c.neighbours) * LANE_RECORD,
        critical_flops: 2
            * (attend_dispatches * (prologue_macs + h * h)
                + c.critical_tiles * (tile_macs + (rows / 4) * quad_macs)),
    };

    // update: one workgroup per anchor; x and the attended vector in, x, the segment's
    // offsets (read and written) and scales out.
    let update_words = 2 * h
        + 4 * linear(h, h)
        + 2 * h
        + linear(h, 4 * h)
        + linear(4 * h, h)
        + h
        + 2 * mlp(h, out);
    let update_act = F32 + F32 * (3 * h + 3 * out);
    let update_flops = 2 * (m.per_anchor - h * h);
    let update_dispatches = it * per_iteration("update", n);
    let update = KernelCost {
        kernel: "update",
        dispatches: update_dispatches,
        workgroups: anchors,
        model_flops: anchors * update_flops,
        flops: anchors * update_flops,
        bytes_l2: update_dispatches * update_words * F32 + anchors * update_act,
        bytes_dram: anchors * (update_words * F32 + update_act),
        critical_flops: update_dispatches * update_flops,
    };

    // head: one workgroup per (active scene, mode); x and h in, h, the logit and two scores out.
    let head_words = h + mlp(h, 1) + 2 * linear(h, 3 * h) + mlp(h, 1);
    let head_act = F32 + F32 * (3 * h + 3);
    let head_flops = 2 * m.per_mode_iteration;
    let head_dispatches = it * per_iteration("head", n);
    let head = KernelCost {
        kernel: "head",
        dispatches: head_dispatches,
        workgroups: units,
        model_flops: units * head_flops,
        flops: units * head_flops,
        bytes_l2: head_dispatches * head_words * F32 + units * head_act,
        bytes_dram: units * (head_words * F32 + head_act),
        critical_flops: head_dispatches * head_flops,
    };
    let mut kernels = vec![start, anchor, attend, update, head];
    // A dispatch of few workgroups may not touch every weight it is charged for once.
    for k in &mut kernels {
        k.bytes_l2 = k.bytes_l2.min(k.bytes_dram);
    }
    kernels
}

/// What crosses the bus: the batch up (trajectories, embeddings, scene and lane records, per
/// iteration the active list and a params record of 512 bytes per op), and back the initial
/// scores, per iteration the active scenes' scores and logits, and at the end the
/// trajectories, scales, logits and edge counts.
pub fn host_cost(config: &ModelConfig, embed_dim: usize, c: &RunCounts) -> HostCost {
    let (k, n) = (c.modes, c.segments);
    let traj = c.scenes * k * config.future_steps as u64 * 2 * F32;
    let upload = traj
        + c.scenes * k * embed_dim as u64 * F32
        + c.scenes * SCENE_RECORD
        + c.lane_points * LANE_RECORD
        + c.batches * PARAMS_RECORD
        + c.scene_iterations * ACTIVE_ROW
        + c.iteration_dispatches * ops_per_iteration(n) * PARAMS_RECORD;
    let readback = c.scenes * k * F32
        + c.scene_iterations * 2 * k * F32
        + 2 * traj
        + c.scenes * k * F32
        + c.edge_slots * F32;
    HostCost {
        submissions: c.submissions(),
        upload_bytes: upload,
        readback_bytes: readback,
    }
}

/// `config` with the batch's embedding width (the compressor's inputs).
fn config_with_embed(config: &ModelConfig, embed_dim: usize) -> ModelConfig {
    let mut c = config.clone();
    c.embed_dim = embed_dim;
    c
}
