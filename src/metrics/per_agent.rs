//! Motion-forecasting accuracy: minADE, minFDE, miss rate and brier-minFDE over K modes, with
//! the best mode chosen by endpoint error as the Argoverse 2 API chooses it; and smoothness, the
//! mean second difference of the trajectories (of every mode, and of the ground truth).
//!
//! Per scene, only the steps `gt_valid` marks are used (all steps when it is absent); the endpoint
//! is the last valid step; a scene with no valid step is not counted. Mode probabilities are
//! `softmax(pi)` of the logits given, else the batch's `prob`, else uniform.

use crate::error::{Error, Result};
use crate::scene::SceneBatch;

/// A trajectory misses when its endpoint error exceeds this (metres).
pub const MISS_THRESHOLD: f32 = 2.0;

/// Averages over the evaluated scenes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Metrics {
    /// Scenes with at least one valid ground-truth step.
    pub scenes: usize,
    /// minADE: mean over the valid steps of the best mode's error (metres).
    pub min_ade: f64,
    /// minFDE: the best mode's error at the last valid step (metres).
    pub min_fde: f64,
    /// The share of scenes whose minFDE exceeds `MISS_THRESHOLD`.
    pub miss_rate: f64,
    /// brier-minFDE: minFDE + (1 - p_best)^2.
    pub brier_min_fde: f64,
    /// Mean `|p[t+1] - 2 p[t] + p[t-1]|` (metres) over the evaluated scenes, every mode and steps
    /// t = 0..T-2, with `p[-1] = (0, 0)`, the agent now (see `smoothness`).
    pub smoothness: f64,
}

/// One scene's errors for its best mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneErrors {
    /// The mode of the lowest endpoint error.
    pub best_mode: usize,
    /// Its mean error over the valid steps (metres, agent frame).
    pub ade: f32,
    /// Its error at the last valid step (metres).
    pub fde: f32,
    /// Probability of the best mode.
    pub probability: f32,
}

/// Best-mode errors of scene `s` for trajectories `traj` `[K, T, 2]`; None without valid steps.
pub fn scene_errors(
    batch: &SceneBatch,
    s: usize,
    traj: &[f32],
    probabilities: &[f32],
) -> Option<SceneErrors> {
    let (k, t) = (batch.modes, batch.steps);
    let gt = &batch.gt.as_ref()?[s * t * 2..(s + 1) * t * 2];
    let valid = |step: usize| batch.gt_valid.as_ref().is_none_or(|v| v[s * t + step] == 1);
    let steps: Vec<usize> = (0..t).filter(|&i| valid(i)).collect();
    let last = *steps.last()?;
    let error = |mode: usize, step: usize| {
        let p = &traj[(mode * t + step) * 2..][..2];
        let (dx, dy) = (p[0] - gt[step * 2], p[1] - gt[step * 2 + 1]);
        (dx * dx + dy * dy).sqrt()
    };
    let best_mode = (0..k).min_by(|&a, &b| error(a, last).total_cmp(&error(b, last)))?;
    let ade = steps.iter().map(|&i| error(best_mode, i)).sum::<f32>() / steps.len() as f32;
    Some(SceneErrors {
        best_mode,
        ade,
        fde: error(best_mode, last),
        probability: probabilities[best_mode],
    })
}

/// |p[t+1] - 2 p[t] + p[t-1]| at step t of a trajectory `[T, 2]` (p[-1] = (0, 0), the agent's
/// present position in the agent frame).
fn second_difference(traj: &[f32], t: usize) -> f64 {
    let at = |i: usize| [f64::from(traj[2 * i]), f64::from(traj[2 * i + 1])];
    let before = if t == 0 { [0.0, 0.0] } else { at(t - 1) };
    let (now, after) = (at(t), at(t + 1));
    let (dx, dy) = (
        after[0] - 2.0 * now[0] + before[0],
        after[1] - 2.0 * now[1] + before[1],
    );
    (dx * dx + dy * dy).sqrt()
}

/// Smoothness of one trajectory `[T, 2]`: its mean second difference over steps t = 0..T-2
/// (p[-1] = (0, 0)); 0 for T < 2.
pub fn smoothness(traj: &[f32]) -> f64 {
    let t = traj.len() / 2;
    if t < 2 {
        return 0.0;
    }
    (0..t - 1).map(|i| second_difference(traj, i)).sum::<f64>() / (t - 1) as f64
}

