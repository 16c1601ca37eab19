//! `Backend` on a wgpu device. Pipelines and weights are set up once; per-batch buffers only
//! grow. Each iteration is one submission of its ops (`ops::Op::iteration`: anchors, then per
//! segment the fused retrieval/attention kernel and the update kernel, then the head kernel)
//! over the active scenes only; the scheduler reads back just the A x K scores and logits it
//! decides on. Several started batches share the buffers (`pool`): a step's active rows may
//! belong to any of them, each at its own iteration; the chunked path holds one.

use std::sync::Arc;

use wgpu::util::DeviceExt;

use super::adapter::AdapterRequirement;
use super::attend::{self, AttendJob, AttendKind, Tile as AttendTile};
use super::bindings::{BatchShape, PARAMS_RECORD, Resource};
use super::buffers::{BatchBuffers, readback_bytes};
use super::context::{GpuContext, Requirements};
use super::groups::BindGroups;
use super::interact;
use super::ops::{self, Kernels, Op, Step};
use super::pipelines::{CHANNELS, ELEMENTS};
use super::pool::Held;
use super::upload::{ActiveRow, LaneRecord, box_records};
use super::weights::{NEIGHBOUR_STRIDE_BYTES, NEIGHBOUR_WORDS, PackedWeights};
use crate::cpu::stages::Stage;
use crate::error::{Error, Result};
use crate::geometry::LaneBoxes;
use crate::model::{HIDDEN, ModelConfig, Weights};
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::{Backend, Iterated, PoolPart};

/// What the backend has dispatched since it was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DispatchStats {
    /// (scene, iteration) units covered by refinement dispatches.
    pub scene_iterations: u64,
    /// Refinement dispatches (anchors, attend, update, head).
    pub refinement_dispatches: u64,
    /// Queue submissions.
    pub submissions: u64,
}

pub struct GpuBackend {
    pub(super) ctx: GpuContext,
    pub(super) config: ModelConfig,
    pub(super) packed: PackedWeights,
    pub(super) kernels: Kernels,
    pub(super) buffers: BatchBuffers,
    groups: Option<BindGroups>,
    /// The held batches' rows and lane records (`scenes`, `lane_points`: their extent).
    pub(super) shape: Option<BatchShape>,
    pub(super) stats: DispatchStats,
    scene_cap: Option<usize>,
    /// Per row of the held batches, its scene's first row and agent count (joint weights).
    pub(super) joint_scenes: Vec<(u32, u32)>,
    /// The started batches, by slot (`pool`).
    pub(super) held: Vec<Held>,
    /// Seconds each stage of the last traced iteration took (`trace`).
    pub(super) traced_seconds: Vec<(Stage, f64)>,
}

/// What the kernels need of an adapter (`subgroups`: use subgroup operations where offered):
/// the bindings per stage counted from the kernels' tables. Workgroup memory is checked per
/// kernel as it is built (`Kernel::new`).
fn requirements(subgroups: bool) -> Requirements {
    Requirements {
        subgroups,
        storage_buffers_per_stage: ops::most_bindings(true),
        uniform_buffers_per_stage: ops::most_bindings(false),
        invocations_per_workgroup: CHANNELS.max(ELEMENTS),
        uniform_binding_bytes: (NEIGHBOUR_WORDS as u64 * 4).max(PARAMS_RECORD),
    }
}

/// How to open a [`GpuBackend`]: `GpuOptions::default()` is what `GpuBackend::new` opens.
#[derive(Debug, Clone)]
pub struct GpuOptions {
    /// Use subgroup operations where the adapter offers them (else the kernels every adapter
    /// runs, and the tiled retrieval/attention kernel).
    pub subgroups: bool,
    /// The retrieval/attention kernel (`Auto`: chosen by adapter and job size).
    pub attend: AttendKind,
    /// No device limit better than these (`wgpu::Limits::default()` is WebGPU's guarantee):
    /// the kernels that fit, or an error naming the limit.
    pub limits: Option<wgpu::Limits>,
    /// About how many scenes the backend will refine in all, where the caller knows
    /// (`AttendKind::Auto` takes the kernel that compiles in seconds for a short job on a
    /// software adapter); `None` expects a long one.
    pub expected_scenes: Option<usize>,
}

