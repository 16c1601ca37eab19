//! The data of the paper's Fig. 5: quality scores across iterations for the trajectories whose
//! quality is low or high before refinement, with the target score training defines.
//!
//! As in training (`train/smartrefine_train/losses.py`), per scene and state i = 0..I (0: the
//! backbone's proposals, i: after i fixed iterations): d_i = the summed L2 error over the valid
//! steps of the best mode (the mode with the smallest summed error), and the target
//! target_i = clamp((d_max - d_i) / (d_max - d_min + 1e-6), 0, 1) with d_max, d_min over i. The
//! trajectory tracked is that best mode, its predicted score the model's score of that mode.
//! A cohort is the scenes whose target before refinement (i = 0) is below `LOW` or above `HIGH`.

use super::iterations::TOLERANCE;
use super::table::{TableStyle, layout};
use crate::scene::{RefineOutput, SceneBatch};

/// Target quality below this before refinement: the low cohort.
pub const LOW: f64 = 0.2;
/// Target quality above this before refinement: the high cohort.
pub const HIGH: f64 = 0.8;

/// A cohort at state i.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CohortStep {
    pub iteration: usize,
    /// Mean predicted score of the best mode.
    pub predicted: f64,
    /// Mean target score.
    pub target: f64,
    /// Mean error of the best mode over the valid steps (d_i / valid steps), metres.
    pub error: f64,
    /// Scenes whose d_i fell / rose against d_{i-1} by more than 1 cm per valid step (0 at i = 0).
    pub improved: usize,
    pub worsened: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Cohort {
    pub name: String,
    pub scenes: usize,
    /// States 0..=I.
    pub steps: Vec<CohortStep>,
}

/// One scene's tracked trajectory: per state i, (d_i, predicted score), and its valid steps.
pub(super) struct Track {
    pub(super) states: Vec<(f64, f64)>,
    pub(super) valid_steps: usize,
}

