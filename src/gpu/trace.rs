//! An iteration kernel by kernel: every op in its own submission, its output read back and laid
//! out as the CPU reference's stages (`cpu::stages`), so a parity test names the first kernel
//! whose output differs. It walks the stages in order (`Stage::iteration`): a stage with an op
//! runs it and reads the op's output; the trajectories have no op and are read as the updates
//! left them. For tests and debugging; `iterate` runs the same ops in one submission. Each stage's
//! wall-clock time (its submission and read-back) is kept for `traced_seconds`, a profile by kernel.

use super::backend::{GpuBackend, floats};
use super::bindings::Resource;
use super::ops::Op;
use super::upload::AnchorRecord;
use crate::cpu::stages::{Stage, StageOutput};
use crate::error::{Error, Result};
use crate::schedule::Iterated;

impl GpuBackend {
    /// `Backend::iterate`, one kernel at a time; also returns every stage's output over the
    /// active scenes (`Stage::iteration` order).
    pub fn iterate_traced(
        &mut self,
        iteration: usize,
        active: &[u32],
    ) -> Result<(Iterated, Vec<StageOutput>)> {
        let Some(dispatches) = self.prepare_iteration(iteration, active)? else {
            return Ok((Iterated::default(), Vec::new()));
        };
        let shape = self.shape()?;
        let a = active.len();
        let mut stages = Vec::new();
        let mut submissions = 0;
        // Dispatches no stage reads (the joint model's interaction steps) run with the stage
        // after them.
        let mut next = 0;
        self.traced_seconds.clear();
        for stage in Stage::iteration(self.config.segments) {
            let started = std::time::Instant::now();
            let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
            let read = match Op::of_stage(stage) {
                Some(op) => {
                    let at = dispatches.iter().position(|d| d.op == op).ok_or_else(|| {
                        Error::Device(format!("the iteration has no {op:?} dispatch"))
                    })?;
                    self.record(&mut encoder, &dispatches[next.min(at)..=at])?;
                    next = at + 1;
                    op.kernel().output
                }
                None => Resource::Traj,
            };
            let rows = if read.per_active() { a } else { shape.scenes };
            let bytes = read.bytes(&shape, rows).unwrap_or(0);
            let values = floats(&self.submit_and_read(encoder, &[(read, 0, bytes)])?);
            submissions += 1;
            self.traced_seconds
                .push((stage, started.elapsed().as_secs_f64()));
            let values = if read == Resource::Anchors {
                // Each record's position, heading (cos, sin) and radius.
                let records: Vec<AnchorRecord> = bytemuck::pod_collect_to_vec(&values);
                records
                    .iter()
                    .flat_map(|r| {
                        [
                            r.position[0],
                            r.position[1],
                            r.heading[0],
                            r.heading[1],
                            r.radius,
                        ]
                    })
                    .collect()
            } else if read.per_active() {
                values
            } else {
                // Per scene of the batch: the active scenes' rows, in active-list order.
                let per_scene = values.len() / shape.scenes.max(1);
                active
                    .iter()
                    .flat_map(|&scene| {
                        let at = scene as usize * per_scene;
                        values[at..at + per_scene].to_vec()
                    })
                    .collect()
            };
            stages.push(StageOutput { stage, values });
        }
        self.count_iteration(a, dispatches.len(), submissions);
        let mut scores = stages
            .iter()
            .find(|s| s.stage == Stage::Head)
            .map(|s| s.values.clone())
            .unwrap_or_default();
        let pi = scores.split_off(a * shape.modes);
        Ok((Iterated { scores, pi }, stages))
    }

    /// Wall-clock seconds of each stage of the last `iterate_traced` (its kernels' submission
    /// and the read-back of its output), in run order.
    pub fn traced_seconds(&self) -> &[(Stage, f64)] {
        &self.traced_seconds
    }
}
