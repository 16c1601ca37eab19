//! Continuous batching on a wgpu device (`Backend::pool_*`, docs/scheduling.md, "Continuous
//! batching"): several started batches held at once in one set of device buffers, each owning a
//! contiguous range of agent rows and one of lane records (placed first fit; the buffers grow
//! keeping what the held batches have there), so that a step over the active agents of every
//! batch, each at its own iteration (`upload::ActiveRow`), is one submission of the iteration's
//! dispatches. The chunked path (`start`, `iterate`, `finish`) is the pool holding one batch, in
//! slot 0 at row 0.

use std::ops::Range;

use super::backend::{GpuBackend, floats};
use super::bindings::{BatchShape, Resource};
use super::buffers::FINISH_READS;
use super::ops::{Op, Step};
use super::upload::{ActiveRow, LaneRecord, box_records, lane_records, scene_records};
use crate::error::{Error, Result};
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::{Iterated, PoolPart, check_joint_scenes};

/// A started batch in the device buffers.
#[derive(Debug, Clone)]
pub(super) struct Held {
    pub slot: usize,
    /// Its agents' rows in the per-agent buffers.
    pub rows: Range<usize>,
    /// Its lane points then its box records in `lanes`.
    pub lanes: Range<usize>,
}

/// The buffers whose contents the held batches keep from their start to their finish.
const KEPT: [Resource; 8] = [
    Resource::Lanes,
    Resource::Scenes,
    Resource::Traj,
    Resource::Scale,
    Resource::StateX,
    Resource::StateH,
    Resource::Pi,
    Resource::Edges,
];

/// The first place of `need` consecutive units outside every range of `taken`, ending at or
/// before `limit`.
fn first_fit(mut taken: Vec<Range<usize>>, need: usize, limit: usize) -> Option<usize> {
    taken.sort_by_key(|r| r.start);
    let mut at = 0;
    for r in &taken {
        if r.start >= at + need {
            break;
        }
        at = at.max(r.end);
    }
    (at + need <= limit).then_some(at)
}

/// Whether batches shaped `a` and `b` can share the buffers (the same per-row layout).
fn same_rows(a: &BatchShape, b: &BatchShape) -> bool {
    (
        a.modes,
        a.steps,
        a.segments,
        a.embed_dim,
        a.max_iterations,
        a.records,
    ) == (
        b.modes,
        b.steps,
        b.segments,
        b.embed_dim,
        b.max_iterations,
        b.records,
    )
}

