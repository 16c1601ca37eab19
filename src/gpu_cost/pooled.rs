//! The counts of a run whose steps mix scenes of several groups at different iterations
//! (continuous batching, `schedule::pool`), from the rows each step ran (`PoolStats::rows`) and
//! the groups' outputs. The per-anchor work (neighbours, tiles, lane scans) is the same as the
//! groups refined one by one; what changes is what is counted per dispatch: iterations, anchor
//! workgroups, the slowest attention workgroup and the lane points each dispatch reads. Starts
//! are counted per admission: a GPU pool would upload and start the groups admitted at one point
//! together, in one submission (`batches` = admissions, so `submissions()` = 2 x admissions +
//! steps).

use super::counts::{ANCHOR_GROUP, RunCounts, TILE_ROWS};
use crate::error::{Error, Result};
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::StepRow;

impl RunCounts {
    /// The counts of a stream refined in `steps` (each step's rows, `StepRow::group` indexing
    /// `groups`), with `admissions` points at which groups started.
    pub fn of_steps(
        groups: &[(&SceneBatch, &RefineOutput)],
        steps: &[Vec<StepRow>],
        admissions: u64,
    ) -> Result<Self> {
        let mut c = Self::default();
        for (batch, out) in groups {
            let one = Self::of(batch, out)?;
            c.add(&one);
        }
        c.batches = admissions;
        c.iteration_dispatches = 0;
        c.anchor_groups = 0;
        c.critical_tiles = 0;
        c.lanes_per_dispatch = 0;
        let (k, n) = (c.modes as usize, c.segments as usize);
        for rows in steps {
            let a = rows.len() as u64;
            if a == 0 {
                continue;
            }
            c.iteration_dispatches += 1;
            c.anchor_groups += (a * k as u64).div_ceil(ANCHOR_GROUP);
            for segment in 0..n {
                let (mut most, mut last_scene) = (0, None);
                for row in rows {
                    let Some((batch, out)) = groups.get(row.group as usize) else {
                        return Err(Error::Input(format!(
                            "cost model: a step names group {} of {}",
                            row.group,
                            groups.len()
                        )));
                    };
                    let (agent, i) = (row.agent as usize, row.iteration as usize);
                    if agent >= out.agents() || i >= out.max_iterations {
                        return Err(Error::Input(format!(
                            "cost model: a step names agent {agent} at iteration {i} of a group of \
                             {} agents run for {}",
                            out.agents(),
                            out.max_iterations
                        )));
                    }
                    // A scene's lane points once per (attention) dispatch; its agents are together.
                    let scene = (row.group, batch.scene_of(agent));
                    if last_scene != Some(scene) {
                        last_scene = Some(scene);
                        let s = scene.1;
                        c.lanes_per_dispatch +=
                            batch.lane_offsets[s + 1].saturating_sub(batch.lane_offsets[s]) as u64;
                    }
                    for mode in 0..k {
                        let at = ((agent * out.max_iterations + i) * n + segment) * k + mode;
                        let e = out.edges[at].max(0) as u64;
                        most = most.max(e.div_ceil(TILE_ROWS));
                    }
                }
                c.critical_tiles += most;
            }
        }
        Ok(c)
    }
}
