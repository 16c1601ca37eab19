//! `Backend` on a wgpu device. Pipelines and weights are set up once; per-batch buffers only
//! grow. Each iteration is one submission: anchors, then per segment the fused
//! retrieval/attention kernel and the update kernel, then the head kernel, over the active
//! scenes only; the scheduler reads back just the A x K scores and logits it decides on.

use std::sync::Arc;

use wgpu::util::DeviceExt;

use super::adapter::AdapterRequirement;
use super::attend::AttendKind;
use super::buffers::{ANCHOR_BYTES, BatchBuffers, BatchShape, LANE_BYTES, SCENE_BYTES};
use super::context::{GpuContext, Requirements};
use super::groups::BindGroups;
use super::pipelines::{CHANNELS, ELEMENTS, Kernel, PARAMS_RECORD};
use super::upload::{lane_records, scene_records};
use super::weights::{NEIGHBOUR_STRIDE_BYTES, NEIGHBOUR_WORDS, PackedWeights};
use super::{anchors, attend, head, start, update};
use crate::error::{Error, Result};
use crate::model::{HIDDEN, ModelConfig, Weights};
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::{Backend, Iterated};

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

pub(super) struct Kernels {
    pub(super) start: Kernel,
    pub(super) anchors: Kernel,
    pub(super) attend: attend::AttendKernels,
    pub(super) update: Kernel,
    pub(super) head: Kernel,
}

pub struct GpuBackend {
    pub(super) ctx: GpuContext,
    pub(super) config: ModelConfig,
    packed: PackedWeights,
    weights_main: wgpu::Buffer,
    weights_neighbour: wgpu::Buffer,
    kernels: Kernels,
    buffers: BatchBuffers,
    groups: Option<BindGroups>,
    shape: Option<BatchShape>,
    stats: DispatchStats,
    scene_cap: Option<usize>,
}

/// What the kernels need of an adapter (`subgroups`: use subgroup operations where offered).
/// Workgroup memory is checked per kernel as it is built (`Kernel::new`).
fn requirements(subgroups: bool) -> Requirements {
    Requirements {
        subgroups,
        // attend.wgsl: weights (twice), lanes, scenes, anchors, x, attended, edges.
        storage_buffers_per_stage: 8,
        uniform_buffers_per_stage: 2,
        invocations_per_workgroup: CHANNELS.max(ELEMENTS),
        uniform_binding_bytes: (NEIGHBOUR_WORDS as u64 * 4).max(PARAMS_RECORD),
    }
}

impl GpuBackend {
    /// A backend on the adapter `requirement` prefers.
    pub fn new(weights: Arc<Weights>, requirement: AdapterRequirement) -> Result<Self> {
        Self::build(weights, requirement, true, AttendKind::Auto, None)
    }

    /// `new` on a device opened with no limit better than `cap`'s (`wgpu::Limits::default()`
    /// is WebGPU's guarantee): the kernels that fit, or an error naming the limit.
    pub fn with_limits(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        cap: &wgpu::Limits,
    ) -> Result<Self> {
        Self::build(weights, requirement, true, AttendKind::Auto, Some(cap))
    }

    /// `new` with the retrieval/attention kernel `kind` (to compare the kernels on one adapter).
    pub fn with_attend(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        kind: AttendKind,
    ) -> Result<Self> {
        Self::build(weights, requirement, true, kind, None)
    }

    /// `new` with the kernels every adapter runs, never subgroup operations (to compare the
    /// two kinds of kernels on one adapter).
    pub fn without_subgroups(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
    ) -> Result<Self> {
        Self::build(weights, requirement, false, AttendKind::Tiled, None)
    }

