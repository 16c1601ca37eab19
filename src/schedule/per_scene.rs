//! The skeleton both CPU backends share (`PerSceneBackend`): what a path prepares once per batch
//! (the fused path's per-scene lane indices), one state per agent, started in parallel, the
//! agents an iteration runs picked from the scheduler's active list (checked ascending and
//! unique, so that no agent is dropped or run twice), and every state written into the output at
//! the end. The paths differ only in how they prepare, start and iterate (`SceneKernel`); the
//! word "scene" in the names below is the scheduler's row, an agent. With joint weights a scene's
//! agents iterate together (`SceneKernel::iterate_agents`), in parallel over scenes. For
//! continuous batching the backend holds several started batches in slots (`Backend::pool_*`)
//! and runs one parallel step over the agents of all of them, each at its own iteration.

use rayon::prelude::*;

use super::{Backend, Iterated, PoolPart};
use crate::error::{Error, Result};
use crate::scene::{RefineOutput, SceneBatch};

/// What a scene's state holds at the end: its current trajectories, scales and logits, and the
/// lane points its anchors retrieved.
pub trait SceneOutput {
    /// `[K, T, 2]` current trajectories, agent frame.
    fn traj(&self) -> &[f32];
    /// `[K, T, 2]` Laplace scales of the last iteration run (NaN before any).
    fn scale(&self) -> &[f32];
    /// `[K]` current mode logits.
    fn pi(&self) -> &[f32];
    /// `[I', N, K]` lane points retrieved per anchor (the scene's rows of `RefineOutput::edges`).
    fn edges(&self) -> &[i32];
}

/// The states of a batch's scenes.
pub struct SceneStates<S> {
    states: Vec<S>,
}

impl<S> Default for SceneStates<S> {
    fn default() -> Self {
        Self { states: Vec::new() }
    }
}

impl<S: SceneOutput + Send> SceneStates<S> {
    /// Starts every scene of `batch` with `start` (in parallel) and returns the initial scores,
    /// `[S, K]` in scene order.
    pub fn start(
        &mut self,
        batch: &SceneBatch,
        start: impl Fn(usize) -> (S, Vec<f32>) + Sync + Send,
    ) -> Vec<f32> {
        let started: Vec<(S, Vec<f32>)> = (0..batch.agents()).into_par_iter().map(start).collect();
        let mut scores = Vec::with_capacity(batch.agents() * batch.modes);
        self.states = started
            .into_iter()
            .map(|(state, q)| {
                scores.extend(q);
                state
            })
            .collect();
        scores
    }

    /// The states of the scenes `active` names, with their indices, in that order. `active`
    /// must be ascending, unique and within the batch: anything else is an error, never a scene
    /// silently skipped.
    pub fn select(&mut self, active: &[u32]) -> Result<Vec<(usize, &mut S)>> {
        let n = self.states.len();
        if let Some(w) = active.windows(2).find(|w| w[1] <= w[0]) {
            return Err(Error::Device(format!(
                "the scheduler's active scenes must be ascending and unique ({} then {})",
                w[0], w[1]
            )));
        }
        if let Some(&last) = active.last().filter(|&&s| s as usize >= n) {
            return Err(Error::Device(format!(
                "the scheduler asked for scene {last} of a batch of {n}"
            )));
        }
        let mut selected = Vec::with_capacity(active.len());
        let mut wanted = active.iter().map(|&s| s as usize).peekable();
        for (s, state) in self.states.iter_mut().enumerate() {
            if wanted.peek() == Some(&s) {
                selected.push((s, state));
                wanted.next();
            }
        }
        Ok(selected)
    }

    /// Runs `step` on the scenes `active` names (checked as `select` checks), in parallel with
    /// one `scratch()` per worker; returns their new scores and logits in `active`'s order.
    pub fn iterate<T>(
        &mut self,
        active: &[u32],
        scratch: impl Fn() -> T + Sync + Send,
        step: impl Fn(&mut T, usize, &mut S) -> Vec<f32> + Sync + Send,
    ) -> Result<Iterated> {
        let results: Vec<(Vec<f32>, Vec<f32>)> = self
            .select(active)?
            .into_par_iter()
            .map_init(&scratch, |scratch, (s, state)| {
                let q = step(scratch, s, state);
                (q, state.pi().to_vec())
            })
            .collect();
        Ok(Iterated::from_scenes(results))
    }