impl Default for GpuOptions {
    fn default() -> Self {
        Self {
            subgroups: true,
            attend: AttendKind::Auto,
            limits: None,
            expected_scenes: None,
        }
    }
}

impl GpuBackend {
    /// A backend on the adapter `requirement` prefers.
    pub fn new(weights: Arc<Weights>, requirement: AdapterRequirement) -> Result<Self> {
        Self::open(weights, requirement, &GpuOptions::default())
    }

    /// `new` on a device opened with no limit better than `cap`'s (`wgpu::Limits::default()`
    /// is WebGPU's guarantee): the kernels that fit, or an error naming the limit.
    pub fn with_limits(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        cap: &wgpu::Limits,
    ) -> Result<Self> {
        let limits = Some(cap.clone());
        Self::open(
            weights,
            requirement,
            &GpuOptions {
                limits,
                ..GpuOptions::default()
            },
        )
    }

    /// `new` with the retrieval/attention kernel `kind` (to compare the kernels on one adapter).
    pub fn with_attend(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        kind: AttendKind,
    ) -> Result<Self> {
        let options = GpuOptions {
            attend: kind,
            ..GpuOptions::default()
        };
        Self::open(weights, requirement, &options)
    }

    /// `with_attend` on a device with no limit better than `cap`'s.
    pub fn with_attend_and_limits(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        kind: AttendKind,
        cap: &wgpu::Limits,
    ) -> Result<Self> {
        let options = GpuOptions {
            attend: kind,
            limits: Some(cap.clone()),
            ..GpuOptions::default()
        };
        Self::open(weights, requirement, &options)
    }

    /// `new` with the kernels every adapter runs, never subgroup operations (to compare the
    /// two kinds of kernels on one adapter).
    pub fn without_subgroups(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
    ) -> Result<Self> {
        let options = GpuOptions {
            subgroups: false,
            ..GpuOptions::default()
        };
        Self::open(weights, requirement, &options)
    }