    fn build(
        weights: Arc<Weights>,
        requirement: AdapterRequirement,
        subgroups: bool,
        kind: AttendKind,
        cap: Option<&wgpu::Limits>,
    ) -> Result<Self> {
        let config = weights.config.clone();
        if config.num_heads > attend::MAX_HEADS || HIDDEN % config.num_heads != 0 {
            return Err(Error::Device(format!(
                "the GPU kernels support 1 to {} attention heads dividing {HIDDEN}; the weights \
                 have {}",
                attend::MAX_HEADS,
                config.num_heads
            )));
        }
        let ctx = GpuContext::open(requirement, &requirements(subgroups), cap)?;
        let alignment = u64::from(ctx.limits.min_uniform_buffer_offset_alignment);
        if PARAMS_RECORD % alignment != 0 || NEIGHBOUR_STRIDE_BYTES % alignment != 0 {
            return Err(Error::Device(format!(
                "adapter {} needs min_uniform_buffer_offset_alignment = {alignment}, which does \
                 not divide the {PARAMS_RECORD}-byte params records",
                ctx.adapter
            )));
        }
        let kernels = Kernels {
            start: Kernel::new(&ctx, start::spec())?,
            anchors: Kernel::new(&ctx, anchors::spec())?,
            attend: attend::AttendKernels::build(&ctx, &weights, kind)?,
            update: Kernel::new(&ctx, update::spec())?,
            head: Kernel::new(&ctx, head::spec())?,
        };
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
        let buffers = BatchBuffers::new(&ctx);
        Ok(Self {
            ctx,
            config,
            packed,
            weights_main,
            weights_neighbour,
            kernels,
            buffers,
            groups: None,
            shape: None,
            stats: DispatchStats::default(),
            scene_cap: None,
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
        self.kernels.attend.kind()
    }

    /// Scenes per chunk the adapter's limits allow for batches shaped like `batch`, ignoring
    /// lane points.
    fn scene_limit(&self, batch: &SceneBatch) -> usize {
        let l = &self.ctx.limits;
        let (k, t, n) = (
            batch.modes as u64,
            batch.steps as u64,
            self.config.segments as u64,
        );
        let i = self.config.iterations as u64;
        let per_scene = [
            k * t * 2 * 4,
            k * HIDDEN as u64 * 4,
            i * n * k * 4,
            k * batch.embed_dim as u64 * 4,
            SCENE_BYTES,
            n * k * ANCHOR_BYTES,
        ]
        .into_iter()
        .max()
        .unwrap_or(1)
        .max(1);
        let binding = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        let readback = BatchShape {
            scenes: 1,
            modes: batch.modes,
            steps: batch.steps,
            segments: self.config.segments,
            embed_dim: batch.embed_dim,
            max_iterations: self.config.iterations,
            lane_points: 0,
        }
        .readback_bytes();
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
        self.groups = Some(BindGroups::new(
            &self.ctx,
            &self.kernels,
            &self.buffers,
            &self.weights_main,
            &self.weights_neighbour,
        ));
    }

    /// Writes params records, one per `PARAMS_RECORD` slot; returns each record's offset.
    fn write_params(&mut self, records: &[&[u8]]) -> Result<Vec<u32>> {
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
        if self.buffers.params.ensure(&self.ctx, bytes.len() as u64)? {
            self.buffers.generation += 1;
        }
        self.bind_groups();
        self.ctx
            .queue
            .write_buffer(self.buffers.params.buffer(), 0, &bytes);
        Ok(offsets)
    }

    /// Submits `encoder` after copying the first `bytes` of each buffer in `copies` into staging,
    /// one after another, and reads them back.
    pub(super) fn submit_and_read(
        &self,
        mut encoder: wgpu::CommandEncoder,
        copies: &[(Readback, u64)],
    ) -> Result<Vec<u8>> {
        let mut at = 0;
        for &(what, bytes) in copies {
            let b = &self.buffers;
            let source = match what {
                Readback::Traj => b.traj.buffer(),
                Readback::Scale => b.scale.buffer(),
                Readback::Pi => b.pi.buffer(),
                Readback::Edges => b.edges.buffer(),
                Readback::Scores => b.scores.buffer(),
                Readback::Anchors => b.anchors.buffer(),
                Readback::Attended => b.attended.buffer(),
                Readback::StateX => b.x.buffer(),
            };
            if bytes > 0 {
                encoder.copy_buffer_to_buffer(source, 0, self.buffers.staging.buffer(), at, bytes);
            }
            at += bytes;
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.ctx.read(self.buffers.staging.buffer(), at)
    }

    /// Checks an iteration's request, uploads the active list and the params records; returns
    /// the records' offsets (anchors, then attend and update per block, then head), or `None`
    /// when no scene is active.
    pub(super) fn prepare_iteration(
        &mut self,
        iteration: usize,
        active: &[u32],
    ) -> Result<Option<Vec<u32>>> {
        let shape = self.shape()?;
        if iteration >= shape.max_iterations {
            return Err(Error::Device(format!(
                "iteration {iteration} past the {} the batch was started for",
                shape.max_iterations
            )));
        }
        if let Some(&bad) = active.iter().find(|&&a| a as usize >= shape.scenes) {
            return Err(Error::Device(format!(
                "active scene {bad} past the batch's {} scenes",
                shape.scenes
            )));
        }
        let (a, k, n) = (active.len(), shape.modes, self.config.segments);
        if a == 0 {
            return Ok(None);
        }
        self.ctx.queue.write_buffer(
            self.buffers.active.buffer(),
            0,
            bytemuck::cast_slice(active),
        );
        let config = &self.config;
        let shared = &self.packed.shared;
        let anchor_params = anchors::params(config, iteration, a, k);
        let blocks: Vec<(attend::AttendParams, update::UpdateParams)> = (0..n)
            .map(|s| {
                let block = &self.packed.blocks[s];
                (
                    attend::params(config, block, s, iteration, shape.max_iterations, k),
                    update::params(config, shared, block, s, iteration, k),
                )
            })
            .collect();
        let head_params = head::params(shared, iteration, a, k);
        let mut records: Vec<&[u8]> = vec![bytemuck::bytes_of(&anchor_params)];
        for (att, upd) in &blocks {
            records.push(bytemuck::bytes_of(att));
            records.push(bytemuck::bytes_of(upd));
        }
        records.push(bytemuck::bytes_of(&head_params));
        self.write_params(&records).map(Some)
    }

    /// An iteration's dispatches in order over `a` active scenes: anchors, per block attend and
    /// update, head; each with the buffer it writes (what a trace reads back).
    pub(super) fn dispatches(
        &self,
        offsets: &[u32],
        a: usize,
        k: usize,
    ) -> Result<Vec<Dispatch<'_>>> {
        let groups = self
            .groups
            .as_ref()
            .ok_or_else(|| Error::Device("bind groups".into()))?;
        let kernels = &self.kernels;
        let n = self.config.segments;
        // The attend, update and head kernels: one workgroup per (mode, active scene).
        let per_mode = [k as u32, a as u32, 1];
        let mut list = vec![Dispatch {
            kernel: &kernels.anchors,
            group: &groups.anchors,
            offsets: vec![offsets[0]],
            workgroups: [anchors::workgroups(a, k), 1, 1],
            output: Readback::Anchors,
        }];
        for s in 0..n {
            let (kernel, window) = kernels.attend.for_segment(s);
            list.push(Dispatch {
                kernel,
                group: &groups.attend[kernels.attend.index(s)],
                offsets: [offsets[1 + 2 * s]].into_iter().chain(window).collect(),
                workgroups: per_mode,
                output: Readback::Attended,
            });
            list.push(Dispatch {
                kernel: &kernels.update,
                group: &groups.update,
                offsets: vec![offsets[2 + 2 * s]],
                workgroups: per_mode,
                output: Readback::StateX,
            });
        }
        list.push(Dispatch {
            kernel: &kernels.head,
            group: &groups.head,
            offsets: vec![offsets[1 + 2 * n]],
            workgroups: per_mode,
            output: Readback::Scores,
        });
        Ok(list)
    }

    /// Counts an iteration over `a` scenes run in `submissions` submissions.
    pub(super) fn count_iteration(&mut self, a: usize, submissions: u64) {
        self.stats.scene_iterations += a as u64;
        self.stats.refinement_dispatches += 2 + 2 * self.config.segments as u64;
        self.stats.submissions += submissions;
    }

    pub(super) fn shape(&self) -> Result<BatchShape> {
        self.shape.ok_or_else(|| {
            Error::Device("the GPU backend was asked to iterate before start".into())
        })
    }
}

/// Buffers read back to the host, packed one after another into staging.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Readback {
    Traj,
    Scale,
    Pi,
    Edges,
    Scores,
    Anchors,
    Attended,
    StateX,
}

/// One dispatch of an iteration (`GpuBackend::dispatches`).
pub(super) struct Dispatch<'a> {
    pub kernel: &'a Kernel,
    pub group: &'a wgpu::BindGroup,
    /// Dynamic offsets, in binding order.
    pub offsets: Vec<u32>,
    pub workgroups: [u32; 3],
    /// The buffer it writes.
    pub output: Readback,
}