impl GpuBackend {
    /// `Backend::pool_start`: `batch` into free rows and lane records beside the held batches,
    /// its records uploaded and its start kernel run; `None` where it does not fit now.
    pub(super) fn start_in(
        &mut self,
        slot: usize,
        batch: &SceneBatch,
        max_iterations: usize,
    ) -> Result<Option<Vec<f32>>> {
        if self.held.iter().any(|h| h.slot == slot) {
            return Err(Error::Device(format!(
                "pool slot {slot} already holds a started batch"
            )));
        }
        let (agents, k) = (batch.agents(), batch.modes);
        let limit = self.scene_limit(batch);
        let alone = self.held.is_empty();
        if alone && agents > limit {
            return Err(Error::Device(format!(
                "{agents} agents in one batch, but the adapter's limits \
                 (max_storage_buffer_binding_size, max_compute_workgroups_per_dimension) allow \
                 {limit} on {}",
                self.ctx.adapter
            )));
        }
        if alone {
            self.shape = None;
            self.joint_scenes.clear();
        }
        let wanted = BatchShape {
            lane_points: 0,
            lane_boxes: 0,
            ..self.shape_of(batch, 0, max_iterations)
        };
        if self.shape.is_some_and(|held| !same_rows(&held, &wanted)) {
            return Ok(None);
        }
        if self.kernels.joint() {
            check_joint_scenes(batch)?;
        }
        let lane_count = batch.lanes.len() + box_records(batch);
        let l = &self.ctx.limits;
        let lane_limit = match alone {
            // Alone, a batch too large for one binding is refused by the buffer, naming it.
            true => usize::MAX,
            false => {
                let binding = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
                usize::try_from(binding / size_of::<LaneRecord>() as u64).unwrap_or(usize::MAX)
            }
        };
        let rows_taken = self.held.iter().map(|h| h.rows.clone()).collect();
        let lanes_taken = self.held.iter().map(|h| h.lanes.clone()).collect();
        let (Some(first_row), Some(first_lane)) = (
            first_fit(rows_taken, agents, limit),
            first_fit(lanes_taken, lane_count, lane_limit),
        ) else {
            return Ok(None);
        };
        let (rows, lanes) = (
            first_row..first_row + agents,
            first_lane..first_lane + lane_count,
        );
        let extent =
            |end: usize, of: fn(&Held) -> usize| self.held.iter().map(of).fold(end, usize::max);
        let shape = BatchShape {
            scenes: extent(rows.end, |h| h.rows.end),
            lane_points: extent(lanes.end, |h| h.lanes.end),
            ..wanted
        };
        match alone {
            true => self.buffers.ensure(&self.ctx, &shape)?,
            false => {
                if self.buffers.ensure_keeping(&self.ctx, &shape, &KEPT)? {
                    self.stats.submissions += 1;
                }
            }
        }
        self.shape = Some(shape);
        self.upload(batch, &rows, first_lane)?;
        if self.kernels.joint() {
            self.joint_scenes.resize(shape.scenes, (0, 0));
            for a in 0..agents {
                let scene = batch.agent_range(batch.scene_of(a));
                self.joint_scenes[first_row + a] =
                    ((first_row + scene.start) as u32, scene.len() as u32);
            }
        }
        let step = Step {
            config: &self.config,
            packed: &self.packed,
            shape: &shape,
            rows: agents,
            first_row,
        };
        let offsets = self.write_params(&[Op::Start.params(&step)])?;
        let start: Vec<_> = offsets
            .into_iter()
            .map(|offset| self.dispatch(Op::Start, offset, agents, k))
            .collect();
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        let edges_per_row = Resource::Edges.bytes(&shape, 1).unwrap_or(0);
        encoder.clear_buffer(
            self.buffers.buffer(Resource::Edges),
            first_row as u64 * edges_per_row,
            Some(agents as u64 * edges_per_row),
        );
        self.record(&mut encoder, &start)?;
        // The initial scores, [A, K] (no logits yet).
        let scores = Resource::Scores.bytes(&shape, agents).unwrap_or(0) / 2;
        let bytes = self.submit_and_read(encoder, &[(Resource::Scores, 0, scores)])?;
        self.stats.submissions += 1;
        self.held.push(Held { slot, rows, lanes });
        Ok(Some(floats(&bytes)))
    }

    /// Writes `batch`'s trajectories and scene records at `rows`, its lane records from
    /// `first_lane` on (the scene records pointing there) and its embeddings at row 0 (only its
    /// start kernel reads them).
    fn upload(&self, batch: &SceneBatch, rows: &Range<usize>, first_lane: usize) -> Result<()> {
        let shift = u32::try_from(first_lane + batch.lanes.len() + box_records(batch))
            .map(|_| first_lane as u32)
            .map_err(|_| {
                Error::Input(format!(
                    "{first_lane} lane records held beside a batch of {} lane points; the GPU \
                     path indexes them with 32 bits",
                    batch.lanes.len()
                ))
            })?;
        let mut scenes = scene_records(batch)?;
        for s in &mut scenes {
            s.lanes = [s.lanes[0] + shift, s.lanes[1] + shift];
            s.boxes += shift;
        }
        let lanes = lane_records(batch);
        let shape = self.shape()?;
        let at = |r: Resource| r.bytes(&shape, rows.start).unwrap_or(0);
        let (q, b) = (&self.ctx.queue, &self.buffers);
        q.write_buffer(
            b.buffer(Resource::Traj),
            at(Resource::Traj),
            bytemuck::cast_slice(&batch.traj),
        );
        q.write_buffer(
            b.buffer(Resource::Embed),
            0,
            bytemuck::cast_slice(&batch.embed),
        );
        q.write_buffer(
            b.buffer(Resource::Scenes),
            at(Resource::Scenes),
            bytemuck::cast_slice(&scenes),
        );
        if !lanes.is_empty() {
            q.write_buffer(
                b.buffer(Resource::Lanes),
                (first_lane * size_of::<LaneRecord>()) as u64,
                bytemuck::cast_slice(&lanes),
            );
        }
        Ok(())
    }

