//! Algorithm 1 of the paper as a policy: when a scene is skipped, when it stops (the paper's
//! rule or a margin on the score's rise), how the K mode scores become one number per scene, and
//! how a compute budget is shared out between scenes.

use std::fmt;
use std::str::FromStr;

use super::joint::AgentReduce;
use crate::error::{Error, Result};

/// How a scene's K per-mode quality scores are reduced to one decision score.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoreReduce {
    /// The mean of the mode scores.
    Mean,
    /// The highest mode score (the default, `DEFAULT_REDUCE`).
    Max,
    /// The lowest mode score.
    Min,
    /// The score of the most probable mode (ties: the lowest mode index).
    Top,
    /// The probability-weighted mean of the mode scores.
    Weighted,
}

/// The engine's default score reduction, the one place it is set: the library
/// (`ScoreReduce::default()`, `Policy::adaptive`, `Policy::default_adaptive`), the command line
/// and the demo all read it. The maximum over modes: a scene is skipped or stops as soon as one of
/// its modes scores above the threshold. Chosen on validation scenes (seed 3, both horizons, the
/// shipped `-lanes` weights), where it reached the lowest adaptive minFDE with the fewest
/// iterations of the five reductions (docs/results.md, "Choosing the defaults").
pub const DEFAULT_REDUCE: ScoreReduce = ScoreReduce::Max;

impl Default for ScoreReduce {
    fn default() -> Self {
        DEFAULT_REDUCE
    }
}

impl ScoreReduce {
    /// Every reduction (what `FromStr` accepts, by `name`).
    pub const ALL: [ScoreReduce; 5] = [Self::Mean, Self::Max, Self::Min, Self::Top, Self::Weighted];

    /// Reduces `scores` (K) with the mode probabilities `probabilities` (K, summing to 1; only
    /// `Top` and `Weighted` read them). `Weighted` falls back to the mean where the
    /// probabilities do not sum to a positive finite number.
    pub fn apply(self, scores: &[f32], probabilities: &[f32]) -> f32 {
        let mean = || scores.iter().sum::<f32>() / scores.len().max(1) as f32;
        match self {
            Self::Mean => mean(),
            Self::Max => scores.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            Self::Min => scores.iter().copied().fold(f32::INFINITY, f32::min),
            Self::Top => {
                let mut best: Option<(usize, f32)> = None;
                for (m, &p) in probabilities.iter().enumerate().take(scores.len()) {
                    if best.is_none_or(|(_, b)| p > b) {
                        best = Some((m, p));
                    }
                }
                best.map_or_else(mean, |(m, _)| scores[m])
            }
            Self::Weighted => {
                let total: f32 = probabilities.iter().take(scores.len()).sum();
                if !(total.is_finite() && total > 0.0) || probabilities.len() < scores.len() {
                    return mean();
                }
                scores
                    .iter()
                    .zip(probabilities)
                    .map(|(q, p)| q * p)
                    .sum::<f32>()
                    / total
            }
        }
    }

    /// The reduction's name, as `FromStr` parses it (`mean`, `max`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Mean => "mean",
            Self::Max => "max",
            Self::Min => "min",
            Self::Top => "top",
            Self::Weighted => "weighted",
        }
    }
}

named_choice!(
    ScoreReduce,
    "score reduction",
    "mean, max, min, top or weighted"
);

/// How a round of a budgeted run sizes its share of the remaining budget: it refines at most
/// `floor(R / divisor)` scenes (at least one while R >= 1), R the remaining scene-iterations.
/// The default, `Greedy`, was picked by measurement (docs/scheduling.md;
/// `scripts/budget-sweep.sh`): with the shipped weights it matched fixed B iterations, the
/// others lost 0.02-0.7 m of minFDE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BudgetSplit {
    /// Divisor min(m, ceil(B)), m the rounds left including this one: the budget is paced over
    /// the ceil(B) rounds an average scene could run, or over the rounds left if fewer.
    Paced,
    /// Divisor m: the budget spread evenly over the rounds left.
    Even,
    /// Divisor 1: every running scene runs while the budget lasts.
    Greedy,
}

