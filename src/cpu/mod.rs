//! The CPU reference path: docs/model.md op by op, in f64 activations, one scene per task on all
//! cores. It is the yardstick every faster path is checked against.

mod backend;
pub mod encoder;
pub mod joint;
pub mod ops;
pub mod refine;
pub mod stages;

pub use backend::CpuBackend;
