//! Finding compute adapters: every adapter wgpu sees (backends from `WGPU_BACKEND`, e.g. `gl` or
//! `vulkan`), a one-line summary of each, and the rule that picks one for `--device gpu` (the best
//! of any kind) or `--device auto` (a hardware GPU only). Enumerating prints nothing of its own
//! (`quiet_wayland_log`).

use std::fmt;

/// What a person needs to know about an adapter.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: wgpu::Backend,
    pub device_type: wgpu::DeviceType,
    pub driver: String,
}

impl AdapterSummary {
    pub fn of(adapter: &wgpu::Adapter) -> Self {
        let info = adapter.get_info();
        Self {
            name: info.name,
            backend: info.backend,
            device_type: info.device_type,
            driver: info.driver,
        }
    }

    /// A discrete or integrated GPU (not a software rasteriser or a virtual device).
    pub fn is_hardware(&self) -> bool {
        matches!(
            self.device_type,
            wgpu::DeviceType::DiscreteGpu | wgpu::DeviceType::IntegratedGpu
        )
    }

    pub fn device_type_name(&self) -> &'static str {
        match self.device_type {
            wgpu::DeviceType::DiscreteGpu => "discrete GPU",
            wgpu::DeviceType::IntegratedGpu => "integrated GPU",
            wgpu::DeviceType::VirtualGpu => "virtual GPU",
            wgpu::DeviceType::Cpu => "software (CPU)",
            wgpu::DeviceType::Other => "other",
        }
    }
}

impl fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ({}, {})",
            self.name,
            self.backend,
            self.device_type_name()
        )
    }
}

/// Which adapters a caller accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterRequirement {
    /// Any adapter, software ones included (`--device gpu`).
    Any,
    /// Discrete or integrated GPUs only (`--device auto`).
    Hardware,
}

/// An instance over the backends `WGPU_BACKEND` names (all of them when it is unset).
pub fn instance() -> wgpu::Instance {
    quiet_wayland_log();
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

/// Keeps adapter enumeration off the terminal. Mesa's Vulkan device-select layer asks
/// libwayland for a compositor while the adapters are enumerated; where none can run
/// (`XDG_RUNTIME_DIR` unset: a server, a container, CI) libwayland prints `error:
/// XDG_RUNTIME_DIR is invalid or not set in the environment.` twice per enumeration, so a
/// correct run looks broken. The process opens no window, so there and only there libwayland's
/// client log is given a handler that drops it (the library stays loaded, so the handler stays
/// set); nothing else changes, and where libwayland is absent nothing happens.
fn quiet_wayland_log() {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::{c_char, c_int, c_void};
        use std::sync::Once;
        unsafe extern "C" {
            fn dlopen(filename: *const c_char, flag: c_int) -> *mut c_void;
            fn dlsym(handle: *mut c_void, symbol: *const c_char) -> *mut c_void;
        }
        type Handler = unsafe extern "C" fn(*const c_char, *mut c_void);
        unsafe extern "C" fn drop_message(_format: *const c_char, _args: *mut c_void) {}
        const RTLD_NOW: c_int = 2;
        static ONCE: Once = Once::new();
        let runtime_dir = std::env::var_os("XDG_RUNTIME_DIR");
        if runtime_dir.is_some_and(|d| std::path::Path::new(&d).is_absolute()) {
            return;
        }
        ONCE.call_once(|| {
            // SAFETY: dlopen and dlsym get NUL-terminated names; the symbol, where found, is
            // libwayland's `void wl_log_set_handler_client(wl_log_func_t)`, and the handler has
            // the `wl_log_func_t` signature (`const char *`, `va_list`, which is a pointer here)
            // and reads neither argument.
            unsafe {
                let library = dlopen(c"libwayland-client.so.0".as_ptr(), RTLD_NOW);
                if library.is_null() {
                    return;
                }
                let set = dlsym(library, c"wl_log_set_handler_client".as_ptr());
                if !set.is_null() {
                    let set: unsafe extern "C" fn(Handler) = std::mem::transmute(set);
                    set(drop_message);
                }
            }
        });
    }
}

/// Every adapter the instance finds.
pub fn enumerate(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
}

/// Summaries of every adapter on this machine.
pub fn list() -> Vec<AdapterSummary> {
    enumerate(&instance())
        .iter()
        .map(AdapterSummary::of)
        .collect()
}

/// Preference: discrete, integrated, virtual, software, other; then Vulkan, Metal, DX12, GL.
fn rank(summary: &AdapterSummary) -> (u8, u8) {
    let kind = match summary.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let backend = match summary.backend {
        wgpu::Backend::Vulkan => 0,
        wgpu::Backend::Metal => 1,
        wgpu::Backend::Dx12 => 2,
        wgpu::Backend::Gl => 3,
        _ => 4,
    };
    (kind, backend)
}

/// Index of the adapter `requirement` takes among `summaries`, if any qualifies.
pub fn choose(summaries: &[AdapterSummary], requirement: AdapterRequirement) -> Option<usize> {
    summaries
        .iter()
        .enumerate()
        .filter(|(_, s)| requirement == AdapterRequirement::Any || s.is_hardware())
        .min_by_key(|(_, s)| rank(s))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(device_type: wgpu::DeviceType, backend: wgpu::Backend) -> AdapterSummary {
        AdapterSummary {
            name: format!("{device_type:?} on {backend}"),
            backend,
            device_type,
            driver: String::new(),
        }
    }

    #[test]
    fn hardware_wins_and_auto_refuses_software() {
        let soft = [
            summary(wgpu::DeviceType::Cpu, wgpu::Backend::Gl),
            summary(wgpu::DeviceType::Cpu, wgpu::Backend::Vulkan),
        ];
        assert_eq!(choose(&soft, AdapterRequirement::Any), Some(1));
        assert_eq!(choose(&soft, AdapterRequirement::Hardware), None);
        let mixed = [
            soft[0].clone(),
            summary(wgpu::DeviceType::IntegratedGpu, wgpu::Backend::Vulkan),
            summary(wgpu::DeviceType::DiscreteGpu, wgpu::Backend::Gl),
        ];
        assert_eq!(choose(&mixed, AdapterRequirement::Any), Some(2));
        assert_eq!(choose(&mixed, AdapterRequirement::Hardware), Some(2));
        assert_eq!(choose(&[], AdapterRequirement::Any), None);
    }
}
