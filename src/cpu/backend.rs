//! `Backend` for the reference path: its per-scene steps as a `SceneKernel`, run by the shared
//! per-scene skeleton in parallel over scenes (with joint weights, a scene's agents together).

use std::sync::Arc;

use super::joint::iterate_joint_scene;
use super::refine::{SceneState, iterate_scene, start_scene};
use crate::model::Weights;
use crate::scene::SceneBatch;
use crate::schedule::{PerSceneBackend, SceneKernel};

/// The reference path's per-scene steps.
pub struct Reference {
    weights: Arc<Weights>,
}

/// The reference path as a `Backend`.
pub type CpuBackend = PerSceneBackend<Reference>;

crate::schedule::scene_output!(SceneState);

impl CpuBackend {
    pub fn new(weights: Arc<Weights>) -> Self {
        PerSceneBackend::from_kernel(Reference { weights })
    }
}

impl SceneKernel for Reference {
    type State = SceneState;
    type Scratch = ();
    /// The reference retrieves by the linear scan, the definition: nothing to prepare.
    type Shared = ();

    fn describe(&self) -> String {
        format!("cpu reference ({} threads)", rayon::current_num_threads())
    }

    fn scratch(&self) {}

    fn prepare(&self, _batch: &SceneBatch) {}

    fn start_scene(
        &self,
        batch: &SceneBatch,
        s: usize,
        max_iterations: usize,
    ) -> (SceneState, Vec<f32>) {
        start_scene(&self.weights, batch, s, max_iterations)
    }

    fn iterate_scene(
        &self,
        (): &(),
        (): &mut (),
        batch: &SceneBatch,
        s: usize,
        state: &mut SceneState,
        iteration: usize,
    ) -> Vec<f32> {
        iterate_scene(&self.weights, batch, s, state, iteration)
    }

    fn joint(&self) -> bool {
        self.weights.is_joint()
    }

    fn iterate_agents(
        &self,
        (): &(),
        (): &mut (),
        batch: &SceneBatch,
        scene: usize,
        states: &mut [SceneState],
        iteration: usize,
    ) -> Vec<Vec<f32>> {
        iterate_joint_scene(&self.weights, batch, scene, states, iteration)
    }
}
