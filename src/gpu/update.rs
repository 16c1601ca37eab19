//! Dispatcher of `shaders/update.wgsl`: the gated update, output projection and feed-forward
//! block of a segment, then its offset and scale decoders and the trajectory update.

use bytemuck::{Pod, Zeroable};

use super::context::GpuContext;
use super::pipelines::{Kernel, Slot, UPDATE};
use super::weights::{BlockAt, LinearAt, MlpAt, NormAt, SharedAt};
use crate::error::Result;
use crate::model::{HIDDEN, ModelConfig};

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
    /// Offset of `pos_embed[i + 1]`, words.
    pub pos_embed: u32,
    pub _pad: [u32; 3],
    pub norm1: NormAt,
    pub lin_self: LinearAt,
    pub lin_ih: LinearAt,
    pub lin_hh: LinearAt,
    pub out_proj: LinearAt,
    pub norm2: NormAt,
    pub ff_in: LinearAt,
    pub ff_out: LinearAt,
    pub loc: MlpAt,
    pub scale: MlpAt,
}

/// Bindings: params, weights, active, attended, x, traj, scale, weights again as vec4 (9).
const SLOTS: [(u32, Slot); 8] = [
    (0, Slot::Params),
    (1, Slot::Read),
    (2, Slot::Read),
    (3, Slot::Read),
    (4, Slot::Write),
    (5, Slot::Write),
    (6, Slot::Write),
    (9, Slot::Read),
];

pub fn kernel(ctx: &GpuContext) -> Result<Kernel> {
    Kernel::new(ctx, "update", UPDATE, true, &SLOTS)
}

pub fn params(
    config: &ModelConfig,
    shared: &SharedAt,
    block: &BlockAt,
    segment: usize,
    iteration: usize,
    modes: usize,
) -> UpdateParams {
    UpdateParams {
        modes: modes as u32,
        steps: config.future_steps as u32,
        segment: segment as u32,
        steps_per_segment: config.steps_per_segment() as u32,
        pos_embed: shared.pos_embed + ((iteration + 1) * HIDDEN) as u32,
        _pad: [0; 3],
        norm1: block.norm1,
        lin_self: block.lin_self,
        lin_ih: block.lin_ih,
        lin_hh: block.lin_hh,
        out_proj: block.out_proj,
        norm2: block.norm2,
        ff_in: block.ff_in,
        ff_out: block.ff_out,
        loc: shared.offset_loc,
        scale: shared.offset_scale,
    }
}

/// One workgroup per (mode, active scene).
pub fn record(
    pass: &mut wgpu::ComputePass,
    kernel: &Kernel,
    group: &wgpu::BindGroup,
    params_at: u32,
    active: u32,
    modes: u32,
) {
    pass.set_pipeline(&kernel.pipeline);
    pass.set_bind_group(0, group, &[params_at]);
    pass.dispatch_workgroups(modes, active, 1);
}
