//! The scheduler: the paper's adaptive inference (Algorithm 1) over any compute backend.

mod backend;
mod driver;
mod policy;

pub use backend::Backend;
pub use driver::refine;
pub use policy::{DEFAULT_REDUCE, DEFAULT_THRESHOLD, Policy, ScoreReduce};
