//! `Backend` for the fused CPU path: its per-agent steps as a `SceneKernel` (blocked weights, the
//! instruction set chosen at run time, one lane index per scene built once per batch), run by
//! the shared per-scene skeleton in parallel over agents with one scratch arena per worker (with
//! joint weights, over scenes, a scene's agents together).

use std::sync::Arc;

use rayon::prelude::*;

use super::anchor::Scratch;
use super::isa::{Isa, iterate_joint_scene, iterate_scene, start_scene};
use super::scene::FusedState;
use super::weights::FusedWeights;
use crate::geometry::LaneIndex;
use crate::model::Weights;
use crate::scene::SceneBatch;
use crate::schedule::{PerSceneBackend, SceneKernel};

/// The fused path's per-scene steps.
pub struct Fused {
    weights: Arc<Weights>,
    fused: FusedWeights,
    isa: Isa,
}

/// The fused path as a `Backend`.
pub type FusedCpuBackend = PerSceneBackend<Fused>;

crate::schedule::scene_output!(FusedState);

impl FusedCpuBackend {
    pub fn new(weights: Arc<Weights>) -> Self {
        Self::with_isa(weights, Isa::detect())
    }

    /// Forces an instruction set (tests compare them); falls back to `Isa::detect()` when the
    /// processor lacks the one asked for.
    pub fn with_isa(weights: Arc<Weights>, isa: Isa) -> Self {
        let detected = Isa::detect();
        let usable = match (isa, detected) {
            (Isa::Portable, _) => Isa::Portable,
            (Isa::Avx2, Isa::Avx512 | Isa::Avx2) => Isa::Avx2,
            (Isa::Avx512, Isa::Avx512) => Isa::Avx512,
            _ => detected,
        };
        PerSceneBackend::from_kernel(Fused {
            fused: FusedWeights::new(&weights),
            weights,
            isa: usable,
        })
    }

    pub fn isa(&self) -> Isa {
        self.kernel().isa
    }
}

impl SceneKernel for Fused {
    type State = FusedState;
    type Scratch = Scratch;
    /// One lane index per scene of the batch.
    type Shared = Vec<LaneIndex>;

    fn describe(&self) -> String {
        format!(
            "cpu fused ({}, {} threads)",
            self.isa.name(),
            rayon::current_num_threads()
        )
    }

    fn scratch(&self) -> Scratch {
        Scratch::new()
    }

    fn prepare(&self, batch: &SceneBatch) -> Vec<LaneIndex> {
        let cell = self.weights.config.r_hi;
        (0..batch.scenes())
            .into_par_iter()
            .map(|s| LaneIndex::new(&batch.lanes.positions[batch.lane_range(s)], cell))
            .collect()
    }

    fn start_scene(
        &self,
        batch: &SceneBatch,
        s: usize,
        max_iterations: usize,
    ) -> (FusedState, Vec<f32>) {
        let config = &self.weights.config;
        start_scene(self.isa, &self.fused, config, batch, s, max_iterations)
    }

    fn iterate_scene(
        &self,
        indices: &Vec<LaneIndex>,
        scratch: &mut Scratch,
        batch: &SceneBatch,
        s: usize,
        state: &mut FusedState,
        iteration: usize,
    ) -> Vec<f32> {
        let config = &self.weights.config;
        iterate_scene(
            self.isa,
            &self.fused,
            config,
            batch,
            &indices[batch.scene_of(s)],
            s,
            state,
            iteration,
            scratch,
        )
    }

    fn joint(&self) -> bool {
        self.weights.is_joint()
    }

    fn iterate_agents(
        &self,
        indices: &Vec<LaneIndex>,
        scratch: &mut Scratch,
        batch: &SceneBatch,
        scene: usize,
        states: &mut [FusedState],
        iteration: usize,
    ) -> Vec<Vec<f32>> {
        let config = &self.weights.config;
        iterate_joint_scene(
            self.isa,
            &self.fused,
            config,
            batch,
            &indices[scene],
            scene,
            states,
            iteration,
            scratch,
        )
    }
}
