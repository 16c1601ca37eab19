//! An iteration stage by stage, laid out as the GPU's kernels leave their outputs: the anchors,
//! per segment block the attention output and the updated state, then the trajectories and the
//! head's scores and logits, over the active scenes in the scheduler's order. The GPU backend's
//! `iterate_traced` returns the same stages, so a test names the first kernel whose output
//! differs from its CPU twin instead of only seeing the final trajectories differ.

use std::fmt;

use super::refine::{Observed, SceneState, iterate_scene_observed, start_scene};
use crate::model::{HIDDEN, Weights};
use crate::scene::SceneBatch;

/// One step of an iteration, as every path runs them: the order (`Stage::iteration`) is the
/// one the GPU dispatches its kernels in (`gpu::ops`) and the trace lays its outputs out in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// The anchors and radii of every (segment, mode): `[A, N, K, 5]` (x, y, cos, sin of the
    /// heading, radius).
    Anchors,
    /// Segment block s's retrieval and attention output `m`: `[A, K, H]`.
    Attend(usize),
    /// Segment block s's updated state `x`: `[A, K, H]`.
    Update(usize),
    /// The trajectories after the last block: `[A, K, T, 2]` (no kernel of its own).
    Trajectories,
    /// The head's scores then logits: `[A, K]` each.
    Head,
}

impl Stage {
    /// The stages of one iteration with `segments` blocks, in the order they run.
    pub fn iteration(segments: usize) -> impl Iterator<Item = Stage> {
        std::iter::once(Stage::Anchors)
            .chain((0..segments).flat_map(|s| [Stage::Attend(s), Stage::Update(s)]))
            .chain([Stage::Trajectories, Stage::Head])
    }

    /// The label of the GPU kernel that computes it (`gpu::ops`, `gpu_cost`); `None` for the
    /// trajectories, which the updates leave in place.
    pub fn kernel(self) -> Option<&'static str> {
        match self {
            Stage::Anchors => Some("anchors"),
            Stage::Attend(_) => Some("attend"),
            Stage::Update(_) => Some("update"),
            Stage::Trajectories => None,
            Stage::Head => Some("head"),
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Stage::Anchors => f.write_str("anchors"),
            Stage::Attend(s) => write!(f, "attend {s}"),
            Stage::Update(s) => write!(f, "update {s}"),
            Stage::Trajectories => f.write_str("trajectories"),
            Stage::Head => f.write_str("head"),
        }
    }
}

/// One stage's output over the active scenes (laid out as `Stage` describes).
#[derive(Debug, Clone, PartialEq)]
pub struct StageOutput {
    pub stage: Stage,
    pub values: Vec<f32>,
}

/// The reference path's states of a batch, iterated stage by stage.
pub struct CpuTrace<'a> {
    weights: &'a Weights,
    batch: &'a SceneBatch,
    states: Vec<SceneState>,
}

impl<'a> CpuTrace<'a> {
    /// Starts every scene (docs/model.md step 0); also returns the initial scores `[S, K]`.
    pub fn start(
        weights: &'a Weights,
        batch: &'a SceneBatch,
        max_iterations: usize,
    ) -> (Self, Vec<f32>) {
        let mut scores = Vec::new();
        let states = (0..batch.agents())
            .map(|s| {
                let (state, q) = start_scene(weights, batch, s, max_iterations);
                scores.extend(q);
                state
            })
            .collect();
        (
            Self {
                weights,
                batch,
                states,
            },
            scores,
        )
    }

