//! The GPU path: the model's kernels in WGSL (`shaders/`, one op per file) on any wgpu adapter,
//! each with its dispatcher here, and a `Backend` that runs only the scenes still refining.
//! Layers: `adapter` (finding and choosing adapters), `context` (device and limits), `upload`
//! (the records mirrored from the WGSL), `bindings` (the resources, their sizes, what each kernel
//! binds, checked against its WGSL), `buffers` (grow-only device buffers by resource), `weights`
//! (parameter layout), `prelude` (the constants Rust and WGSL share, generated into every
//! kernel), `pipelines` (sources, workgroup sizes, layouts), one dispatcher per kernel (each with
//! its `OP`), `neighbour_code` (the per-neighbour code specialised to a segment block's weights,
//! for software adapters), `ops` (the op list: an iteration's dispatches, the built kernels),
//! `groups` (bind groups), `backend` (the scheduler's side), `pool` (several started batches
//! in one set of buffers, each row at its own iteration: continuous batching), `trace` (an iteration kernel by
//! kernel, for parity tests), `mirror` (tests: every Rust mirror against its WGSL struct).
//! `interact` dispatches the joint model's interaction step (docs/joint.md).

pub mod adapter;
mod anchors;
mod attend;
mod backend;
mod bindings;
mod buffers;
mod context;
mod groups;
mod head;
mod interact;
#[cfg(test)]
mod mirror;
mod neighbour_code;
mod ops;
mod pipelines;
mod pool;
mod prelude;
mod start;
mod trace;
mod update;
mod upload;
mod weights;

pub use adapter::{AdapterRequirement, AdapterSummary};
pub use attend::{AttendKind, SHORT_JOB_SCENES, Tile as AttendTile};
pub use backend::{DispatchStats, GpuBackend, GpuOptions};
