//! The SmartRefine refinement model: its configuration, its parameters under the official names,
//! and loading them from safetensors; the official family and the joint one (docs/joint.md).

mod config;
mod init;
mod joint;
mod layers;
mod weights;

pub use config::{HIDDEN, ModelConfig};
pub use init::untrained_file;
pub use joint::{FAMILY_KEY, InteractionBlock, MAX_JOINT_AGENTS, ModelFamily, PAIR_FEATURES};
pub use layers::{GruCell, LAYER_NORM_EPS, LayerNorm, Linear, Mlp};
pub use weights::{SegmentBlock, Weights};