/// The engine's default budget split, the one place it is set (re-measure with
/// `scripts/budget-sweep.sh` when the weights change).
pub const DEFAULT_SPLIT: BudgetSplit = BudgetSplit::Greedy;

impl Default for BudgetSplit {
    fn default() -> Self {
        DEFAULT_SPLIT
    }
}

impl BudgetSplit {
    /// Every budget split (what `FromStr` accepts, by `name`).
    pub const ALL: [BudgetSplit; 3] = [Self::Paced, Self::Even, Self::Greedy];

    /// The divisor of the remaining budget with `rounds_left` rounds left (this one included)
    /// under a budget of `budget` iterations per scene; at least 1.
    pub fn divisor(self, rounds_left: usize, budget: f32) -> usize {
        let d = match self {
            Self::Paced => rounds_left.min(budget.ceil().max(0.0) as usize),
            Self::Even => rounds_left,
            Self::Greedy => 1,
        };
        d.max(1)
    }

    /// The split's name, as `FromStr` parses it (`paced`, `even`, `greedy`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Paced => "paced",
            Self::Even => "even",
            Self::Greedy => "greedy",
        }
    }
}

named_choice!(BudgetSplit, "budget split", "paced, even or greedy");

/// When a running scene stops after an iteration, from its reduced score before (`previous`)
/// and after (`current`) that iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopRule {
    /// The paper's Algorithm 1: stop as soon as the score falls (an equal score keeps going).
    Fall,
    /// Stop unless the score rose by at least the margin M (>= 0): refinement that no longer
    /// pays shows as a plateau of the score. `Plateau(0.0)` is `Fall`.
    Plateau(f32),
}

/// The engine's default stop rule, the one place it is set: the library (`Policy::adaptive`,
/// `Policy::default_adaptive`), the command line (`--stop-rule`), Python and the demo read it.
/// `plateau:0.03`, chosen on validation scenes (seeds 3 and 4, both horizons, the calibrated
/// `-lanes` weights; docs/calibration.md): within 1% of fixed-5 minFDE at 2.2-2.6 mean
/// iterations, where the paper's `fall` ran 3.1-3.6.
pub const DEFAULT_STOP: StopRule = StopRule::Plateau(0.03);

impl Default for StopRule {
    fn default() -> Self {
        DEFAULT_STOP
    }
}

impl StopRule {
    /// Whether a scene runs another iteration. A NaN score never stops a scene (as the paper's
    /// `current < previous` is false for NaN), hence the negated comparisons.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn continues(self, previous: f32, current: f32) -> bool {
        match self {
            Self::Fall => !(current < previous),
            Self::Plateau(margin) => !(current < previous + margin),
        }
    }

    /// Checks the margin: finite and at least 0.
    pub fn check(self) -> Result<()> {
        match self {
            Self::Plateau(m) if !(m.is_finite() && m >= 0.0) => Err(Error::Input(format!(
                "the stop rule plateau:{m}: the margin must be a finite score difference, at least 0"
            ))),
            _ => Ok(()),
        }
    }
}

impl FromStr for StopRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("unknown stop rule `{s}` (expected fall or plateau:M, M >= 0)");
        if s == "fall" {
            return Ok(Self::Fall);
        }
        let margin = s
            .strip_prefix("plateau:")
            .and_then(|m| m.parse::<f32>().ok())
            .ok_or_else(bad)?;
        let rule = Self::Plateau(margin);
        rule.check().map_err(|e| e.to_string())?;
        Ok(rule)
    }
}

impl fmt::Display for StopRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Fall => f.write_str("fall"),
            Self::Plateau(m) => write!(f, "plateau:{m}"),
        }
    }
}