/// Smoothness of the ground truth: per scene the mean second difference over the steps t whose
/// triple (t - 1, t, t + 1) is valid (step -1, the agent now, always is), then the mean over the
/// scenes with such a triple. None without ground truth or without any valid triple.
pub fn truth_smoothness(batch: &SceneBatch) -> Option<f64> {
    let mut sum = MetricsSum::default();
    sum.add_truth(batch);
    sum.truth_smoothness()
}

/// `softmax` of logits (a row of K).
pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let total: f32 = exp.iter().sum();
    exp.iter().map(|e| e / total).collect()
}

/// Mode probabilities `[S, K]` for trajectories with logits `pi`, or for the batch's own proposals.
pub fn probabilities(batch: &SceneBatch, pi: Option<&[f32]>) -> Vec<f32> {
    let k = batch.modes;
    match (pi, &batch.prob) {
        (Some(pi), _) => pi.chunks_exact(k).flat_map(softmax).collect(),
        (None, Some(prob)) => prob
            .chunks_exact(k)
            .flat_map(|p| {
                let total: f32 = p.iter().sum();
                p.iter().map(move |v| {
                    if total > 0.0 {
                        v / total
                    } else {
                        1.0 / k as f32
                    }
                })
            })
            .collect(),
        (None, None) => vec![1.0 / k as f32; batch.agents() * k],
    }
}

/// Metrics of `traj` `[S, K, T, 2]` against the batch's ground truth; `pi` `[S, K]` gives the
/// mode logits (None: the backbone's own probabilities).
pub fn evaluate(batch: &SceneBatch, traj: &[f32], pi: Option<&[f32]>) -> Result<Metrics> {
    let mut sum = MetricsSum::default();
    sum.add(batch, traj, pi)?;
    Ok(sum.metrics())
}

/// Metrics summed chunk by chunk: adding the chunks of a batch in order gives exactly (to the
/// bit) what one `evaluate` / `truth_smoothness` over the whole batch gives.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MetricsSum {
    sums: Metrics,
    truth_total: f64,
    truth_scenes: usize,
}

impl MetricsSum {
    /// Adds the scenes of `batch` with predictions `traj` and logits `pi` (as `evaluate`).
    pub fn add(&mut self, batch: &SceneBatch, traj: &[f32], pi: Option<&[f32]>) -> Result<()> {
        if batch.gt.is_none() {
            return Err(Error::Input(
                "the scene batch has no ground truth (`gt`), so there is nothing to score".into(),
            ));
        }
        let per = batch.modes * batch.steps * 2;
        if traj.len() != batch.agents() * per
            || pi.is_some_and(|p| p.len() != batch.agents() * batch.modes)
        {
            return Err(Error::Input(
                "predictions and scene batch disagree in S, K or T".into(),
            ));
        }
        let prob = probabilities(batch, pi);
        let m = &mut self.sums;
        for s in 0..batch.agents() {
            let Some(e) = scene_errors(
                batch,
                s,
                &traj[s * per..(s + 1) * per],
                &prob[s * batch.modes..],
            ) else {
                continue;
            };
            m.scenes += 1;
            m.min_ade += f64::from(e.ade);
            m.min_fde += f64::from(e.fde);
            m.miss_rate += f64::from(u8::from(e.fde > MISS_THRESHOLD));
            m.brier_min_fde += f64::from(e.fde) + f64::from((1.0 - e.probability).powi(2));
            let modes = traj[s * per..(s + 1) * per].chunks_exact(batch.steps * 2);
            m.smoothness += modes.map(smoothness).sum::<f64>() / batch.modes.max(1) as f64;
        }
        Ok(())
    }

    /// Adds the ground truth's smoothness of the scenes of `batch` (as `truth_smoothness`).
    pub fn add_truth(&mut self, batch: &SceneBatch) {
        let t = batch.steps;
        let Some(gt) = batch.gt.as_ref() else {
            return;
        };
        for s in 0..batch.agents() {
            let valid = |i: usize| batch.gt_valid.as_ref().is_none_or(|v| v[s * t + i] == 1);
            let traj = &gt[s * t * 2..(s + 1) * t * 2];
            let terms: Vec<f64> = (0..t.saturating_sub(1))
                .filter(|&i| (i == 0 || valid(i - 1)) && valid(i) && valid(i + 1))
                .map(|i| second_difference(traj, i))
                .collect();
            if !terms.is_empty() {
                self.truth_total += terms.iter().sum::<f64>() / terms.len() as f64;
                self.truth_scenes += 1;
            }
        }
    }

    /// The averages over every scene added.
    pub fn metrics(&self) -> Metrics {
        let mut m = self.sums;
        if m.scenes > 0 {
            let n = m.scenes as f64;
            m.min_ade /= n;
            m.min_fde /= n;
            m.miss_rate /= n;
            m.brier_min_fde /= n;
            m.smoothness /= n;
        }
        m
    }

