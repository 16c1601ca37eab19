//! Dispatcher of `shaders/start.wgsl`: compress the backbone embeddings, start the score GRU and
//! score the proposals, for every scene of the batch (docs/model.md step 0).

use bytemuck::{Pod, Zeroable};

use super::bindings::{Binding, Resource, read, window, write};
use super::pipelines::{Grid, KernelOp, KernelSpec, PARAMS_RECORD, START};
use super::weights::{LinearAt, QualityAt, SharedAt};

/// Mirrors `StartParams` in start.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct StartParams {
    /// S, scenes in the batch.
    pub scenes: u32,
    /// K, modes per scene.
    pub modes: u32,
    /// D, embedding width.
    pub embed_dim: u32,
    /// Offset of `pos_embed[0]`, words.
    pub pos_embed: u32,
    /// The batch's first row in the state buffers.
    pub first_row: u32,
    pub _pad: [u32; 3],
    pub fc_encoder: LinearAt,
    pub quality: QualityAt,
}

/// One workgroup per (mode, scene); writes the initial scores.
pub const OP: KernelOp = KernelOp {
    label: "start",
    bindings: BINDINGS,
    grid: Grid::PerMode,
    output: Resource::Scores,
};

/// start.wgsl's bindings.
const BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(1, Resource::Weights),
    read(2, Resource::Embed),
    write(3, Resource::StateX),
    write(4, Resource::StateH),
    write(5, Resource::Scores),
    read(9, Resource::Weights4),
];

/// start.wgsl after the shared helpers. One workgroup per (mode, scene).
pub fn spec() -> KernelSpec {
    KernelSpec::new(OP.label, true, &[START], BINDINGS)
}

pub fn params(
    shared: &SharedAt,
    first_row: usize,
    scenes: usize,
    modes: usize,
    embed_dim: usize,
) -> StartParams {
    StartParams {
        scenes: scenes as u32,
        modes: modes as u32,
        embed_dim: embed_dim as u32,
        pos_embed: shared.pos_embed,
        first_row: first_row as u32,
        _pad: [0; 3],
        fc_encoder: shared.fc_encoder,
        quality: shared.quality,
    }
}
