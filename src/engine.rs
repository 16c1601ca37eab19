//! The engine a program embeds: weights, a compute backend chosen by device, and `refine`.
//! An engine is `Send` (its backend is), so it can move to another thread or sit behind a lock.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use crate::cpu::CpuBackend;
use crate::error::{Error, ParseError, Result};
use crate::fused::FusedCpuBackend;
#[cfg(feature = "gpu")]
use crate::gpu::{AdapterRequirement, GpuBackend, GpuOptions, adapter};
use crate::model::{ModelConfig, Weights};
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::{Backend, Policy, PoolStats, Pooling, refine, refine_pooled};

/// Which compute path refines. Every path computes the official model; they differ in speed
/// and in where they run; the joint model (docs/joint.md) runs on every one of them. Parse one
/// from its name (`"cpu"`, `"reference"`, `"gpu"`, `"auto"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Device {
    /// The fast CPU path (`fused`): f32, blocked weights, SIMD chosen at run time, one thread
    /// per core. What to use on a CPU.
    Cpu,
    /// The readable CPU reference (`cpu`): f64 activations, one function per step of the model
    /// as `docs/model.md` writes it; the twin every other path is checked against. Slow.
    Reference,
    /// The WGSL kernels on a wgpu adapter (a GPU, or a software adapter such as lavapipe).
    Gpu,
    /// A hardware GPU (discrete or integrated) when there is one, else the fast CPU path.
    #[default]
    Auto,
}

impl FromStr for Device {
    type Err = ParseError;
    fn from_str(s: &str) -> Result<Self, ParseError> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "reference" => Ok(Self::Reference),
            "gpu" => Ok(Self::Gpu),
            "auto" => Ok(Self::Auto),
            _ => Err(ParseError {
                what: "device",
                got: s.to_string(),
                expected: "cpu, reference, gpu or auto",
            }),
        }
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Cpu => "cpu",
            Self::Reference => "reference",
            Self::Gpu => "gpu",
            Self::Auto => "auto",
        })
    }
}

/// Weights bound to a compute path: build one with [`Engine::new`] or [`Engine::builder`],
/// then [`Engine::refine`] scene batches.
pub struct Engine {
    weights: Arc<Weights>,
    backend: Box<dyn Backend>,
    /// Why `auto` fell back to the CPU although a hardware adapter exists.
    fallback: Option<String>,
    /// The engine's own worker threads (`EngineBuilder::threads`); the global pool otherwise.
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl fmt::Debug for Engine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Engine")
            .field("device", &self.describe())
            .field("config", &self.weights.config)
            .field(
                "threads",
                &self.pool.as_ref().map(|p| p.current_num_threads()),
            )
            .finish()
    }
}

/// How to build an [`Engine`]: the device and, where they matter, the threads and the GPU
/// adapter's limits and subgroup use.
#[derive(Debug, Clone)]
pub struct EngineBuilder {
    device: Device,
    threads: Option<usize>,
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    subgroups: bool,
    #[cfg(feature = "gpu")]
    limits: Option<wgpu::Limits>,
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    expected_scenes: Option<usize>,
}

impl EngineBuilder {
    /// The compute path (default [`Device::Auto`]).
    pub fn device(mut self, device: Device) -> Self {
        self.device = device;
        self
    }

    /// Worker threads for the CPU paths (default: the global pool, one per core).
    pub fn threads(mut self, threads: usize) -> Self {
        self.threads = Some(threads);
        self
    }

    /// Whether GPU kernels may use subgroup operations where the adapter has them (default
    /// true); false runs the kernels every adapter runs.
    pub fn subgroups(mut self, subgroups: bool) -> Self {
        self.subgroups = subgroups;
        self
    }

    /// Opens the GPU with no limit better than `limits` (`wgpu::Limits::default()` is WebGPU's
    /// guarantee): the kernels that fit, or an error naming the limit.
    #[cfg(feature = "gpu")]
    pub fn adapter_limits(mut self, limits: wgpu::Limits) -> Self {
        self.limits = Some(limits);
        self
    }

