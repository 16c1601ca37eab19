//! The built-in backbones: K = 6 proposals from the agent's history, a D = 128 feature per
//! proposal and a probability for each - what a motion-prediction backbone hands to refinement.
//!
//! - `lanes` (the default): follows the lane graph - the routes the agent can take through
//!   successors and lane changes, speed profiles drawn from its history, six diverse proposals
//!   (`lanes.rs`). A strong baseline, as the paper's backbones are.
//! - `kinematic`: six kinematic hypotheses that never look at the map (`kinematic.rs`), a weak
//!   baseline with much for refinement to fix.
//!
//! Both are deterministic and read only the history (and the lane graph): running one again on a
//! batch's stored `history` and the scene's graph reproduces the batch's proposals exactly.

mod curve;
mod features;
mod kinematic;
mod lanes;
mod profiles;
mod routes;
mod state_estimate;

use std::fmt;
use std::str::FromStr;

pub use kinematic::propose as propose_kinematic;
pub use state_estimate::{Kinematics, estimate};

use super::common::SynthConfig;
use super::lane_graph::LaneGraph;
use crate::model::ModelConfig;

/// Proposals per scene.
pub const MODES: usize = 6;
/// Width of the feature per proposal (the shipped weights' D).
pub const FEATURES: usize = 128;

/// The backbone's output for one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposals {
    /// `[K, T, 2]` agent frame.
    pub traj: Vec<f32>,
    /// `[K, D]`.
    pub embed: Vec<f32>,
    /// `[K]`, sums to 1.
    pub prob: Vec<f32>,
}

/// The horizon presets' model lives here, beside the backbone whose D and K it uses.
impl SynthConfig {
    /// The model the shipped weights of this preset have: D = 128 backbone features for K = 6
    /// modes, this preset's T and N, I = 5 iterations, 8 heads, radii 2-10 m with decay 0.8.
    pub fn model_config(&self) -> ModelConfig {
        ModelConfig {
            embed_dim: FEATURES,
            segments: self.segments,
            future_steps: self.future_steps,
            iterations: 5,
            num_heads: 8,
            r_lo: 2.0,
            r_hi: 10.0,
            radius_decay: 0.8,
            num_modes: Some(MODES),
        }
    }
}

/// Which built-in backbone proposes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backbone {
    /// Follows the lane graph (`lanes.rs`); the default.
    #[default]
    Lanes,
    /// Kinematic hypotheses that never look at the map (`kinematic.rs`).
    Kinematic,
}

impl Backbone {
    /// The name it is given on the command line (`lanes`, `kinematic`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Lanes => "lanes",
            Self::Kinematic => "kinematic",
        }
    }
}

impl FromStr for Backbone {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lanes" => Ok(Self::Lanes),
            "kinematic" => Ok(Self::Kinematic),
            _ => Err(format!(
                "unknown backbone `{s}` (expected lanes or kinematic)"
            )),
        }
    }
}

impl fmt::Display for Backbone {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Proposals of `backbone` for a history `[H, 2]` (agent frame, 10 Hz, last step now) of which
/// `valid` marks the observed steps (all when None), on the lane graph `graph` (agent frame;
/// the kinematic backbone ignores it), for `future_steps` steps.
pub fn propose(
    backbone: Backbone,
    history: &[[f64; 2]],
    valid: Option<&[bool]>,
    graph: &LaneGraph,
    future_steps: usize,
) -> Proposals {
    if backbone == Backbone::Kinematic || future_steps == 0 || history.is_empty() {
        return kinematic::propose(history, valid, future_steps);
    }
    let all = vec![true; history.len()];
    let valid = match valid {
        Some(v) if v.len() == history.len() => v,
        _ => &all,
    };
    let k = estimate(history, valid);
    lanes::propose_lanes(history, valid, &k, graph, future_steps)
}

/// `propose` on a history stored as f32 (a batch's `history`), so that running it again on the
/// batch reproduces the batch's proposals exactly.
pub fn propose_stored(
    backbone: Backbone,
    history: &[f32],
    valid: Option<&[bool]>,
    graph: &LaneGraph,
    future_steps: usize,
) -> Proposals {
    let h: Vec<[f64; 2]> = history
        .chunks_exact(2)
        .map(|p| [f64::from(p[0]), f64::from(p[1])])
        .collect();
    propose(backbone, &h, valid, graph, future_steps)
}