    /// A backend on the adapter `requirement` prefers, opened as `options` say.
    pub fn open(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        options: &GpuOptions,
    ) -> Result<Self> {
        let config = weights.config.clone();
        if config.num_heads > attend::MAX_HEADS || !HIDDEN.is_multiple_of(config.num_heads) {
            return Err(Error::Device(format!(
                "the GPU kernels support 1 to {} attention heads dividing {HIDDEN}; the weights \
                 have {}",
                attend::MAX_HEADS,
                config.num_heads
            )));
        }
        let ctx = GpuContext::open(
            requirement,
            &requirements(options.subgroups),
            options.limits.as_ref(),
        )?;
        let alignment = u64::from(ctx.limits.min_uniform_buffer_offset_alignment);
        if !PARAMS_RECORD.is_multiple_of(alignment)
            || !NEIGHBOUR_STRIDE_BYTES.is_multiple_of(alignment)
        {
            return Err(Error::Device(format!(
                "adapter {} needs min_uniform_buffer_offset_alignment = {alignment}, which does \
                 not divide the {PARAMS_RECORD}-byte params records",
                ctx.adapter
            )));
        }
        let job = AttendJob {
            kind: options.attend,
            expected_scenes: options.expected_scenes,
        };
        let kernels = Kernels::build(&ctx, &weights, job)?;
        let packed = PackedWeights::new(&weights);
        let (weights_main, weights_neighbour) = ctx.checked("uploading the weights", |device| {
            let main = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("weights"),
                contents: bytemuck::cast_slice(&packed.main),
                usage: wgpu::BufferUsages::STORAGE,
            });
            let neighbour = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("neighbour weights"),
                contents: bytemuck::cast_slice(&packed.neighbour),
                usage: wgpu::BufferUsages::UNIFORM,
            });
            (main, neighbour)
        })?;
        let buffers = BatchBuffers::new(&ctx, weights_main, weights_neighbour);
        Ok(Self {
            ctx,
            config,
            packed,
            kernels,
            buffers,
            groups: None,
            shape: None,
            stats: DispatchStats::default(),
            scene_cap: None,
            joint_scenes: Vec::new(),
            traced_seconds: Vec::new(),
            held: Vec::new(),
        })
    }

    /// What has been dispatched so far.
    pub fn stats(&self) -> DispatchStats {
        self.stats
    }

    /// Caps the scenes per chunk below what the adapter's limits allow (to exercise chunking).
    pub fn set_scene_cap(&mut self, cap: Option<usize>) {
        self.scene_cap = cap;
    }

    pub fn adapter(&self) -> &super::AdapterSummary {
        &self.ctx.adapter
    }

    /// The subgroup width the kernels were built for, where the device runs subgroup operations
    /// of one width.
    pub fn subgroup_size(&self) -> Option<u32> {
        self.ctx.subgroup_size
    }

    /// The retrieval/attention kernel this backend runs (`Tiled` or `Lanes`).
    pub fn attend_kind(&self) -> AttendKind {
        self.kernels.attend_kind()
    }

    /// The tiles of the tiled retrieval/attention kernel, where it runs (the largest whose
    /// workgroup memory the adapter offers).
    pub fn attend_tile(&self) -> Option<AttendTile> {
        self.kernels.attend_tile()
    }

    /// The shape of a batch like `batch` of `scenes` scenes run for up to `max_iterations`.
    pub(super) fn shape_of(
        &self,
        batch: &SceneBatch,
        scenes: usize,
        max_iterations: usize,
    ) -> BatchShape {
        BatchShape {
            scenes,
            modes: batch.modes,
            steps: batch.steps,
            segments: self.config.segments,
            embed_dim: batch.embed_dim,
            max_iterations,
            lane_points: batch.lanes.len(),
            lane_boxes: box_records(batch),
            records: self.iteration_ops().len(),
        }
    }

    /// An iteration's ops: with the interaction steps where the weights are joint.
    fn iteration_ops(&self) -> Vec<Op> {
        match self.kernels.joint() {
            true => Op::joint_iteration(self.config.segments),
            false => Op::iteration(self.config.segments),
        }
    }

    /// Scenes per chunk the adapter's limits allow for batches shaped like `batch`, ignoring
    /// lane points.
    pub(super) fn scene_limit(&self, batch: &SceneBatch) -> usize {
        let l = &self.ctx.limits;
        let k = batch.modes as u64;
        let one = BatchShape {
            lane_points: 0,
            lane_boxes: 0,
            ..self.shape_of(batch, 1, self.config.iterations)
        };
        // The largest storage buffer's bytes per scene.
        let per_scene = Resource::BATCH
            .iter()
            .filter(|&&r| r != Resource::Params)
            .filter_map(|r| r.bytes(&one, 1))
            .max()
            .unwrap_or(1)
            .max(1);
        let binding = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        let readback = readback_bytes(&one);
        let dispatch = u64::from(l.max_compute_workgroups_per_dimension);
        let by_anchors = dispatch * u64::from(ELEMENTS) / k.max(1);
        let limit = (binding / per_scene)
            .min(l.max_buffer_size / readback.max(1))
            .min(dispatch)
            .min(by_anchors);
        usize::try_from(limit).unwrap_or(usize::MAX).max(1)
    }

    fn bind_groups(&mut self) {
        let generation = self.buffers.generation;
        if self
            .groups
            .as_ref()
            .is_some_and(|g| g.generation == generation)
        {
            return;
        }
        self.groups = Some(BindGroups::new(&self.ctx, &self.kernels, &self.buffers));
    }

    /// Writes params records, one per `PARAMS_RECORD` slot; returns each record's offset.
    pub(super) fn write_params(&mut self, records: &[Vec<u8>]) -> Result<Vec<u32>> {
        let mut bytes = Vec::with_capacity(records.len() * PARAMS_RECORD as usize);
        let mut offsets = Vec::with_capacity(records.len());
        for r in records {
            offsets.push(bytes.len() as u32);
            bytes.extend_from_slice(r);
            bytes.resize(
                offsets.last().copied().unwrap_or(0) as usize + PARAMS_RECORD as usize,
                0,
            );
        }
        self.buffers
            .ensure_bytes(&self.ctx, Resource::Params, bytes.len() as u64)?;
        self.bind_groups();
        self.ctx
            .queue
            .write_buffer(self.buffers.buffer(Resource::Params), 0, &bytes);
        Ok(offsets)
    }

    /// Submits `encoder` after copying `bytes` from `offset` of each buffer in `copies` into
    /// staging, one after another, and reads them back.
    pub(super) fn submit_and_read(
        &self,
        mut encoder: wgpu::CommandEncoder,
        copies: &[(Resource, u64, u64)],
    ) -> Result<Vec<u8>> {
        let mut at = 0;
        let staging = self.buffers.staging();
        for &(what, offset, bytes) in copies {
            if bytes > 0 {
                let source = self.buffers.buffer(what);
                encoder.copy_buffer_to_buffer(source, offset, staging, at, bytes);
            }
            at += bytes;
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.ctx.read(staging, at)
    }

    /// Checks an iteration's request (the chunked path's batch, in slot 0), uploads its active
    /// list and the params records of its ops (`Op::iteration`); returns its dispatches, or
    /// `None` when no scene is active.
    pub(super) fn prepare_iteration(
        &mut self,
        iteration: usize,
        active: &[u32],
    ) -> Result<Option<Vec<Dispatch>>> {
        let mut rows = Vec::with_capacity(active.len());
        self.active_rows(0, iteration, active, &mut rows)?;
        self.prepare_rows(&rows)
    }

    /// Uploads the active list `rows` (each row at its own iteration) and the params records of
    /// an iteration's ops; returns its dispatches, or `None` when no row is active.
    pub(super) fn prepare_rows(&mut self, rows: &[ActiveRow]) -> Result<Option<Vec<Dispatch>>> {
        let shape = self.shape()?;
        if rows.is_empty() {
            return Ok(None);
        }
        self.ctx.queue.write_buffer(
            self.buffers.buffer(Resource::ActiveScenes),
            0,
            bytemuck::cast_slice(rows),
        );
        let step = Step {
            config: &self.config,
            packed: &self.packed,
            shape: &shape,
            rows: rows.len(),
            first_row: 0,
        };
        if self.kernels.joint() {
            let active: Vec<u32> = rows.iter().map(|r| r.row).collect();
            let slots = interact::joint_slots(&active, &self.joint_scenes)?;
            self.ctx.queue.write_buffer(
                self.buffers.buffer(Resource::JointSlots),
                0,
                bytemuck::cast_slice(&slots),
            );
        }
        let ops = self.iteration_ops();
        let records: Vec<Vec<u8>> = ops.iter().map(|op| op.params(&step)).collect();
        let offsets = self.write_params(&records)?;
        Ok(Some(
            ops.into_iter()
                .zip(offsets)
                .map(|(op, offset)| self.dispatch(op, offset, rows.len(), shape.modes))
                .collect(),
        ))
    }

    /// `op` over `rows` rows of `modes` modes, its params record at `offset`.
    pub(super) fn dispatch(&self, op: Op, offset: u32, rows: usize, modes: usize) -> Dispatch {
        let (_, window) = self.kernels.index(op);
        Dispatch {
            op,
            offsets: std::iter::once(offset).chain(window).collect(),
            workgroups: op.workgroups(rows, modes),
        }
    }

    /// Records `dispatches` into one compute pass of `encoder`.
    pub(super) fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        dispatches: &[Dispatch],
    ) -> Result<()> {
        let groups = self
            .groups
            .as_ref()
            .ok_or_else(|| Error::Device("bind groups".into()))?;
        let mut pass = encoder.begin_compute_pass(&Default::default());
        for d in dispatches {
            let (Some(kernel), Some(group)) =
                (self.kernels.of(d.op), groups.of(&self.kernels, d.op))
            else {
                return Err(Error::Device(format!("no pipeline for {:?}", d.op)));
            };
            kernel.record(&mut pass, group, &d.offsets, d.workgroups);
        }
        Ok(())
    }

    /// Counts an iteration of `dispatches` over `a` scenes run in `submissions` submissions.
    pub(super) fn count_iteration(&mut self, a: usize, dispatches: usize, submissions: u64) {
        self.stats.scene_iterations += a as u64;
        self.stats.refinement_dispatches += dispatches as u64;
        self.stats.submissions += submissions;
    }

    pub(super) fn shape(&self) -> Result<BatchShape> {
        self.shape.ok_or_else(|| {
            Error::Device("the GPU backend was asked to iterate before start".into())
        })
    }
}

