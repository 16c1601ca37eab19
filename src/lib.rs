//! smartrefine: SmartRefine (CVPR 2024) trajectory refinement, exactly as the official model
//! computes it, with the paper's scene-adaptive inference.
//!
//! Layers, bottom up: [`tensor_file`] (safetensors I/O), [`model`] (configuration and weights),
//! [`scene`] (scene batches and outputs), [`cpu`] (the reference path), [`schedule`] (adaptive
//! refinement over any backend), [`metrics`] (accuracy).

pub mod cpu;
pub mod engine;
pub mod error;
pub mod gpu;
pub mod metrics;
pub mod model;
pub mod scene;
pub mod schedule;
pub mod tensor_file;

pub use error::{Error, Result};