    /// The states `active` names (checked as `select` checks) as jobs of whole units: one agent
    /// each, or with `joint` one scene each (its agents' states in agent order; an active list
    /// holding part of a scene is an error). Each job names its agent, or its scene.
    pub fn jobs(
        &mut self,
        batch: &SceneBatch,
        active: &[u32],
        joint: bool,
    ) -> Result<Vec<(usize, &mut [S])>> {
        if !joint {
            return Ok(self
                .select(active)?
                .into_iter()
                .map(|(a, state)| (a, std::slice::from_mut(state)))
                .collect());
        }
        self.select(active)?;
        let mut scenes = Vec::new();
        let mut at = 0;
        while at < active.len() {
            let scene = batch.scene_of(active[at] as usize);
            let range = batch.agent_range(scene);
            let whole = active[at..]
                .iter()
                .take(range.len())
                .map(|&a| a as usize)
                .eq(range.clone());
            if !whole {
                return Err(Error::Device(format!(
                    "the joint model refines the agents of a scene together, but the scheduler \
                     asked for part of scene {scene} (agents {}..{})",
                    range.start, range.end
                )));
            }
            scenes.push((scene, range.clone()));
            at += range.len();
        }
        let mut rest: &mut [S] = &mut self.states;
        let mut offset = 0;
        let mut jobs = Vec::with_capacity(scenes.len());
        for (scene, range) in scenes {
            let (_, tail) = std::mem::take(&mut rest).split_at_mut(range.start - offset);
            let (agents, tail) = tail.split_at_mut(range.len());
            jobs.push((scene, agents));
            rest = tail;
            offset = range.end;
        }
        Ok(jobs)
    }

    /// Runs `step` on the whole scenes whose agents `active` names (as `jobs` with `joint`), in
    /// parallel over scenes with one `scratch()` per worker; `step` gets the scene and its
    /// agents' states in agent order and returns each agent's scores. Returns the scores and
    /// logits in `active`'s order.
    pub fn iterate_scenes<T>(
        &mut self,
        batch: &SceneBatch,
        active: &[u32],
        scratch: impl Fn() -> T + Sync + Send,
        step: impl Fn(&mut T, usize, &mut [S]) -> Vec<Vec<f32>> + Sync + Send,
    ) -> Result<Iterated> {
        let jobs = self.jobs(batch, active, true)?;
        let results: Vec<Vec<(Vec<f32>, Vec<f32>)>> = jobs
            .into_par_iter()
            .map_init(&scratch, |scratch, (scene, states)| {
                let scores = step(scratch, scene, states);
                with_logits(scores, states)
            })
            .collect();
        Ok(Iterated::from_scenes(
            results.into_iter().flatten().collect(),
        ))
    }

    /// Writes every scene's state into `out` and drops the states.
    pub fn finish(&mut self, batch: &SceneBatch, out: &mut RefineOutput) {
        let (k, per) = (batch.modes, batch.modes * batch.steps * 2);
        let edges = out.edges.len() / batch.agents().max(1);
        for (s, state) in self.states.iter().enumerate() {
            out.traj[s * per..(s + 1) * per].copy_from_slice(state.traj());
            out.scale[s * per..(s + 1) * per].copy_from_slice(state.scale());
            out.pi[s * k..(s + 1) * k].copy_from_slice(state.pi());
            out.edges[s * edges..(s + 1) * edges].copy_from_slice(state.edges());
        }
        self.states.clear();
    }
}

/// Each state's scores beside its current logits.
fn with_logits<S: SceneOutput>(scores: Vec<Vec<f32>>, states: &[S]) -> Vec<(Vec<f32>, Vec<f32>)> {
    scores
        .into_iter()
        .zip(states)
        .map(|(q, state)| (q, state.pi().to_vec()))
        .collect()
}

/// What a CPU path computes for one scene; `PerSceneBackend` runs it over a batch.
pub trait SceneKernel: Send {
    /// One scene's state between iterations.
    type State: SceneOutput + Send;
    /// Per-worker working memory.
    type Scratch;
    /// What the path prepares once per batch and every iteration reads (`()` for nothing).
    type Shared: Send + Sync;