/// One dispatch of an iteration (`GpuBackend::prepare_iteration`).
pub(super) struct Dispatch {
    pub op: Op,
    /// Dynamic offsets, in binding order.
    pub offsets: Vec<u32>,
    pub workgroups: [u32; 3],
}

pub(super) fn floats(bytes: &[u8]) -> Vec<f32> {
    bytemuck::pod_collect_to_vec(bytes)
}

impl Backend for GpuBackend {
    fn describe(&self) -> String {
        let attention = match self.kernels.attend_tile() {
            Some(tile) => format!("tiled attention, {}-row tiles", tile.rows()),
            None => "per-neighbour attention".to_string(),
        };
        format!("gpu: {}; {attention}", self.ctx.adapter)
    }

    fn joint(&self) -> bool {
        self.kernels.joint()
    }

    fn max_batch_scenes(&self, batch: &SceneBatch) -> usize {
        // The limits count agents (rows); a chunk holds whole scenes.
        let most_agents = (0..batch.scenes())
            .map(|s| batch.agent_range(s).len())
            .max()
            .unwrap_or(1)
            .max(1);
        let mut chunk = (self.scene_limit(batch) / most_agents).max(1);
        if let Some(cap) = self.scene_cap {
            chunk = chunk.min(cap.max(1));
        }
        // Every chunk's lane points and their boxes must fit one binding too.
        let l = &self.ctx.limits;
        let lane_limit = l.max_storage_buffer_binding_size.min(l.max_buffer_size)
            / size_of::<LaneRecord>() as u64;
        let s = batch.scenes();
        let records: Vec<u64> = (0..s)
            .map(|scene| {
                let n = batch.lane_range(scene).len();
                (n + LaneBoxes::records(n)) as u64
            })
            .collect();
        let fits = |c: usize| {
            (0..s).step_by(c.max(1)).all(|first| {
                let last = (first + c).min(s);
                records[first..last].iter().sum::<u64>() <= lane_limit
            })
        };
        while chunk > 1 && !fits(chunk) {
            chunk = chunk.div_ceil(2);
        }
        chunk
    }

