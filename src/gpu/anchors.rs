//! Dispatcher of `shaders/anchors.wgsl`: the anchors and retrieval radii of every (active
//! scene, mode, segment) of an iteration, from the trajectories as they were at its start; each
//! row's radius factor and iteration come with it in the active list.

use bytemuck::{Pod, Zeroable};

use super::bindings::{Binding, Resource, read, window, write};
use super::pipelines::{ANCHORS, GEOMETRY, Grid, KernelOp, KernelSpec, PARAMS_RECORD};
use crate::model::ModelConfig;

/// Mirrors `AnchorsParams` in anchors.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct AnchorsParams {
    /// A, scenes in the active list.
    pub active_count: u32,
    /// K.
    pub modes: u32,
    /// T.
    pub steps: u32,
    /// N.
    pub segments: u32,
    /// T / N.
    pub steps_per_segment: u32,
    /// Metres.
    pub r_lo: f32,
    /// Metres.
    pub r_hi: f32,
    /// Always 0: the shader's rounding fence (`rounded` in anchors.wgsl).
    pub fence: u32,
}

/// One invocation per (active scene, mode); writes the anchor records.
pub const OP: KernelOp = KernelOp {
    label: "anchors",
    bindings: BINDINGS,
    grid: Grid::Elements,
    output: Resource::Anchors,
};

/// anchors.wgsl's bindings.
const BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(1, Resource::ActiveScenes),
    read(2, Resource::Traj),
    read(3, Resource::Scenes),
    write(4, Resource::Anchors),
];

/// anchors.wgsl after the shared geometry (not the other shared helpers).
pub fn spec() -> KernelSpec {
    KernelSpec::new(OP.label, false, &[GEOMETRY, ANCHORS], BINDINGS)
}

/// The radius factor comes per row, with its iteration, in the active list (`upload::ActiveRow`).
pub fn params(config: &ModelConfig, active: usize, modes: usize) -> AnchorsParams {
    AnchorsParams {
        active_count: active as u32,
        modes: modes as u32,
        steps: config.future_steps as u32,
        segments: config.segments as u32,
        steps_per_segment: config.steps_per_segment() as u32,
        r_lo: config.r_lo,
        r_hi: config.r_hi,
        fence: 0,
    }
}