    /// About how many scenes the engine will refine in all, where the caller knows (default: a
    /// long job). Only the GPU path on a software adapter uses it: a job of fewer than
    /// [`crate::gpu::SHORT_JOB_SCENES`] runs the tiled kernel, which compiles in seconds, instead
    /// of the per-neighbour kernel, which compiles for minutes the first time a weights file is
    /// used and runs about 2.4x faster after that.
    pub fn expected_scenes(mut self, scenes: usize) -> Self {
        self.expected_scenes = Some(scenes);
        self
    }

    /// The engine with `weights`.
    pub fn build(self, weights: Weights) -> Result<Engine> {
        let weights = Arc::new(weights);
        let pool = match self.threads {
            None => None,
            Some(0) => return Err(Error::Input("threads must be at least 1".into())),
            Some(n) => Some(Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| Error::Device(format!("cannot start {n} worker threads: {e}")))?,
            )),
        };
        let mut fallback = None;
        let backend: Box<dyn Backend> = match self.device {
            Device::Cpu => Box::new(FusedCpuBackend::new(weights.clone())),
            Device::Reference => Box::new(CpuBackend::new(weights.clone())),
            Device::Gpu => self.gpu_backend(&weights)?,
            Device::Auto => {
                let (backend, why) = auto_backend(&weights);
                fallback = why;
                backend
            }
        };
        Ok(Engine {
            weights,
            backend,
            fallback,
            pool,
        })
    }

    #[cfg(feature = "gpu")]
    fn gpu_backend(&self, weights: &Arc<Weights>) -> Result<Box<dyn Backend>> {
        let options = GpuOptions {
            subgroups: self.subgroups,
            limits: self.limits.clone(),
            expected_scenes: self.expected_scenes,
            ..GpuOptions::default()
        };
        let backend = GpuBackend::open(weights.clone(), AdapterRequirement::Any, &options)?;
        Ok(Box::new(backend))
    }

    #[cfg(not(feature = "gpu"))]
    fn gpu_backend(&self, _weights: &Arc<Weights>) -> Result<Box<dyn Backend>> {
        Err(Error::Device(
            "this build of the engine has no GPU path (the `gpu` feature is off)".into(),
        ))
    }
}

impl Engine {
    /// An engine on the requested device (the builder's defaults otherwise).
    pub fn new(weights: Weights, device: Device) -> Result<Self> {
        Self::builder().device(device).build(weights)
    }

    /// A builder: `Engine::builder().device(Device::Cpu).threads(2).build(weights)`.
    pub fn builder() -> EngineBuilder {
        EngineBuilder {
            device: Device::Auto,
            threads: None,
            subgroups: true,
            #[cfg(feature = "gpu")]
            limits: None,
            expected_scenes: None,
        }
    }

    /// An engine on a backend the caller built.
    pub fn with_backend(weights: Arc<Weights>, backend: Box<dyn Backend>) -> Self {
        Self {
            weights,
            backend,
            fallback: None,
            pool: None,
        }
    }

    /// The model the weights define.
    pub fn config(&self) -> &ModelConfig {
        &self.weights.config
    }

    /// The weights the engine refines with.
    pub fn weights(&self) -> &Arc<Weights> {
        &self.weights
    }

    /// The device and adapter that computes (and, where `auto` fell back to the CPU although a
    /// hardware adapter exists, why).
    pub fn describe(&self) -> String {
        match &self.fallback {
            None => self.backend.describe(),
            Some(why) => format!("{} ({why})", self.backend.describe()),
        }
    }