    fn start(&mut self, batch: &SceneBatch, max_iterations: usize) -> Result<Vec<f32>> {
        self.reset_pool();
        self.start_in(0, batch, max_iterations)?.ok_or_else(|| {
            Error::Device("the GPU backend refused a batch while holding none".into())
        })
    }

    fn iterate(
        &mut self,
        batch: &SceneBatch,
        iteration: usize,
        active: &[u32],
    ) -> Result<Iterated> {
        self.iterate_parts(&[PoolPart {
            slot: 0,
            batch,
            iteration,
            active,
        }])
    }

    fn finish(&mut self, _batch: &SceneBatch, out: &mut RefineOutput) -> Result<()> {
        self.finish_slot(0, out)
    }

    fn pools(&self) -> bool {
        true
    }

    fn pool_start(
        &mut self,
        slot: usize,
        batch: &SceneBatch,
        max_iterations: usize,
    ) -> Result<Option<Vec<f32>>> {
        self.start_in(slot, batch, max_iterations)
    }

    fn pool_reset(&mut self) {
        self.reset_pool();
    }

    fn pool_iterate(&mut self, parts: &[PoolPart]) -> Result<Iterated> {
        self.iterate_parts(parts)
    }

    fn pool_finish(
        &mut self,
        slot: usize,
        _batch: &SceneBatch,
        out: &mut RefineOutput,
    ) -> Result<()> {
        self.finish_slot(slot, out)
    }
}
