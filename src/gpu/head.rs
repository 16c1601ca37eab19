//! Dispatcher of `shaders/head.wgsl`: the mode logits, the score GRU step and the quality score
//! at the end of an iteration, for the active scenes only; the scores and the logits of the
//! active scenes land compactly in the scores buffer, `[A, K]` each, for the scheduler.

use bytemuck::{Pod, Zeroable};

use super::bindings::{Binding, Resource, read, window, write};
use super::pipelines::{Grid, HEAD, KernelOp, KernelSpec, PARAMS_RECORD};
use super::weights::{MlpAt, QualityAt, SharedAt};

/// Mirrors `HeadParams` in head.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct HeadParams {
    /// K.
    pub modes: u32,
    /// Offset of `pos_embed[0]`, words (each row reads `pos_embed[i + 1]` of its own iteration).
    pub pos_embed: u32,
    /// A: the logits follow the `[A, K]` scores in the scores buffer.
    pub active_count: u32,
    pub _pad: u32,
    pub logit: MlpAt,
    pub quality: QualityAt,
}

/// One workgroup per (mode, active scene); writes the scores and logits for the scheduler.
pub const OP: KernelOp = KernelOp {
    label: "head",
    bindings: BINDINGS,
    grid: Grid::PerMode,
    output: Resource::Scores,
};

/// head.wgsl's bindings.
const BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(1, Resource::Weights),
    read(2, Resource::ActiveScenes),
    read(3, Resource::StateX),
    write(4, Resource::StateH),
    write(5, Resource::Pi),
    write(6, Resource::Scores),
    read(9, Resource::Weights4),
];

/// head.wgsl after the shared helpers. One workgroup per (mode, active scene).
pub fn spec() -> KernelSpec {
    KernelSpec::new(OP.label, true, &[HEAD], BINDINGS)
}

pub fn params(shared: &SharedAt, active: usize, modes: usize) -> HeadParams {
    HeadParams {
        modes: modes as u32,
        pos_embed: shared.pos_embed,
        active_count: active as u32,
        _pad: 0,
        logit: shared.logit,
        quality: shared.quality,
    }
}