    /// The active-list entries of `active` (agents of the batch in `slot`) at `iteration`,
    /// appended to `rows`.
    pub(super) fn active_rows(
        &self,
        slot: usize,
        iteration: usize,
        active: &[u32],
        rows: &mut Vec<ActiveRow>,
    ) -> Result<()> {
        let shape = self.shape()?;
        let held = self
            .held
            .iter()
            .find(|h| h.slot == slot)
            .ok_or_else(|| Error::Device(format!("pool slot {slot} holds no started batch")))?;
        if iteration >= shape.max_iterations {
            return Err(Error::Device(format!(
                "iteration {iteration} past the {} the batch was started for",
                shape.max_iterations
            )));
        }
        let n = held.rows.len();
        if let Some(&bad) = active.iter().find(|&&a| a as usize >= n) {
            return Err(Error::Device(format!(
                "active scene {bad} past the batch's {n} scenes"
            )));
        }
        let radius_factor = self.config.radius_factor(iteration);
        rows.extend(active.iter().map(|&a| ActiveRow {
            row: (held.rows.start + a as usize) as u32,
            iteration: iteration as u32,
            radius_factor,
            _pad: 0,
        }));
        Ok(())
    }

    /// `Backend::pool_iterate`: every part's active rows in one submission.
    pub(super) fn iterate_parts(&mut self, parts: &[PoolPart]) -> Result<Iterated> {
        let mut rows = Vec::with_capacity(parts.iter().map(|p| p.active.len()).sum());
        for p in parts {
            self.active_rows(p.slot, p.iteration, p.active, &mut rows)?;
        }
        let Some(dispatches) = self.prepare_rows(&rows)? else {
            return Ok(Iterated::default());
        };
        let (a, shape) = (rows.len(), self.shape()?);
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        self.record(&mut encoder, &dispatches)?;
        let scores = Resource::Scores.bytes(&shape, a).unwrap_or(0);
        let bytes = self.submit_and_read(encoder, &[(Resource::Scores, 0, scores)])?;
        self.count_iteration(a, dispatches.len(), 1);
        let mut scores = floats(&bytes);
        let pi = scores.split_off(a * shape.modes);
        Ok(Iterated { scores, pi })
    }

    /// `Backend::pool_finish`: reads the batch in `slot` into `out` and frees its rows.
    pub(super) fn finish_slot(&mut self, slot: usize, out: &mut RefineOutput) -> Result<()> {
        let shape = self.shape()?;
        let at = self
            .held
            .iter()
            .position(|h| h.slot == slot)
            .ok_or_else(|| Error::Device(format!("pool slot {slot} holds no started batch")))?;
        let rows = self.held[at].rows.clone();
        let copies = FINISH_READS.map(|r| {
            let per_row = r.bytes(&shape, 1).unwrap_or(0);
            (r, rows.start as u64 * per_row, rows.len() as u64 * per_row)
        });
        let [traj, scale, pi, edges] = copies.map(|(_, _, bytes)| bytes as usize);
        if out.traj.len() * 4 != traj
            || out.scale.len() * 4 != scale
            || out.pi.len() * 4 != pi
            || out.edges.len() * 4 != edges
            || out.max_iterations != shape.max_iterations
        {
            return Err(Error::Device(
                "finish was given an output shaped unlike the started batch".into(),
            ));
        }
        let encoder = self.ctx.device.create_command_encoder(&Default::default());
        let bytes = self.submit_and_read(encoder, &copies)?;
        self.stats.submissions += 1;
        let (traj_b, rest) = bytes.split_at(traj);
        let (scale_b, rest) = rest.split_at(scale);
        let (pi_b, edges_b) = rest.split_at(pi);
        out.traj = floats(traj_b);
        out.scale = floats(scale_b);
        out.pi = floats(pi_b);
        out.edges = bytemuck::pod_collect_to_vec(edges_b);
        self.held.remove(at);
        if self.held.is_empty() {
            self.reset_pool();
        }
        Ok(())
    }

    /// `Backend::pool_reset`: holds nothing.
    pub(super) fn reset_pool(&mut self) {
        self.held.clear();
        self.shape = None;
        self.joint_scenes.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_go_to_the_first_gap_that_fits() {
        assert_eq!(first_fit(vec![], 5, 10), Some(0));
        assert_eq!(first_fit(vec![], 11, 10), None);
        // Taken 2..4 and 7..9: 2 fit at 0, 3 at 4, 4 only after 9.
        let taken = || vec![7..9, 2..4];
        assert_eq!(first_fit(taken(), 2, 20), Some(0));
        assert_eq!(first_fit(taken(), 3, 20), Some(4));
        assert_eq!(first_fit(taken(), 4, 20), Some(9));
        assert_eq!(first_fit(taken(), 4, 12), None);
        assert_eq!(first_fit(taken(), 0, 12), Some(0));
    }
}
