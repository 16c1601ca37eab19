//! The bind groups of every kernel over the backend's current buffers, each built from its
//! kernel's binding table, rebuilt only when a buffer was replaced (its generation changed).

use super::buffers::BatchBuffers;
use super::context::GpuContext;
use super::ops::{Kernels, Op};

pub struct BindGroups {
    /// `BatchBuffers::generation` these groups were built for.
    pub generation: u64,
    /// One per pipeline, `Kernels::all` order.
    groups: Vec<wgpu::BindGroup>,
}

impl BindGroups {
    pub fn new(ctx: &GpuContext, kernels: &Kernels, buffers: &BatchBuffers) -> Self {
        Self {
            generation: buffers.generation,
            groups: kernels
                .all()
                .into_iter()
                .map(|kernel| kernel.bind(ctx, |r| buffers.buffer(r)))
                .collect(),
        }
    }

    /// The bind group of `op`'s pipeline.
    pub fn of(&self, kernels: &Kernels, op: Op) -> Option<&wgpu::BindGroup> {
        self.groups.get(kernels.index(op).0)
    }
}
