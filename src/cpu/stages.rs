//! An iteration stage by stage, laid out as the GPU's kernels leave their outputs: the anchors,
//! per segment block the attention output and the updated state, then the trajectories and the
//! head's scores and logits, over the active scenes in the scheduler's order. The GPU backend's
//! `iterate_traced` returns the same stages, so a test names the first kernel whose output
//! differs from its CPU twin instead of only seeing the final trajectories differ.

use super::refine::{Observed, SceneState, iterate_scene_observed, start_scene};
use crate::model::{HIDDEN, Weights};
use crate::scene::SceneBatch;

/// One stage's output over the active scenes.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOutput {
    /// `anchors`, `attend s`, `update s`, `trajectories` or `head`.
    pub stage: String,
    /// `anchors`: `[A, N, K, 5]` (x, y, cos, sin of the heading, radius); `attend s` and
    /// `update s`: `[A, K, H]`; `trajectories`: `[A, K, T, 2]`; `head`: `[A, K]` scores then
    /// `[A, K]` logits.
    pub values: Vec<f32>,
}

/// The stage names of one iteration with `segments` blocks, in the order they run.
pub fn stage_names(segments: usize) -> Vec<String> {
    let mut names = vec!["anchors".to_string()];
    for s in 0..segments {
        names.push(format!("attend {s}"));
        names.push(format!("update {s}"));
    }
    names.extend(["trajectories".to_string(), "head".to_string()]);
    names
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
    /// returns its stages (`stage_names` order).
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
        let mut stages = vec![anchors];
        for (m, x) in attended.into_iter().zip(updated) {
            stages.push(m);
            stages.push(x);
        }
        scores.extend(pi);
        stages.extend([traj, scores]);
        stage_names(n)
            .into_iter()
            .zip(stages)
            .map(|(stage, values)| StageOutput { stage, values })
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
        let names: Vec<&str> = first.iter().map(|s| s.stage.as_str()).collect();
        assert_eq!(names, stage_names(weights.config.segments));
        let (a, k, n) = (2, batch.modes, weights.config.segments);
        let second = trace.iterate(1, &[0, 2]);
        assert_eq!(second[0].values.len(), a * n * k * 5);
        assert_eq!(second[1].values.len(), a * k * HIDDEN);
        assert_eq!(second[2 * n + 1].values.len(), a * k * batch.steps * 2);
        assert_eq!(second[2 * n + 2].values.len(), 2 * a * k);
        assert_eq!(first_difference(&second, &second, 0.0, 0.0), None);
        let mut bent = second.clone();
        bent[4].values[7] += 0.01;
        bent[6].values[0] += 1.0;
        let said = first_difference(&second, &bent, 1e-3, 0.0).expect("a difference");
        assert!(
            said.contains("`update 1`") && said.contains("element 7"),
            "{said}"
        );
    }
}