/// The engine's default adaptive threshold: the paper's 0.5. The numbers it was kept on are in the
/// docs/results.md ("Choosing the defaults").
pub const DEFAULT_THRESHOLD: f32 = 0.5;

/// The refinement schedule of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// Skip a scene whose initial (reduced) score is above this.
    pub threshold: f32,
    /// Iterations at most (at most the model's trained I).
    pub max_iterations: usize,
    /// Run every iteration on every scene, ignoring the scores (the official behaviour); a
    /// budget still applies.
    pub fixed: bool,
    /// How the K mode scores are reduced to the one score `threshold` is compared with.
    pub reduce: ScoreReduce,
    /// At most this many iterations per scene on average over a batch (`None`: no budget).
    pub budget: Option<f32>,
    /// How each round's share of the budget is sized.
    pub split: BudgetSplit,
    /// When a running scene stops.
    pub stop: StopRule,
    /// With joint weights (docs/joint.md), how the agents' reduced scores of a scene become
    /// the scene's one score; unused by the official model, where each agent decides alone.
    pub agents: AgentReduce,
}

impl Policy {
    /// The official schedule: `iterations` iterations on every scene.
    pub fn fixed(iterations: usize) -> Self {
        Self {
            fixed: true,
            ..Self::adaptive(DEFAULT_THRESHOLD, iterations)
        }
    }

    /// Algorithm 1 with the given threshold and the default reduction, without a budget.
    pub fn adaptive(threshold: f32, max_iterations: usize) -> Self {
        Self {
            threshold,
            max_iterations,
            fixed: false,
            reduce: ScoreReduce::default(),
            budget: None,
            split: BudgetSplit::default(),
            stop: StopRule::default(),
            agents: AgentReduce::default(),
        }
    }

    /// Algorithm 1 with the engine's default threshold and reduction.
    pub fn default_adaptive(max_iterations: usize) -> Self {
        Self::adaptive(DEFAULT_THRESHOLD, max_iterations)
    }

    /// This policy with a budget of `budget` iterations per scene.
    pub fn with_budget(self, budget: f32) -> Self {
        Self {
            budget: Some(budget),
            ..self
        }
    }

    /// Checks the options that do not depend on the weights.
    pub fn check(&self) -> Result<()> {
        self.stop.check()?;
        if let Some(b) = self.budget
            && !(b.is_finite() && b >= 0.0)
        {
            return Err(Error::Input(format!(
                "budget {b}: the budget must be a finite number of iterations per agent, at \
                 least 0"
            )));
        }
        Ok(())
    }

    /// Whether a scene with initial score `q0` is refined at all.
    pub fn refines(&self, q0: f32) -> bool {
        self.fixed || !(q0 > self.threshold)
    }

    /// Whether a scene whose score went from `previous` to `current` runs another iteration
    /// (the iteration budget aside), by the policy's stop rule.
    pub fn continues(&self, previous: f32, current: f32) -> bool {
        self.fixed || self.stop.continues(previous, current)
    }

    /// Scene-iterations a batch of `scenes` scenes may spend: floor(B * S + 1e-6), with B taken
    /// as written (the shortest decimal of the f32, so that 0.7 x 100,000 is 70,000).
    pub fn total_budget(&self, scenes: usize) -> Option<u64> {
        self.budget.map(|b| {
            let b = b.to_string().parse::<f64>().unwrap_or(f64::from(b));
            (b * scenes as f64 + 1e-6).floor().max(0.0) as u64
        })
    }

