//! The joint model's parameters (docs/joint.md): one interaction block per segment, beside the
//! official segment blocks, and the limits of a joint scene. A weights file names its family in
//! the metadata `model` (absent or `official`: the official model; `joint`: this one).

use std::fmt;

use super::config::HIDDEN;
use super::layers::{LayerNorm, Linear, Mlp};

/// The most agents one scene may hold for the joint model: the interaction costs A (A - 1)
/// pairs per world and segment (docs/joint.md, "Sizes, names, limits").
pub const MAX_JOINT_AGENTS: usize = 64;

/// Inputs of a pair feature: relative position, both displacements, distance, where in the
/// segment (docs/joint.md, "Geometry of a pair").
pub const PAIR_FEATURES: usize = 8;

/// The metadata key that names a weights file's model family.
pub const FAMILY_KEY: &str = "model";

/// Which model a weights file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ModelFamily {
    /// SmartRefine as the official code computes it (docs/model.md): each agent alone.
    #[default]
    Official,
    /// The official model plus one interaction block per segment: the agents of a scene
    /// refined together (docs/joint.md).
    Joint,
}

impl ModelFamily {
    /// The family's name in the metadata (`official`, `joint`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Official => "official",
            Self::Joint => "joint",
        }
    }

    /// The family a metadata value names; `None` for anything else.
    pub fn parse(text: &str) -> Option<Self> {
        match text.trim() {
            "official" => Some(Self::Official),
            "joint" => Some(Self::Joint),
            _ => None,
        }
    }
}

impl fmt::Display for ModelFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One interaction block (`interact_encoder.<s>`): each agent's mode state attends to the other
/// agents of its world at their points of closest approach.
#[derive(Debug, Clone, PartialEq)]
pub struct InteractionBlock {
    /// `edge_embed.{0,1,3}`: the pair feature MLP, Linear(8, 64) -> LN -> ReLU -> Linear(64, 64).
    pub edge_embed: Mlp,
    /// `norm`: LayerNorm of the states (query and source agents).
    pub norm: LayerNorm,
    /// `lin_src`: the source agent's normalised state into the pair.
    pub lin_src: Linear,
    /// `edge_norm`: LayerNorm of the pair vector `edge_embed(f) + lin_src(xn_b)`.
    pub edge_norm: LayerNorm,
    /// `lin_q`: the query from the agent's normalised state.
    pub lin_q: Linear,
    /// `lin_k`: keys from the pair vectors.
    pub lin_k: Linear,
    /// `lin_v`: values from the pair vectors.
    pub lin_v: Linear,
    /// `lin_ih`: the update gate's term from the attention output.
    pub lin_ih: Linear,
    /// `lin_hh`: the update gate's term from the normalised state.
    pub lin_hh: Linear,
    /// `out_proj.weight` `[64, 64]`: projects the gated attention output (no bias; its `bias`
    /// stays zero and is not a parameter).
    pub out_proj: Linear,
}

impl InteractionBlock {
    /// A block with every parameter zero.
    pub fn zeros() -> Self {
        let h = HIDDEN;
        Self {
            edge_embed: Mlp::zeros(PAIR_FEATURES, h, h),
            norm: LayerNorm::zeros(h),
            lin_src: Linear::zeros(h, h),
            edge_norm: LayerNorm::zeros(h),
            lin_q: Linear::zeros(h, h),
            lin_k: Linear::zeros(h, h),
            lin_v: Linear::zeros(h, h),
            lin_ih: Linear::zeros(h, h),
            lin_hh: Linear::zeros(h, h),
            out_proj: Linear::zeros(h, h),
        }
    }
}
