//! The interface between the scheduler and a compute path. A backend keeps each scene's state
//! between calls; the scheduler decides which scenes run each iteration.

use crate::error::Result;
use crate::scene::{RefineOutput, SceneBatch};

pub trait Backend {
    /// One line naming the device and adapter that computes.
    fn describe(&self) -> String;

    /// The most scenes this backend takes in one batch; larger inputs are run in chunks.
    fn max_batch_scenes(&self, _batch: &SceneBatch) -> usize {
        usize::MAX
    }

    /// Prepares every scene of `batch` for up to `max_iterations` iterations and returns the
    /// initial quality scores, `[S, K]`.
    fn start(&mut self, batch: &SceneBatch, max_iterations: usize) -> Result<Vec<f32>>;

    /// Runs iteration `iteration` (0-based) on the scenes listed in `active` (indices into the
    /// batch, ascending) and returns their new scores, `[active.len(), K]`.
    fn iterate(&mut self, batch: &SceneBatch, iteration: usize, active: &[u32])
    -> Result<Vec<f32>>;

    /// Writes the current `traj`, `scale`, `pi` and `edges` of every scene into `out`.
    fn finish(&mut self, batch: &SceneBatch, out: &mut RefineOutput) -> Result<()>;
}
