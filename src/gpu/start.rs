//! Dispatcher of `shaders/start.wgsl`: compress the backbone embeddings, start the score GRU and
//! score the proposals, for every scene of the batch (MODEL.md step 0).

use bytemuck::{Pod, Zeroable};

use super::context::GpuContext;
use super::pipelines::{Kernel, START, Slot};
use super::weights::{LinearAt, MlpAt, SharedAt};
use crate::error::Result;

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
    pub fc_encoder: LinearAt,
    pub gru_input: LinearAt,
    pub gru_hidden: LinearAt,
    pub score: MlpAt,
}

/// Bindings: params, weights, embed, x, h, scores, weights again as vec4 (9).
const SLOTS: [(u32, Slot); 7] = [
    (0, Slot::Params),
    (1, Slot::Read),
    (2, Slot::Read),
    (3, Slot::Write),
    (4, Slot::Write),
    (5, Slot::Write),
    (9, Slot::Read),
];

pub fn kernel(ctx: &GpuContext) -> Result<Kernel> {
    Kernel::new(ctx, "start", START, true, &SLOTS)
}

pub fn params(shared: &SharedAt, scenes: usize, modes: usize, embed_dim: usize) -> StartParams {
    StartParams {
        scenes: scenes as u32,
        modes: modes as u32,
        embed_dim: embed_dim as u32,
        pos_embed: shared.pos_embed,
        fc_encoder: shared.fc_encoder,
        gru_input: shared.gru_input,
        gru_hidden: shared.gru_hidden,
        score: shared.score,
    }
}

/// One workgroup per (mode, scene).
pub fn record(
    pass: &mut wgpu::ComputePass,
    kernel: &Kernel,
    group: &wgpu::BindGroup,
    params_at: u32,
    scenes: u32,
    modes: u32,
) {
    pass.set_pipeline(&kernel.pipeline);
    pass.set_bind_group(0, group, &[params_at]);
    pass.dispatch_workgroups(modes, scenes, 1);
}