    /// The ground truth's smoothness over every scene added; None as `truth_smoothness`.
    pub fn truth_smoothness(&self) -> Option<f64> {
        (self.truth_scenes > 0).then(|| self.truth_total / self.truth_scenes as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch() -> SceneBatch {
        let mut b = SceneBatch::empty(2, 2, 1);
        b.agent_heading = vec![0.0];
        b.agent_origin = vec![[0.0, 0.0]];
        b.embed = vec![0.0; 2];
        b.lane_offsets = vec![0, 0];
        b.traj = vec![1.0, 0.0, 2.0, 0.0, /* mode 1 */ 1.0, 1.0, 2.0, 3.0];
        b.gt = Some(vec![1.0, 0.0, 2.0, 1.0]);
        b
    }

    #[test]
    fn best_mode_by_endpoint_then_ade_of_that_mode() {
        let b = batch();
        let m = evaluate(&b, &b.traj, None).unwrap();
        // mode 0 endpoint error 1, mode 1 endpoint error 2 -> mode 0; ADE (0 + 1) / 2.
        assert_eq!(m.scenes, 1);
        assert!((m.min_fde - 1.0).abs() < 1e-9 && (m.min_ade - 0.5).abs() < 1e-9);
        assert_eq!(m.miss_rate, 0.0);
        assert!((m.brier_min_fde - 1.25).abs() < 1e-6, "uniform p = 0.5");
    }

    #[test]
    fn validity_mask_moves_the_endpoint() {
        let mut b = batch();
        b.gt_valid = Some(vec![1, 0]);
        let m = evaluate(&b, &b.traj, Some(&[10.0, 0.0])).unwrap();
        assert!(
            m.min_fde.abs() < 1e-9,
            "endpoint is step 0, where mode 0 is exact"
        );
        assert!(m.brier_min_fde < 1e-6, "p_best ~ 1");
        b.gt_valid = Some(vec![0, 0]);
        assert_eq!(evaluate(&b, &b.traj, None).unwrap().scenes, 0);
    }

    #[test]
    fn smoothness_is_the_mean_second_difference_from_the_agent_now() {
        // p[-1] = (0, 0), p = (1, 0), (2, 0), (4, 0): second differences 0, 1.
        assert!((smoothness(&[1.0, 0.0, 2.0, 0.0, 4.0, 0.0]) - 0.5).abs() < 1e-12);
        // A straight line at constant speed from the agent is perfectly smooth.
        assert_eq!(smoothness(&[1.0, 1.0, 2.0, 2.0, 3.0, 3.0]), 0.0);
        // Starting 3-4-5 away from the agent: |p1 - 2 p0| at t = 0.
        assert!((smoothness(&[3.0, 4.0, 6.0, 8.0]) - 0.0).abs() < 1e-12);
        assert!((smoothness(&[3.0, 4.0, 3.0, 4.0]) - 5.0).abs() < 1e-12);
        assert_eq!(smoothness(&[1.0, 2.0]), 0.0, "T = 1: no second difference");
        let b = batch();
        let m = evaluate(&b, &b.traj, None).unwrap();
        // mode 0: (1,0),(2,0): |(2,0) - (2,0)| = 0; mode 1: (1,1),(2,3): |(2,3) - (2,2)| = 1.
        assert!((m.smoothness - 0.5).abs() < 1e-9, "{}", m.smoothness);
    }

    #[test]
    fn truth_smoothness_counts_only_valid_triples() {
        let mut b = SceneBatch::empty(1, 4, 1);
        b.agent_heading = vec![0.0];
        // gt (1,0), (2,0), (4,0), (4,0): second differences 0, 1, 2.
        b.gt = Some(vec![1.0, 0.0, 2.0, 0.0, 4.0, 0.0, 4.0, 0.0]);
        assert!((truth_smoothness(&b).unwrap() - 1.0).abs() < 1e-12);
        b.gt_valid = Some(vec![1, 1, 1, 0]);
        assert!(
            (truth_smoothness(&b).unwrap() - 0.5).abs() < 1e-12,
            "t = 2 needs step 3"
        );
        b.gt_valid = Some(vec![1, 0, 1, 1]);
        assert_eq!(truth_smoothness(&b), None, "no triple of valid steps");
        b.gt = None;
        assert_eq!(truth_smoothness(&b), None);
    }

    #[test]
    fn no_ground_truth_is_an_error() {
        let mut b = batch();
        b.gt = None;
        assert!(evaluate(&b, &b.traj, None).is_err());
    }
}
