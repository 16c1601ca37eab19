//! The SmartRefine refinement model: its configuration, its parameters under the official names,
//! and loading them from safetensors.

mod config;
mod init;
mod layers;
mod weights;

pub use config::{HIDDEN, ModelConfig};
pub use init::untrained_file;
pub use layers::{GruCell, LAYER_NORM_EPS, LayerNorm, Linear, Mlp};
pub use weights::{SegmentBlock, Weights};