    /// Runs iteration `iteration` on the scenes `active` (ascending, within the batch) and
    /// returns its stages (`Stage::iteration` order).
    pub fn iterate(&mut self, iteration: usize, active: &[u32]) -> Vec<StageOutput> {
        let config = &self.weights.config;
        let (k, t, n) = (self.batch.modes, self.batch.steps, config.segments);
        let a = active.len();
        let mut anchors = vec![0.0f32; a * n * k * 5];
        let mut attended = vec![vec![0.0f32; a * k * HIDDEN]; n];
        let mut updated = vec![vec![0.0f32; a * k * HIDDEN]; n];
        let mut traj = Vec::with_capacity(a * k * t * 2);
        let (mut scores, mut pi) = (Vec::new(), Vec::new());
        for (slot, &scene) in active.iter().enumerate() {
            let Some(state) = self.states.get_mut(scene as usize) else {
                continue;
            };
            let mut observe = |o: Observed| match o {
                Observed::Anchor {
                    segment,
                    mode,
                    anchor,
                    radius,
                } => {
                    let at = ((slot * n + segment) * k + mode) * 5;
                    let (sin, cos) = anchor.heading.sin_cos();
                    anchors[at..at + 5].copy_from_slice(&[
                        anchor.position[0],
                        anchor.position[1],
                        cos,
                        sin,
                        radius,
                    ]);
                }
                Observed::Attended { segment, mode, m } => {
                    let at = (slot * k + mode) * HIDDEN;
                    for (o, v) in attended[segment][at..at + HIDDEN].iter_mut().zip(m) {
                        *o = *v as f32;
                    }
                }
                Observed::Updated { segment, mode, x } => {
                    let at = (slot * k + mode) * HIDDEN;
                    for (o, v) in updated[segment][at..at + HIDDEN].iter_mut().zip(x) {
                        *o = *v as f32;
                    }
                }
            };
            let q = iterate_scene_observed(
                self.weights,
                self.batch,
                scene as usize,
                state,
                iteration,
                &mut observe,
            );
            traj.extend_from_slice(&state.traj);
            scores.extend(q);
            pi.extend_from_slice(&state.pi);
        }
        scores.extend(pi);
        let (mut anchors, mut traj, mut scores) = (Some(anchors), Some(traj), Some(scores));
        Stage::iteration(n)
            .map(|stage| {
                let values = match stage {
                    Stage::Anchors => anchors.take(),
                    Stage::Attend(s) => Some(std::mem::take(&mut attended[s])),
                    Stage::Update(s) => Some(std::mem::take(&mut updated[s])),
                    Stage::Trajectories => traj.take(),
                    Stage::Head => scores.take(),
                };
                StageOutput {
                    stage,
                    values: values.unwrap_or_default(),
                }
            })
            .collect()
    }
}

/// The first stage (in run order) where `got` differs from `want` beyond
/// `atol + rtol * |want|`, or has another shape or name: the stage, the element and both
/// values. `None` when every stage agrees.
pub fn first_difference(
    want: &[StageOutput],
    got: &[StageOutput],
    atol: f32,
    rtol: f32,
) -> Option<String> {
    if want.len() != got.len() {
        return Some(format!("{} stages, expected {}", got.len(), want.len()));
    }
    for (w, g) in want.iter().zip(got) {
        if w.stage != g.stage || w.values.len() != g.values.len() {
            return Some(format!(
                "stage `{}` ({} values) where `{}` ({} values) was expected",
                g.stage,
                g.values.len(),
                w.stage,
                w.values.len()
            ));
        }
        let bad = w
            .values
            .iter()
            .zip(&g.values)
            .position(|(a, b)| !((a - b).abs() <= atol + rtol * a.abs()));
        if let Some(i) = bad {
            return Some(format!(
                "the `{}` kernel is the first to differ: element {i} is {} where the CPU twin has {}",
                w.stage, g.values[i], w.values[i]
            ));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::backbone::Backbone;
    use crate::data::synth::set::scene_batch;
    use crate::data::synth::{SynthConfig, generate_scenes};

    #[test]
    fn stages_come_in_run_order_and_a_difference_is_named_by_its_kernel() {
        let config = SynthConfig::ARGO1;
        let weights = Weights::initialised(config.model_config(), 3);
        let batch = scene_batch(config, &generate_scenes(config, 3, 11), Backbone::Lanes);
        let (mut trace, scores) = CpuTrace::start(&weights, &batch, 2);
        assert_eq!(scores.len(), 3 * batch.modes);
        let first = trace.iterate(0, &[0, 1, 2]);
        let stages: Vec<Stage> = first.iter().map(|s| s.stage).collect();
        let n = weights.config.segments;
        assert_eq!(stages, Stage::iteration(n).collect::<Vec<_>>());
        let names: Vec<String> = stages.iter().map(ToString::to_string).collect();
        assert_eq!(names[..3], ["anchors", "attend 0", "update 0"]);
        assert_eq!(names[names.len() - 2..], ["trajectories", "head"]);
        let (a, k) = (2, batch.modes);
        let second = trace.iterate(1, &[0, 2]);
        let len = |stage: Stage| {
            let output = second.iter().find(|o| o.stage == stage).expect("stage");
            output.values.len()
        };
        assert_eq!(len(Stage::Anchors), a * n * k * 5);
        assert_eq!(len(Stage::Attend(n - 1)), a * k * HIDDEN);
        assert_eq!(len(Stage::Trajectories), a * k * batch.steps * 2);
        assert_eq!(len(Stage::Head), 2 * a * k);
        assert_eq!(first_difference(&second, &second, 0.0, 0.0), None);
        let mut bent = second.clone();
        let mut bend = |stage: Stage, at: usize, by: f32| {
            let output = bent.iter_mut().find(|o| o.stage == stage).expect("stage");
            output.values[at] += by;
        };
        bend(Stage::Update(1), 7, 0.01);
        bend(Stage::Head, 0, 1.0);
        let said = first_difference(&second, &bent, 1e-3, 0.0).expect("a difference");
        assert!(
            said.contains("`update 1`") && said.contains("element 7"),
            "{said}"
        );
    }
}
