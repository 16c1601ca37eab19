//! The interface between the scheduler and a compute path. A backend keeps each scene's state
//! between calls; the scheduler decides which scenes run each iteration from the scores (and
//! the logits, for the reductions that weigh modes by probability) that each call returns.
//! A backend that pools (`Backend::pools`) also holds several started batches at once, in
//! numbered slots, and runs one step over the running agents of several of them, each batch at
//! its own iteration (continuous batching, `schedule::pool`, docs/scheduling.md).

use crate::error::Result;
use crate::scene::{RefineOutput, SceneBatch};

/// What one iteration returns for the scenes it ran, each `[A, K]` in the order of `active`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Iterated {
    /// The new quality scores.
    pub scores: Vec<f32>,
    /// The new mode logits `pi`.
    pub pi: Vec<f32>,
}

impl Iterated {
    /// Per-scene (scores, logits) pairs, concatenated in order.
    pub fn from_scenes(scenes: Vec<(Vec<f32>, Vec<f32>)>) -> Self {
        let mut out = Self::default();
        for (q, pi) in scenes {
            out.scores.extend(q);
            out.pi.extend(pi);
        }
        out
    }
}

/// One started batch's share of a pooled step: the agents `active` (ascending, indices into
/// `batch`) of the batch in `slot` run iteration `iteration`.
#[derive(Debug, Clone, Copy)]
pub struct PoolPart<'a> {
    /// The slot the batch was started in (`Backend::pool_start`).
    pub slot: usize,
    /// The started batch.
    pub batch: &'a SceneBatch,
    /// The iteration its agents run (0-based): the radius and position embedding they use.
    pub iteration: usize,
    /// Its agents that run, ascending.
    pub active: &'a [u32],
}

/// `Send`, so that an engine can move to, and be shared (behind a lock) between, threads.
pub trait Backend: Send {
    /// One line naming the device and adapter that computes.
    fn describe(&self) -> String;

    /// Whether this backend refines the agents of a scene together (joint weights,
    /// docs/joint.md): the scheduler then decides per scene and runs whole scenes.
    fn joint(&self) -> bool {
        false
    }

    /// The most scenes this backend takes in one batch; larger inputs are run in chunks.
    fn max_batch_scenes(&self, _batch: &SceneBatch) -> usize {
        usize::MAX
    }

    /// Prepares every scene of `batch` for up to `max_iterations` iterations and returns the
    /// initial quality scores, `[S, K]`.
    fn start(&mut self, batch: &SceneBatch, max_iterations: usize) -> Result<Vec<f32>>;

    /// Runs iteration `iteration` (0-based) on the scenes listed in `active` (indices into the
    /// batch, ascending) and returns their new scores and logits, `[active.len(), K]` each.
    fn iterate(&mut self, batch: &SceneBatch, iteration: usize, active: &[u32])
    -> Result<Iterated>;

    /// Writes the current `traj`, `scale`, `pi` and `edges` of every scene into `out`.
    fn finish(&mut self, batch: &SceneBatch, out: &mut RefineOutput) -> Result<()>;

    /// Whether this backend holds several started batches at once (the `pool_*` methods).
    fn pools(&self) -> bool {
        false
    }

    /// Starts `batch` in the free slot `slot` beside the batches already started, as `start`
    /// does, and returns its initial scores `[A, K]`; `None` when it does not fit beside them
    /// now (a backend holding no batch takes any batch `max_batch_scenes` allows).
    fn pool_start(
        &mut self,
        _slot: usize,
        _batch: &SceneBatch,
        _max_iterations: usize,
    ) -> Result<Option<Vec<f32>>> {
        Err(no_pool(&self.describe()))
    }

    /// Drops every batch started in a slot (a pooled run begins and ends with it, so that a
    /// failed run leaves nothing behind).
    fn pool_reset(&mut self) {}

    /// Runs every part in one step and returns the scores and logits of their agents, part
    /// after part, each in its `active` order.
    fn pool_iterate(&mut self, _parts: &[PoolPart]) -> Result<Iterated> {
        Err(no_pool(&self.describe()))
    }

    /// Writes the batch in `slot` into `out` as `finish` does, and frees the slot.
    fn pool_finish(
        &mut self,
        _slot: usize,
        _batch: &SceneBatch,
        _out: &mut RefineOutput,
    ) -> Result<()> {
        Err(no_pool(&self.describe()))
    }
}

fn no_pool(backend: &str) -> crate::error::Error {
    crate::error::Error::Device(format!(
        "{backend} runs one batch at a time (no continuous batching)"
    ))
}