pub(super) fn floats(bytes: &[u8]) -> Vec<f32> {
    bytemuck::pod_collect_to_vec(bytes)
}

impl Backend for GpuBackend {
    fn describe(&self) -> String {
        format!("gpu: {}", self.ctx.adapter)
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
        // Every chunk's lane points must fit one binding too.
        let l = &self.ctx.limits;
        let lane_limit = l.max_storage_buffer_binding_size.min(l.max_buffer_size) / LANE_BYTES;
        let s = batch.scenes();
        let fits = |c: usize| {
            (0..s).step_by(c.max(1)).all(|first| {
                let last = (first + c).min(s);
                (batch.lane_offsets[last] - batch.lane_offsets[first]) as u64 <= lane_limit
            })
        };
        while chunk > 1 && !fits(chunk) {
            chunk = chunk.div_ceil(2);
        }
        chunk
    }

    fn start(&mut self, batch: &SceneBatch, max_iterations: usize) -> Result<Vec<f32>> {
        let s = batch.agents();
        let k = batch.modes;
        let limit = self.scene_limit(batch);
        if s > limit {
            return Err(Error::Device(format!(
                "{s} agents in one batch, but the adapter's limits (max_storage_buffer_binding_size, \
                 max_compute_workgroups_per_dimension) allow {limit} on {}",
                self.ctx.adapter
            )));
        }
        let shape = BatchShape {
            scenes: s,
            modes: k,
            steps: batch.steps,
            segments: self.config.segments,
            embed_dim: batch.embed_dim,
            max_iterations,
            lane_points: batch.lanes.len(),
        };
        self.shape = Some(shape);
        self.buffers.ensure(&self.ctx, &shape)?;
        let scenes = scene_records(batch)?;
        let lanes = lane_records(batch);
        let q = &self.ctx.queue;
        let b = &self.buffers;
        q.write_buffer(b.traj.buffer(), 0, bytemuck::cast_slice(&batch.traj));
        q.write_buffer(b.embed.buffer(), 0, bytemuck::cast_slice(&batch.embed));
        q.write_buffer(b.scenes.buffer(), 0, bytemuck::cast_slice(&scenes));
        if !lanes.is_empty() {
            q.write_buffer(b.lanes.buffer(), 0, bytemuck::cast_slice(&lanes));
        }
        let p = start::params(&self.packed.shared, s, k, batch.embed_dim);
        let offsets = self.write_params(&[bytemuck::bytes_of(&p)])?;
        let groups = self
            .groups
            .as_ref()
            .ok_or_else(|| Error::Device("bind groups".into()))?;
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        encoder.clear_buffer(self.buffers.edges.buffer(), 0, None);
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            // One workgroup per (mode, scene).
            self.kernels.start.record(
                &mut pass,
                &groups.start,
                &[offsets[0]],
                [k as u32, s as u32, 1],
            );
        }
        let bytes = self.submit_and_read(encoder, &[(Readback::Scores, (s * k * 4) as u64)])?;
        self.stats.submissions += 1;
        Ok(floats(&bytes))
    }

    fn iterate(
        &mut self,
        _batch: &SceneBatch,
        iteration: usize,
        active: &[u32],
    ) -> Result<Iterated> {
        let Some(offsets) = self.prepare_iteration(iteration, active)? else {
            return Ok(Iterated::default());
        };
        let (a, k) = (active.len(), self.shape()?.modes);
        let list = self.dispatches(&offsets, a, k)?;
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            for d in &list {
                d.kernel
                    .record(&mut pass, d.group, &d.offsets, d.workgroups);
            }
        }
        let bytes = self.submit_and_read(encoder, &[(Readback::Scores, (2 * a * k * 4) as u64)])?;
        self.count_iteration(a, 1);
        let mut scores = floats(&bytes);
        let pi = scores.split_off(a * k);
        Ok(Iterated { scores, pi })
    }

    fn finish(&mut self, _batch: &SceneBatch, out: &mut RefineOutput) -> Result<()> {
        let shape = self.shape()?;
        let (s, k, t) = (shape.scenes as u64, shape.modes as u64, shape.steps as u64);
        let traj = s * k * t * 2 * 4;
        let edges = (out.edges.len() * 4) as u64;
        if out.traj.len() as u64 * 4 != traj || out.max_iterations != shape.max_iterations {
            return Err(Error::Device(
                "finish was given an output shaped unlike the started batch".into(),
            ));
        }
        let encoder = self.ctx.device.create_command_encoder(&Default::default());
        let copies = [
            (Readback::Traj, traj),
            (Readback::Scale, traj),
            (Readback::Pi, s * k * 4),
            (Readback::Edges, edges),
        ];
        let bytes = self.submit_and_read(encoder, &copies)?;
        self.stats.submissions += 1;
        let (traj_b, rest) = bytes.split_at(traj as usize);
        let (scale_b, rest) = rest.split_at(traj as usize);
        let (pi_b, edges_b) = rest.split_at((s * k * 4) as usize);
        out.traj = floats(traj_b);
        out.scale = floats(scale_b);
        out.pi = floats(pi_b);
        out.edges = bytemuck::pod_collect_to_vec(edges_b);
        self.shape = None;
        Ok(())
    }
}
