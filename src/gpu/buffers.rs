//! Device buffers that live as long as the backend: each one only grows (a batch that fits the
//! current capacity reuses it), and a generation counter tells the bind groups when to rebuild.
//! Indexed by `Resource`; each one's size comes from the batch's shape (`Resource::bytes`). A
//! pooled backend grows them keeping what the batches it holds have there (`ensure_keeping`).

use super::bindings::{BatchShape, Resource};
use super::context::GpuContext;
use crate::error::{Error, Result};

/// Smallest allocation: bindings must not be empty.
const MIN_BYTES: u64 = 256;

/// A buffer whose capacity only grows.
pub struct GrowBuffer {
    label: &'static str,
    usage: wgpu::BufferUsages,
    buffer: wgpu::Buffer,
    capacity: u64,
}

impl GrowBuffer {
    pub fn new(ctx: &GpuContext, label: &'static str, usage: wgpu::BufferUsages) -> Self {
        let buffer = allocate(ctx, label, usage, MIN_BYTES);
        Self {
            label,
            usage,
            buffer,
            capacity: MIN_BYTES,
        }
    }

    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer
    }

    /// Makes room for `bytes`; returns whether the buffer was replaced (its contents are lost).
    pub fn ensure(&mut self, ctx: &GpuContext, bytes: u64) -> Result<bool> {
        Ok(self.grow(ctx, bytes)?.is_some())
    }

    /// `ensure`, keeping the contents: where the buffer is replaced, `encoder` copies the old
    /// one into the new, and the old one is returned (to live until `encoder` is submitted).
    pub fn ensure_keeping(
        &mut self,
        ctx: &GpuContext,
        bytes: u64,
        encoder: &mut wgpu::CommandEncoder,
    ) -> Result<Option<wgpu::Buffer>> {
        let old_capacity = self.capacity;
        let old = self.grow(ctx, bytes)?;
        if let Some(old) = &old {
            encoder.copy_buffer_to_buffer(old, 0, &self.buffer, 0, old_capacity);
        }
        Ok(old)
    }

    /// Makes room for `bytes`; returns the replaced buffer, if it was.
    fn grow(&mut self, ctx: &GpuContext, bytes: u64) -> Result<Option<wgpu::Buffer>> {
        if bytes <= self.capacity {
            return Ok(None);
        }
        let limit = ctx.limits.max_buffer_size;
        let binding = ctx.limits.max_storage_buffer_binding_size;
        let max = if self.usage.contains(wgpu::BufferUsages::STORAGE) {
            limit.min(binding)
        } else {
            limit
        };
        if bytes > max {
            return Err(Error::Device(format!(
                "the `{}` buffer needs {bytes} bytes, past the adapter's max_buffer_size {} / \
                 max_storage_buffer_binding_size {} on {}; use a smaller batch",
                self.label, limit, binding, ctx.adapter
            )));
        }
        // Grow by half again so that slowly growing batches do not reallocate every time.
        let grown = (bytes + bytes / 2)
            .min(max)
            .max(MIN_BYTES)
            .next_multiple_of(256);
        let grown = if grown > max { bytes } else { grown };
        let buffer = ctx.checked(&format!("allocating `{}`", self.label), |_| {
            allocate(ctx, self.label, self.usage, grown)
        })?;
        self.capacity = grown;
        Ok(Some(std::mem::replace(&mut self.buffer, buffer)))
    }
}

fn allocate(
    ctx: &GpuContext,
    label: &'static str,
    usage: wgpu::BufferUsages,
    bytes: u64,
) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT),
        usage,
        mapped_at_creation: false,
    })
}

/// Every buffer of the GPU backend, by the resource it holds: the per-batch ones (grow
/// buffers sized from the batch's shape), the weights (uploaded once) and the staging buffer
/// every read-back goes through.
pub struct BatchBuffers {
    grow: Vec<(Resource, GrowBuffer)>,
    weights: wgpu::Buffer,
    neighbour_weights: wgpu::Buffer,
    /// Host-visible copy target for every read-back.
    staging: GrowBuffer,
    /// Bumped whenever a buffer is replaced.
    pub generation: u64,
}