    /// One line naming the path (`Backend::describe`).
    fn describe(&self) -> String;
    /// A fresh working memory for one worker.
    fn scratch(&self) -> Self::Scratch;
    /// Prepares what every agent of `batch` shares (per-scene data such as lane indices).
    fn prepare(&self, batch: &SceneBatch) -> Self::Shared;
    /// docs/model.md step 0 for scene `s`: its state and its K initial scores.
    fn start_scene(
        &self,
        batch: &SceneBatch,
        s: usize,
        max_iterations: usize,
    ) -> (Self::State, Vec<f32>);
    /// Iteration `iteration` for scene `s`: its K new scores.
    fn iterate_scene(
        &self,
        shared: &Self::Shared,
        scratch: &mut Self::Scratch,
        batch: &SceneBatch,
        s: usize,
        state: &mut Self::State,
        iteration: usize,
    ) -> Vec<f32>;
    /// Whether the agents of a scene iterate together (the joint model, docs/joint.md): the
    /// backend then runs whole scenes through `iterate_agents`.
    fn joint(&self) -> bool {
        false
    }
    /// Iteration `iteration` for the agents of (true) scene `scene` together, `states` theirs
    /// in agent order: each agent's K new scores. By default each agent alone.
    fn iterate_agents(
        &self,
        shared: &Self::Shared,
        scratch: &mut Self::Scratch,
        batch: &SceneBatch,
        scene: usize,
        states: &mut [Self::State],
        iteration: usize,
    ) -> Vec<Vec<f32>> {
        batch
            .agent_range(scene)
            .zip(states)
            .map(|(a, state)| self.iterate_scene(shared, scratch, batch, a, state, iteration))
            .collect()
    }
}

/// The `Backend` of a per-scene CPU path: its kernel and the batch's scene states.
pub struct PerSceneBackend<K: SceneKernel> {
    kernel: K,
    /// What `prepare` made for the batch being refined.
    shared: Option<K::Shared>,
    states: SceneStates<K::State>,
    /// The batches started in pool slots (continuous batching).
    pool: Vec<Option<Started<K>>>,
}

/// A batch started in a pool slot: what `prepare` made for it and its states.
struct Started<K: SceneKernel> {
    shared: K::Shared,
    states: SceneStates<K::State>,
}

impl<K: SceneKernel> PerSceneBackend<K> {
    /// A backend running `kernel`, with no batch started.
    pub fn from_kernel(kernel: K) -> Self {
        Self {
            kernel,
            shared: None,
            states: SceneStates::default(),
            pool: Vec::new(),
        }
    }

    /// The kernel this backend runs.
    pub fn kernel(&self) -> &K {
        &self.kernel
    }
}

impl<K: SceneKernel + Sync> Backend for PerSceneBackend<K> {
    fn describe(&self) -> String {
        self.kernel.describe()
    }

    fn joint(&self) -> bool {
        self.kernel.joint()
    }

    fn start(&mut self, batch: &SceneBatch, max_iterations: usize) -> Result<Vec<f32>> {
        let kernel = &self.kernel;
        self.shared = Some(kernel.prepare(batch));
        Ok(self
            .states
            .start(batch, |s| kernel.start_scene(batch, s, max_iterations)))
    }

    fn iterate(
        &mut self,
        batch: &SceneBatch,
        iteration: usize,
        active: &[u32],
    ) -> Result<Iterated> {
        let kernel = &self.kernel;
        let Some(shared) = &self.shared else {
            return Err(Error::Device(
                "an iteration was asked of a backend that was not started".into(),
            ));
        };
        if kernel.joint() {
            return self.states.iterate_scenes(
                batch,
                active,
                || kernel.scratch(),
                |scratch, scene, states| {
                    kernel.iterate_agents(shared, scratch, batch, scene, states, iteration)
                },
            );
        }
        self.states.iterate(
            active,
            || kernel.scratch(),
            |scratch, s, state| kernel.iterate_scene(shared, scratch, batch, s, state, iteration),
        )
    }

