//! Algorithm 1 of the paper as a policy: when a scene is skipped, when it stops, how the K mode
//! scores become one number per scene.

use std::fmt;
use std::str::FromStr;

/// How a scene's K per-mode quality scores are reduced to one decision score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ScoreReduce {
    #[default]
    Mean,
    Max,
    Min,
}

impl ScoreReduce {
    pub fn apply(self, scores: &[f32]) -> f32 {
        match self {
            Self::Mean => scores.iter().sum::<f32>() / scores.len().max(1) as f32,
            Self::Max => scores.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            Self::Min => scores.iter().copied().fold(f32::INFINITY, f32::min),
        }
    }
}

impl FromStr for ScoreReduce {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mean" => Ok(Self::Mean),
            "max" => Ok(Self::Max),
            "min" => Ok(Self::Min),
            _ => Err(format!(
                "unknown score reduction `{s}` (expected mean, max or min)"
            )),
        }
    }
}

impl fmt::Display for ScoreReduce {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Mean => "mean",
            Self::Max => "max",
            Self::Min => "min",
        })
    }
}

/// The engine's default adaptive threshold: the paper's 0.5. The numbers it was kept on are in the
/// README ("Trained weights and results").
pub const DEFAULT_THRESHOLD: f32 = 0.5;

/// The engine's default score reduction: the minimum over modes, so that a scene stops as soon as
/// its lowest mode score falls. Chosen from the README's results table ("Trained weights and
/// results"), which says why.
pub const DEFAULT_REDUCE: ScoreReduce = ScoreReduce::Min;

/// The refinement schedule of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    /// Skip a scene whose initial (reduced) score is above this.
    pub threshold: f32,
    /// Iterations at most (at most the model's trained I).
    pub max_iterations: usize,
    /// Run every iteration on every scene, ignoring the scores (the official behaviour).
    pub fixed: bool,
    pub reduce: ScoreReduce,
}

impl Policy {
    /// The official schedule: `iterations` iterations on every scene.
    pub fn fixed(iterations: usize) -> Self {
        Self {
            threshold: 0.5,
            max_iterations: iterations,
            fixed: true,
            reduce: ScoreReduce::Mean,
        }
    }

    /// Algorithm 1 with the given threshold.
    pub fn adaptive(threshold: f32, max_iterations: usize) -> Self {
        Self {
            threshold,
            max_iterations,
            fixed: false,
            reduce: ScoreReduce::Mean,
        }
    }

    /// Algorithm 1 with the engine's default threshold and reduction.
    pub fn default_adaptive(max_iterations: usize) -> Self {
        Self {
            threshold: DEFAULT_THRESHOLD,
            max_iterations,
            fixed: false,
            reduce: DEFAULT_REDUCE,
        }
    }

    /// Whether a scene with initial score `q0` is refined at all.
    pub fn refines(&self, q0: f32) -> bool {
        self.fixed || !(q0 > self.threshold)
    }

    /// Whether a scene whose score went from `previous` to `current` runs another iteration
    /// (the iteration budget aside): it stops as soon as the score falls.
    pub fn continues(&self, previous: f32, current: f32) -> bool {
        self.fixed || !(current < previous)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reductions() {
        let q = [0.2, 0.8, 0.5];
        assert!((ScoreReduce::Mean.apply(&q) - 0.5).abs() < 1e-7);
        assert_eq!(ScoreReduce::Max.apply(&q), 0.8);
        assert_eq!(ScoreReduce::Min.apply(&q), 0.2);
        assert_eq!("max".parse::<ScoreReduce>(), Ok(ScoreReduce::Max));
        assert!("median".parse::<ScoreReduce>().is_err());
    }

    #[test]
    fn skip_and_stop_rules() {
        let p = Policy::adaptive(0.5, 5);
        assert!(!p.refines(0.51));
        assert!(p.refines(0.5), "skip needs q0 strictly above the threshold");
        assert!(p.continues(0.4, 0.4), "an equal score keeps going");
        assert!(!p.continues(0.4, 0.39));
        let f = Policy::fixed(5);
        assert!(f.refines(0.99) && f.continues(0.9, 0.1));
    }
}
