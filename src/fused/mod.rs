//! The fused CPU path: the same model as the reference, in f32, with encoding and attention fused
//! over tiles of neighbours, exact algebraic shortcuts, vector kernels compiled per instruction
//! set, and scenes spread over all cores. Checked against the reference in the tests.

mod anchor;
mod backend;
mod interact;
mod isa;
mod kernels;
mod scene;
mod simd;
mod tile;
mod weights;

pub use backend::FusedCpuBackend;
pub use isa::Isa;