impl BatchBuffers {
    /// Empty per-batch buffers beside the weights (`weights` storage, `neighbour_weights`
    /// uniform).
    pub fn new(ctx: &GpuContext, weights: wgpu::Buffer, neighbour_weights: wgpu::Buffer) -> Self {
        use wgpu::BufferUsages as U;
        let storage = U::STORAGE | U::COPY_DST | U::COPY_SRC;
        let grow = Resource::BATCH
            .iter()
            .map(|&r| {
                let usage = if r == Resource::Params {
                    U::UNIFORM | U::COPY_DST
                } else {
                    storage
                };
                (r, GrowBuffer::new(ctx, r.wgsl_name(), usage))
            })
            .collect();
        Self {
            grow,
            weights,
            neighbour_weights,
            staging: GrowBuffer::new(ctx, "staging", U::MAP_READ | U::COPY_DST),
            generation: 0,
        }
    }

    /// The buffer that holds `resource`.
    pub fn buffer(&self, resource: Resource) -> &wgpu::Buffer {
        match resource {
            Resource::Weights | Resource::Weights4 => &self.weights,
            Resource::NeighbourWeights => &self.neighbour_weights,
            _ => self
                .grow
                .iter()
                .find(|(r, _)| *r == resource)
                .map(|(_, b)| b.buffer())
                .unwrap_or(&self.weights),
        }
    }

    pub fn staging(&self) -> &wgpu::Buffer {
        self.staging.buffer()
    }

    /// Makes room for `bytes` of `resource` (a per-batch one), bumping the generation when the
    /// buffer is replaced.
    pub fn ensure_bytes(&mut self, ctx: &GpuContext, resource: Resource, bytes: u64) -> Result<()> {
        if let Some((_, buffer)) = self.grow.iter_mut().find(|(r, _)| *r == resource)
            && buffer.ensure(ctx, bytes)?
        {
            self.generation += 1;
        }
        Ok(())
    }

    /// `ensure`, keeping the contents of the buffers in `keep` (the batches held beside the one
    /// being started): their copies are submitted before this returns, so that later writes
    /// land after them. Returns whether it submitted.
    pub fn ensure_keeping(
        &mut self,
        ctx: &GpuContext,
        shape: &BatchShape,
        keep: &[Resource],
    ) -> Result<bool> {
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let mut old = Vec::new();
        let mut replaced = false;
        for (resource, buffer) in &mut self.grow {
            let bytes = resource.bytes(shape, shape.scenes).unwrap_or(0);
            if keep.contains(resource) {
                if let Some(b) = buffer.ensure_keeping(ctx, bytes, &mut encoder)? {
                    old.push(b);
                }
            } else {
                replaced |= buffer.ensure(ctx, bytes)?;
            }
        }
        replaced |= self.staging.ensure(ctx, readback_bytes(shape))?;
        if !old.is_empty() {
            ctx.queue.submit([encoder.finish()]);
        }
        if replaced || !old.is_empty() {
            self.generation += 1;
        }
        Ok(!old.is_empty())
    }

    /// Sizes every per-batch buffer, and the staging buffer, for a batch shaped `shape`.
    pub fn ensure(&mut self, ctx: &GpuContext, shape: &BatchShape) -> Result<()> {
        let mut replaced = false;
        for (resource, buffer) in &mut self.grow {
            let bytes = resource.bytes(shape, shape.scenes).unwrap_or(0);
            replaced |= buffer.ensure(ctx, bytes)?;
        }
        replaced |= self.staging.ensure(ctx, readback_bytes(shape))?;
        if replaced {
            self.generation += 1;
        }
        Ok(())
    }
}

/// What `finish` reads back together at the end.
pub const FINISH_READS: [Resource; 4] = [
    Resource::Traj,
    Resource::Scale,
    Resource::Pi,
    Resource::Edges,
];

/// The staging bytes a batch needs: every `finish` read together, and any one resource alone (a
/// trace's reads).
pub fn readback_bytes(shape: &BatchShape) -> u64 {
    let of = |r: Resource| r.bytes(shape, shape.scenes).unwrap_or(0);
    let together: u64 = FINISH_READS.iter().map(|&r| of(r)).sum();
    let alone = Resource::BATCH.iter().map(|&r| of(r)).max().unwrap_or(0);
    together.max(alone)
}