    fn finish(&mut self, batch: &SceneBatch, out: &mut RefineOutput) -> Result<()> {
        self.states.finish(batch, out);
        self.shared = None;
        Ok(())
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
        if self.pool.len() <= slot {
            self.pool.resize_with(slot + 1, || None);
        }
        if self.pool[slot].is_some() {
            return Err(Error::Device(format!(
                "pool slot {slot} already holds a started batch"
            )));
        }
        let kernel = &self.kernel;
        let shared = kernel.prepare(batch);
        let mut states = SceneStates::default();
        let scores = states.start(batch, |s| kernel.start_scene(batch, s, max_iterations));
        self.pool[slot] = Some(Started { shared, states });
        Ok(Some(scores))
    }

    fn pool_reset(&mut self) {
        self.pool.clear();
    }

    fn pool_iterate(&mut self, parts: &[PoolPart]) -> Result<Iterated> {
        let kernel = &self.kernel;
        let joint = kernel.joint();
        let mut slots: Vec<Option<&mut Started<K>>> =
            self.pool.iter_mut().map(Option::as_mut).collect();
        let mut jobs = Vec::new();
        for part in parts {
            let Some(Started { shared, states }) = slots.get_mut(part.slot).and_then(Option::take)
            else {
                return Err(Error::Device(format!(
                    "a pooled step names slot {}, which holds no started batch or is named twice",
                    part.slot
                )));
            };
            let shared: &K::Shared = shared;
            for (unit, states) in states.jobs(part.batch, part.active, joint)? {
                jobs.push((part, shared, unit, states));
            }
        }
        let results: Vec<Vec<(Vec<f32>, Vec<f32>)>> = jobs
            .into_par_iter()
            .map_init(
                || kernel.scratch(),
                |scratch, (part, shared, unit, states)| {
                    let (batch, i) = (part.batch, part.iteration);
                    let scores = if joint {
                        kernel.iterate_agents(shared, scratch, batch, unit, states, i)
                    } else {
                        vec![kernel.iterate_scene(shared, scratch, batch, unit, &mut states[0], i)]
                    };
                    with_logits(scores, states)
                },
            )
            .collect();
        Ok(Iterated::from_scenes(
            results.into_iter().flatten().collect(),
        ))
    }

    fn pool_finish(
        &mut self,
        slot: usize,
        batch: &SceneBatch,
        out: &mut RefineOutput,
    ) -> Result<()> {
        let Some(mut started) = self.pool.get_mut(slot).and_then(Option::take) else {
            return Err(Error::Device(format!(
                "pool slot {slot} holds no started batch to finish"
            )));
        };
        started.states.finish(batch, out);
        Ok(())
    }
}

/// Implements `SceneOutput` for a state type with public `traj`, `scale`, `pi` and `edges`.
macro_rules! scene_output {
    ($state:ty) => {
        impl $crate::schedule::SceneOutput for $state {
            fn traj(&self) -> &[f32] {
                &self.traj
            }
            fn scale(&self) -> &[f32] {
                &self.scale
            }
            fn pi(&self) -> &[f32] {
                &self.pi
            }
            fn edges(&self) -> &[i32] {
                &self.edges
            }
        }
    };
}
pub(crate) use scene_output;

#[cfg(test)]
mod tests {
    use super::*;

    struct S(u32);
    impl SceneOutput for S {
        fn traj(&self) -> &[f32] {
            &[]
        }
        fn scale(&self) -> &[f32] {
            &[]
        }
        fn pi(&self) -> &[f32] {
            &[]
        }
        fn edges(&self) -> &[i32] {
            &[]
        }
    }

    #[test]
    fn the_active_list_must_be_ascending_unique_and_in_range() {
        let mut states = SceneStates {
            states: (0..5).map(S).collect(),
        };
        let picked: Vec<u32> = states
            .select(&[0, 2, 4])
            .unwrap()
            .iter()
            .map(|(_, s)| s.0)
            .collect();
        assert_eq!(picked, [0, 2, 4]);
        assert!(states.select(&[]).unwrap().is_empty());
        for bad in [&[2, 1][..], &[1, 1], &[0, 5]] {
            let e = states.select(bad).err().expect("refused");
            assert!(e.to_string().contains("scene"), "{e}");
        }
    }
}