/// Scene `s`'s track over `states` (the proposals, then the fixed runs' trajectories), its
/// scores from `scores`; `None` without a valid step.
pub(super) fn track(
    batch: &SceneBatch,
    s: usize,
    states: &[&[f32]],
    scores: &RefineOutput,
) -> Option<Track> {
    let (k, t) = (batch.modes, batch.steps);
    let gt = &batch.gt.as_ref()?[s * t * 2..(s + 1) * t * 2];
    let valid: Vec<usize> = (0..t)
        .filter(|&i| batch.gt_valid.as_ref().is_none_or(|v| v[s * t + i] == 1))
        .collect();
    if valid.is_empty() {
        return None;
    }
    let per = k * t * 2;
    let width = (scores.max_iterations + 1) * k;
    let states = states
        .iter()
        .enumerate()
        .map(|(i, traj)| {
            let traj = &traj[s * per..(s + 1) * per];
            let summed = |m: usize| -> f64 {
                valid
                    .iter()
                    .map(|&j| {
                        let p = &traj[(m * t + j) * 2..][..2];
                        let (dx, dy) = (p[0] - gt[j * 2], p[1] - gt[j * 2 + 1]);
                        f64::from((dx * dx + dy * dy).sqrt())
                    })
                    .sum()
            };
            let (best, d) = (0..k)
                .map(|m| (m, summed(m)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((0, f64::NAN));
            let q = scores.scores[s * width + i * k + best];
            (d, f64::from(q))
        })
        .collect();
    Some(Track {
        states,
        valid_steps: valid.len(),
    })
}

/// The training target of every state of a track: clamp((d_max - d_i) / (d_max - d_min + 1e-6),
/// 0, 1).
pub(super) fn targets(tr: &Track) -> Vec<f64> {
    let d = tr.states.iter().map(|x| x.0);
    let (lo, hi) = d.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    tr.states
        .iter()
        .map(|x| ((hi - x.0) / (hi - lo + 1e-6)).clamp(0.0, 1.0))
        .collect()
}

/// The low and high cohorts over the states of the fixed runs (`fixed[n - 1]`: n iterations on
/// every scene; the scores come from the last of them, which holds every state's).
pub fn cohorts(batch: &SceneBatch, fixed: &[RefineOutput]) -> Vec<Cohort> {
    let Some(last) = fixed.last() else {
        return Vec::new();
    };
    let mut states: Vec<&[f32]> = vec![&batch.traj];
    states.extend(fixed.iter().map(|o| o.traj.as_slice()));
    let tracks: Vec<Track> = (0..batch.scenes())
        .filter_map(|s| track(batch, s, &states, last))
        .collect();
    let cohort = |name: String, keep: &dyn Fn(f64) -> bool| {
        let members: Vec<(&Track, Vec<f64>)> = tracks
            .iter()
            .map(|tr| (tr, targets(tr)))
            .filter(|(_, target)| keep(target[0]))
            .collect();
        let n = members.len().max(1) as f64;
        let steps = (0..states.len())
            .map(|i| {
                let mut step = CohortStep {
                    iteration: i,
                    ..CohortStep::default()
                };
                for (tr, target) in &members {
                    let (d, q) = tr.states[i];
                    step.predicted += q / n;
                    step.target += target[i] / n;
                    step.error += d / tr.valid_steps as f64 / n;
                    if i > 0 {
                        let before = tr.states[i - 1].0;
                        let tolerance = f64::from(TOLERANCE) * tr.valid_steps as f64;
                        step.improved += usize::from(d < before - tolerance);
                        step.worsened += usize::from(d > before + tolerance);
                    }
                }
                step
            })
            .collect();
        Cohort {
            name,
            scenes: members.len(),
            steps,
        }
    };
    vec![
        cohort(format!("low (target < {LOW})"), &|t| t < LOW),
        cohort(format!("high (target > {HIGH})"), &|t| t > HIGH),
    ]
}

/// The cohorts as a table: one row per cohort and state.
pub fn render_cohorts(cohorts: &[Cohort], style: TableStyle) -> String {
    let share = |n: usize, of: usize| format!("{n} ({:.1}%)", 100.0 * n as f64 / of.max(1) as f64);
    let header = [
        "cohort (target at 0)",
        "scenes",
        "state",
        "predicted score",
        "target score",
        "best-mode error (m)",
        "improved",
        "worsened",
    ];
    let mut cells = Vec::new();
    for c in cohorts {
        for st in &c.steps {
            let first = st.iteration == 0;
            cells.push(vec![
                if first { c.name.clone() } else { String::new() },
                if first {
                    c.scenes.to_string()
                } else {
                    String::new()
                },
                if first {
                    "backbone".to_string()
                } else {
                    format!("iteration {}", st.iteration)
                },
                format!("{:.3}", st.predicted),
                format!("{:.3}", st.target),
                format!("{:.3}", st.error),
                if first {
                    "-".into()
                } else {
                    share(st.improved, c.scenes)
                },
                if first {
                    "-".into()
                } else {
                    share(st.worsened, c.scenes)
                },
            ]);
        }
    }
    layout(&header, &cells, style)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One scene, one mode, one step: gt (0, 0); states at errors 3 (backbone), 1, 2.
    #[test]
    fn targets_follow_training_and_cohorts_split_on_the_first() {
        let mut b = SceneBatch::empty(1, 1, 1);
        b.agent_heading = vec![0.0; 2];
        b.gt = Some(vec![0.0; 4]);
        // Scene 0 starts worst (target 0), scene 1 starts best (error 0.5, then 1 and 2).
        b.traj = vec![3.0, 0.0, 0.5, 0.0];
        let fixed: Vec<RefineOutput> = [[1.0, 1.0], [2.0, 2.0]]
            .iter()
            .enumerate()
            .map(|(i, x)| {
                let mut o = RefineOutput::new(2, 1, 1, 1, i + 1);
                o.traj = vec![x[0], 0.0, x[1], 0.0];
                o.scores = (0..2 * (i + 2)).map(|j| j as f32 / 10.0).collect();
                o
            })
            .collect();
        let c = cohorts(&b, &fixed);
        assert_eq!(c.len(), 2);
        let (low, high) = (&c[0], &c[1]);
        assert_eq!((low.scenes, high.scenes), (1, 1));
        // Low: d = 3, 1, 2 -> targets 0, 1, 0.5; improved at 1, worsened at 2.
        let t: Vec<f64> = low.steps.iter().map(|s| s.target).collect();
        assert!(t[0].abs() < 1e-6 && (t[1] - 1.0).abs() < 1e-6 && (t[2] - 0.5).abs() < 1e-6);
        assert_eq!((low.steps[1].improved, low.steps[1].worsened), (1, 0));
        assert_eq!((low.steps[2].improved, low.steps[2].worsened), (0, 1));
        assert!((low.steps[1].error - 1.0).abs() < 1e-9);
        // Predicted: the last fixed run's scores of scene 0, states 0..2.
        assert!((low.steps[2].predicted - 0.2).abs() < 1e-6);
        // High: d = 0.5, 1, 2 -> target 1 at the start, worse at every iteration.
        assert!((high.steps[0].target - 1.0).abs() < 1e-6);
        assert_eq!(high.steps[1].worsened + high.steps[2].worsened, 2);
        let text = render_cohorts(&c, TableStyle::Text);
        assert_eq!(text.lines().count(), 2 + 6, "{text}");
    }
}