    /// Scenes a round may refine with `remaining` scene-iterations left and `rounds_left` rounds
    /// left including this one: floor(remaining / divisor), at least 1 while remaining >= 1.
    pub fn round_quota(&self, remaining: u64, rounds_left: usize) -> u64 {
        let budget = self.budget.unwrap_or(0.0);
        let d = self.split.divisor(rounds_left, budget) as u64;
        if remaining == 0 {
            0
        } else {
            (remaining / d).max(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const UNIFORM: [f32; 3] = [1.0 / 3.0; 3];

    #[test]
    fn mean_max_min() {
        let q = [0.2, 0.8, 0.5];
        assert!((ScoreReduce::Mean.apply(&q, &UNIFORM) - 0.5).abs() < 1e-7);
        assert_eq!(ScoreReduce::Max.apply(&q, &UNIFORM), 0.8);
        assert_eq!(ScoreReduce::Min.apply(&q, &UNIFORM), 0.2);
        // These three ignore the probabilities.
        let p = [0.9, 0.05, 0.05];
        assert!((ScoreReduce::Mean.apply(&q, &p) - 0.5).abs() < 1e-7);
        assert_eq!(ScoreReduce::Max.apply(&q, &p), 0.8);
        assert_eq!(ScoreReduce::Min.apply(&q, &p), 0.2);
    }

    #[test]
    fn top_is_the_most_probable_modes_score() {
        let q = [0.2, 0.8, 0.5];
        assert_eq!(ScoreReduce::Top.apply(&q, &[0.1, 0.2, 0.7]), 0.5);
        assert_eq!(ScoreReduce::Top.apply(&q, &[0.6, 0.2, 0.2]), 0.2);
        assert_eq!(
            ScoreReduce::Top.apply(&q, &[0.4, 0.4, 0.2]),
            0.2,
            "ties: the lowest mode index"
        );
        assert_eq!(ScoreReduce::Top.apply(&q, &UNIFORM), 0.2);
    }

    #[test]
    fn weighted_is_the_probability_weighted_mean() {
        let q = [0.2, 0.8, 0.5];
        let w = ScoreReduce::Weighted.apply(&q, &[0.5, 0.25, 0.25]);
        assert!((w - (0.1 + 0.2 + 0.125)).abs() < 1e-7, "{w}");
        let u = ScoreReduce::Weighted.apply(&q, &UNIFORM);
        assert!((u - 0.5).abs() < 1e-6, "uniform: the mean, {u}");
        let n = ScoreReduce::Weighted.apply(&q, &[f32::NAN, 0.0, 0.0]);
        assert!((n - 0.5).abs() < 1e-6, "unusable probabilities: the mean");
    }

    #[test]
    fn names_parse_and_print() {
        for r in ScoreReduce::ALL {
            assert_eq!(r.to_string().parse::<ScoreReduce>(), Ok(r));
        }
        assert!("median".parse::<ScoreReduce>().is_err());
        for s in BudgetSplit::ALL {
            assert_eq!(s.to_string().parse::<BudgetSplit>(), Ok(s));
        }
        assert!("lazy".parse::<BudgetSplit>().is_err());
        for r in [
            StopRule::Fall,
            StopRule::Plateau(0.02),
            StopRule::Plateau(0.0),
        ] {
            assert_eq!(r.to_string().parse::<StopRule>(), Ok(r));
        }
        for bad in [
            "rise",
            "plateau",
            "plateau:",
            "plateau:-0.1",
            "plateau:nan",
            "plateau:inf",
        ] {
            assert!(bad.parse::<StopRule>().is_err(), "{bad}");
        }
    }

    #[test]
    fn stop_rules() {
        assert!(StopRule::Fall.continues(0.4, 0.4));
        assert!(!StopRule::Fall.continues(0.4, 0.39));
        assert!(StopRule::Fall.continues(0.4, f32::NAN), "NaN never stops");
        let p = StopRule::Plateau(0.05);
        assert!(p.continues(0.4, 0.46));
        assert!(!p.continues(0.4, 0.44), "a rise below the margin stops");
        assert!(!p.continues(0.4, 0.3));
        assert!(p.continues(0.4, f32::NAN));
        assert_eq!(Policy::default_adaptive(5).stop, DEFAULT_STOP);
        let bad = Policy {
            stop: StopRule::Plateau(-1.0),
            ..Policy::default_adaptive(5)
        };
        let e = bad.check().unwrap_err().to_string();
        assert!(
            e.contains("stop rule plateau:-1") && !e.contains("--"),
            "{e}"
        );
        let fixed = Policy {
            stop: StopRule::Plateau(0.5),
            ..Policy::fixed(5)
        };
        assert!(fixed.continues(0.4, 0.41), "a fixed run ignores the rule");
    }

    #[test]
    fn one_default_reduction_everywhere() {
        assert_eq!(ScoreReduce::default(), DEFAULT_REDUCE);
        assert_eq!(Policy::adaptive(0.3, 5).reduce, DEFAULT_REDUCE);
        assert_eq!(Policy::default_adaptive(5).reduce, DEFAULT_REDUCE);
        assert_eq!(Policy::default_adaptive(5).threshold, DEFAULT_THRESHOLD);
        assert_eq!(Policy::fixed(5).reduce, DEFAULT_REDUCE);
        assert_eq!(Policy::adaptive(0.3, 5).budget, None);
    }

    #[test]
    fn skip_and_stop_rules() {
        let p = Policy {
            stop: StopRule::Fall,
            ..Policy::adaptive(0.5, 5)
        };
        assert!(!p.refines(0.51));
        assert!(p.refines(0.5), "skip needs q0 strictly above the threshold");
        assert!(
            p.continues(0.4, 0.4),
            "the paper's rule: an equal score keeps going"
        );
        assert!(!p.continues(0.4, 0.39));
        let d = Policy::adaptive(0.5, 5);
        assert_eq!(d.stop, StopRule::Plateau(0.03), "the default rule");
        assert!(!d.continues(0.4, 0.4) && !d.continues(0.4, 0.42) && d.continues(0.4, 0.44));
        let f = Policy::fixed(5);
        assert!(f.refines(0.99) && f.continues(0.9, 0.1));
    }

    #[test]
    fn budget_totals_and_quotas() {
        let p = Policy::adaptive(0.5, 5).with_budget(2.0);
        assert_eq!(p.total_budget(7), Some(14));
        assert_eq!(
            Policy::adaptive(0.5, 5).with_budget(0.3).total_budget(10),
            Some(3),
            "0.3 x 10 is 3 despite rounding"
        );
        assert_eq!(
            Policy::adaptive(0.5, 5)
                .with_budget(0.7)
                .total_budget(100_000),
            Some(70_000),
            "B as written, not the f32 just below 0.7"
        );
        assert_eq!(Policy::adaptive(0.5, 5).total_budget(10), None);
        let paced = Policy {
            split: BudgetSplit::Paced,
            ..p.clone()
        };
        assert_eq!(paced.round_quota(14, 5), 7, "divisor min(5, 2)");
        assert_eq!(paced.round_quota(14, 1), 14, "divisor min(1, 2)");
        assert_eq!(paced.round_quota(1, 5), 1, "at least one while R >= 1");
        assert_eq!(paced.round_quota(0, 5), 0);
        let even = Policy {
            split: BudgetSplit::Even,
            ..p.clone()
        };
        assert_eq!(even.round_quota(14, 5), 2);
        let greedy = Policy {
            split: BudgetSplit::Greedy,
            ..p
        };
        assert_eq!(greedy.round_quota(14, 5), 14);
        assert_eq!(BudgetSplit::Paced.divisor(5, 2.5), 3);
        assert_eq!(BudgetSplit::Paced.divisor(5, 0.0), 1);
    }

    #[test]
    fn bad_budgets_are_errors() {
        for b in [-1.0, f32::NAN, f32::INFINITY] {
            let e = Policy::adaptive(0.5, 5).with_budget(b).check().unwrap_err();
            assert!(e.to_string().contains("budget "), "{e}");
            assert!(
                !e.to_string().contains("--"),
                "no CLI flag in a library message: {e}"
            );
        }
        assert!(Policy::adaptive(0.5, 5).with_budget(0.0).check().is_ok());
    }
}
