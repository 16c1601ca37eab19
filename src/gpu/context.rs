//! The device a GPU backend computes on: the chosen adapter, a device opened with every limit the
//! adapter offers, checks of the limits the kernels need (each failure names the limit), and the
//! plumbing every dispatcher shares (error scopes, waiting, reading buffers back).

use std::sync::mpsc;

use super::adapter::{self, AdapterRequirement, AdapterSummary};
use crate::error::{Error, Result};

/// What the kernels need from a device; `check` names the first limit an adapter misses.
#[derive(Debug, Clone, Copy)]
pub struct Requirements {
    /// Request subgroup operations where the adapter offers them.
    pub subgroups: bool,
    pub storage_buffers_per_stage: u32,
    pub uniform_buffers_per_stage: u32,
    pub invocations_per_workgroup: u32,
    pub uniform_binding_bytes: u64,
}

impl Requirements {
    fn check(&self, limits: &wgpu::Limits, adapter: &AdapterSummary) -> Result<()> {
        let need: [(&str, u64, u64); 4] = [
            (
                "max_storage_buffers_per_shader_stage",
                u64::from(self.storage_buffers_per_stage),
                u64::from(limits.max_storage_buffers_per_shader_stage),
            ),
            (
                "max_uniform_buffers_per_shader_stage",
                u64::from(self.uniform_buffers_per_stage),
                u64::from(limits.max_uniform_buffers_per_shader_stage),
            ),
            (
                "max_compute_invocations_per_workgroup",
                u64::from(self.invocations_per_workgroup),
                u64::from(limits.max_compute_invocations_per_workgroup),
            ),
            (
                "max_uniform_buffer_binding_size",
                self.uniform_binding_bytes,
                limits.max_uniform_buffer_binding_size,
            ),
        ];
        for (name, wanted, offered) in need {
            if offered < wanted {
                return Err(Error::Device(format!(
                    "adapter {adapter} offers {name} = {offered}, but the GPU kernels need {wanted}; \
                     the CPU path (Device::Cpu) runs anywhere"
                )));
            }
        }
        Ok(())
    }
}

/// An open device on one adapter.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: AdapterSummary,
    pub limits: wgpu::Limits,
    /// The subgroup width, where the device runs subgroup operations and all its subgroups are
    /// equally wide.
    pub subgroup_size: Option<u32>,
}

impl GpuContext {
    /// Opens the adapter `requirement` prefers, or says that there is none; with `cap`, no limit
    /// better than `cap`'s (to run as an adapter with those limits would).
    pub fn open(
        requirement: AdapterRequirement,
        needs: &Requirements,
        cap: Option<&wgpu::Limits>,
    ) -> Result<Self> {
        let instance = adapter::instance();
        let adapters = adapter::enumerate(&instance);
        let summaries: Vec<AdapterSummary> = adapters.iter().map(AdapterSummary::of).collect();
        let Some(index) = adapter::choose(&summaries, requirement) else {
            let what = match requirement {
                AdapterRequirement::Any => "no wgpu adapter found",
                AdapterRequirement::Hardware => "no hardware GPU adapter found",
            };
            let seen = if summaries.is_empty() {
                "none".to_string()
            } else {
                summaries
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("; ")
            };
            return Err(Error::Device(format!(
                "{what} (adapters seen: {seen}); install a Vulkan driver (e.g. mesa-vulkan-drivers) \
                 or use the CPU path (Device::Cpu)"
            )));
        };
        Self::on_adapter(&adapters[index], needs, cap)
    }

    /// Opens a device on `adapter` with all the limits it offers (no better than `cap`'s).
    pub fn on_adapter(
        adapter: &wgpu::Adapter,
        needs: &Requirements,
        cap: Option<&wgpu::Limits>,
    ) -> Result<Self> {
        let summary = AdapterSummary::of(adapter);
        let limits = match cap {
            Some(cap) => adapter.limits().or_worse_values_from(cap),
            None => adapter.limits(),
        };
        needs.check(&limits, &summary)?;
        let subgroups = if needs.subgroups {
            adapter.features() & wgpu::Features::SUBGROUP
        } else {
            wgpu::Features::empty()
        };
        let info = adapter.get_info();
        let subgroup_size = (!subgroups.is_empty()
            && info.subgroup_min_size == info.subgroup_max_size)
            .then_some(info.subgroup_min_size);
        let descriptor = wgpu::DeviceDescriptor {
            label: Some("smartrefine"),
            required_features: subgroups,
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&descriptor))
            .map_err(|e| Error::Device(format!("opening adapter {summary}: {e}")))?;
        Ok(Self {
            device,
            queue,
            adapter: summary,
            limits,
            subgroup_size,
        })
    }

    /// Runs `make` and turns any validation or out-of-memory error it raised into `Error::Device`.
    pub fn checked<T>(&self, what: &str, make: impl FnOnce(&wgpu::Device) -> T) -> Result<T> {
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let memory = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let value = make(&self.device);
        let oom = pollster::block_on(memory.pop());
        let invalid = pollster::block_on(validation.pop());
        match oom.or(invalid) {
            None => Ok(value),
            Some(e) => Err(Error::Device(format!("{what} on {}: {e}", self.adapter))),
        }
    }

    /// Blocks until the queue is idle.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Device(format!("waiting for {}: {e}", self.adapter)))
    }

    /// Maps the first `bytes` of `staging` (a MAP_READ buffer whose copy was just submitted),
    /// copies them out and unmaps.
    pub fn read(&self, staging: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>> {
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let (sender, receiver) = mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, ..bytes, move |result| {
            let _ = sender.send(result);
        });
        self.wait()?;
        receiver
            .recv()
            .map_err(|_| Error::Device(format!("{}: buffer map never completed", self.adapter)))?
            .map_err(|e| Error::Device(format!("mapping a buffer on {}: {e}", self.adapter)))?;
        let data = {
            let view = staging
                .get_mapped_range(..bytes)
                .map_err(|e| Error::Device(format!("reading a buffer on {}: {e}", self.adapter)))?;
            view.to_vec()
        };
        staging.unmap();
        Ok(data)
    }
}
