//! The interface between the scheduler and a compute path. A backend keeps each scene's state
//! between calls; the scheduler decides which scenes run each iteration from the scores (and
//! the logits, for the reductions that weigh modes by probability) that each call returns.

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
}
