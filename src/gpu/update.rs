//! Dispatcher of `shaders/update.wgsl`: the gated update, output projection and feed-forward
//! block of a segment, then its offset and scale decoders and the trajectory update.

use bytemuck::{Pod, Zeroable};

use super::bindings::{Binding, Resource, read, window, write};
use super::pipelines::{Grid, KernelOp, KernelSpec, PARAMS_RECORD, UPDATE};
use super::weights::{BlockAt, MlpAt, SharedAt, UpdateAt};
use crate::model::ModelConfig;

/// Mirrors `UpdateParams` in update.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct UpdateParams {
    /// K.
    pub modes: u32,
    /// T.
    pub steps: u32,
    /// s.
    pub segment: u32,
    /// T / N.
    pub steps_per_segment: u32,
    /// Offset of `pos_embed[0]`, words (each row reads `pos_embed[i + 1]` of its own iteration).
    pub pos_embed: u32,
    pub _pad: [u32; 3],
    pub block: UpdateAt,
    pub loc: MlpAt,
    pub scale: MlpAt,
}

/// One workgroup per (mode, active scene); writes the state (and the trajectories and scales).
pub const OP: KernelOp = KernelOp {
    label: "update",
    bindings: BINDINGS,
    grid: Grid::PerMode,
    output: Resource::StateX,
};

/// update.wgsl's bindings.
const BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(1, Resource::Weights),
    read(2, Resource::ActiveScenes),
    read(3, Resource::Attended),
    write(4, Resource::StateX),
    write(5, Resource::Traj),
    write(6, Resource::Scale),
    read(9, Resource::Weights4),
];

/// update.wgsl after the shared helpers. One workgroup per (mode, active scene).
pub fn spec() -> KernelSpec {
    KernelSpec::new(OP.label, true, &[UPDATE], BINDINGS)
}

pub fn params(
    config: &ModelConfig,
    shared: &SharedAt,
    block: &BlockAt,
    segment: usize,
    modes: usize,
) -> UpdateParams {
    UpdateParams {
        modes: modes as u32,
        steps: config.future_steps as u32,
        segment: segment as u32,
        steps_per_segment: config.steps_per_segment() as u32,
        pos_embed: shared.pos_embed,
        _pad: [0; 3],
        block: block.update,
        loc: shared.offset_loc,
        scale: shared.offset_scale,
    }
}