    /// Refines every agent of `batch` under `policy`. A batch that breaks the schema (or does
    /// not fit the weights) is an [`Error::Tensor`] naming the tensor; nothing is computed.
    pub fn refine(&mut self, batch: &SceneBatch, policy: &Policy) -> Result<RefineOutput> {
        self.check_backend()?;
        let (backend, config) = (self.backend.as_mut(), &self.weights.config);
        match &self.pool {
            None => refine(backend, config, batch, policy),
            Some(pool) => pool.install(|| refine(backend, config, batch, policy)),
        }
    }
}

impl Engine {
    /// Refines the consecutive scene batches `groups` yields (the groups of one stream) with
    /// continuous batching (docs/scheduling.md, "Continuous batching"): groups are started as
    /// the running ones stop agents, so that each step runs about `pooling.width` agents, each
    /// group at its own iteration; `sink` gets each group's output in stream order. Every output
    /// is what `refine` gives the group (a budget is shared within each group).
    pub fn refine_pooled(
        &mut self,
        groups: &mut (dyn Iterator<Item = Result<SceneBatch>> + Send),
        pooling: Pooling,
        policy: &Policy,
        sink: &mut (dyn FnMut(&SceneBatch, RefineOutput) -> Result<()> + Send),
    ) -> Result<PoolStats> {
        self.check_backend()?;
        let (backend, config) = (self.backend.as_mut(), &self.weights.config);
        let mut run = || refine_pooled(backend, config, policy, pooling, groups, sink);
        match &self.pool {
            None => run(),
            Some(pool) => pool.install(run),
        }
    }

    /// Whether the compute path runs groups side by side (`refine_pooled`; the CPU and GPU
    /// paths do).
    pub fn pools(&self) -> bool {
        self.backend.pools()
    }

    /// Refuses joint weights on a backend that computes the official model only.
    fn check_backend(&self) -> Result<()> {
        if self.weights.is_joint() && !self.backend.joint() {
            return Err(Error::Device(format!(
                "{} computes the official model only, but the weights are joint (docs/joint.md)",
                self.backend.describe()
            )));
        }
        Ok(())
    }
}

/// Whether `--device auto` takes a GPU on this machine: the hardware adapter it would open.
#[cfg(feature = "gpu")]
pub fn auto_adapter() -> Option<adapter::AdapterSummary> {
    let found = adapter::list();
    adapter::choose(&found, AdapterRequirement::Hardware).map(|i| found[i].clone())
}

/// The compute adapters wgpu finds, one line each (none without the `gpu` feature).
pub fn adapters() -> Vec<String> {
    #[cfg(feature = "gpu")]
    let found = adapter::list().iter().map(ToString::to_string).collect();
    #[cfg(not(feature = "gpu"))]
    let found = Vec::new();
    found
}

/// A hardware GPU when one exists and opens; the fused CPU path otherwise, with why when a
/// hardware adapter exists but did not open (also logged as a warning).
#[cfg(feature = "gpu")]
fn auto_backend(weights: &Arc<Weights>) -> (Box<dyn Backend>, Option<String>) {
    let cpu = || Box::new(FusedCpuBackend::new(weights.clone())) as Box<dyn Backend>;
    let Some(adapter) = auto_adapter() else {
        return (cpu(), None);
    };
    match GpuBackend::new(weights.clone(), AdapterRequirement::Hardware) {
        Ok(gpu) => (Box::new(gpu), None),
        Err(e) => {
            let why = format!("auto: the hardware adapter {adapter} did not open: {e}");
            log::warn!("{why}; refining on the CPU");
            (cpu(), Some(why))
        }
    }
}

/// Without the `gpu` feature `auto` is the fused CPU path.
#[cfg(not(feature = "gpu"))]
fn auto_backend(weights: &Arc<Weights>) -> (Box<dyn Backend>, Option<String>) {
    (Box::new(FusedCpuBackend::new(weights.clone())), None)
}

#[cfg(test)]
mod tests {
    /// Engines move between threads (the Python package shares one behind a lock).
    #[test]
    fn engines_are_send() {
        fn send<T: Send>() {}
        send::<super::Engine>();
    }
}
