//! smartrefine: SmartRefine (CVPR 2024) trajectory refinement, exactly as the official model
//! computes it, with the paper's scene-adaptive inference, on the CPU and on any wgpu adapter.
//!
//! ```no_run
//! use smartrefine::{Device, Engine, Policy, Weights, read_batch};
//!
//! let weights = Weights::load("weights/argo1-lanes.safetensors".as_ref())?;
//! let scenes = read_batch("scenes.safetensors".as_ref())?;
//! let mut engine = Engine::builder().device(Device::Cpu).build(weights)?;
//! let refined = engine.refine(&scenes, &Policy::default_adaptive(5))?;
//! println!("{} agents, {:?} iterations", refined.agents(), refined.iterations);
//! # Ok::<(), smartrefine::Error>(())
//! ```
//!
//! The surface: [`Engine`] (weights bound to a [`Device`]), [`Policy`] (Algorithm 1, fixed
//! iterations, budgets), [`SceneBatch`] (S scenes of A_s agents over one map each, checked
//! against the [`scene::schema`]) and [`RefineOutput`], the readers and writers, [`Error`].
//! The modules [`scene`], [`schedule`], [`model`], [`metrics`] and [`data`] hold the rest.
//!
//! Layers, bottom up: `tensor_file` (safetensors I/O; `tensor_stream` for files read and written
//! in row blocks), [`model`] (configuration and weights), [`scene`] (scene batches, their schema,
//! outputs), `geometry` (frames, anchors, retrieval and its spatial index), `cpu` (the reference
//! path), `fused` (the fast CPU path), `gpu` (WGSL kernels on any wgpu adapter), [`schedule`]
//! (adaptive refinement over any backend), [`metrics`] (accuracy), `flops` and `gpu_cost`
//! (compute spent and what the GPU kernels would cost on a hardware GPU). Beside them: [`data`]
//! (synthetic scenes, the built-in backbone, Argoverse 2), `demo` (the demo's runs, table and
//! pictures), `rng` (a value-stable random generator). The modules without a link are the
//! engine's internals: public for the binary, the Python package, the tests and the benchmarks,
//! hidden from these docs and free to change.
//!
//! Cargo features: `gpu` (the wgpu path; without it `Device::Gpu` is an error and `auto` is the
//! CPU) and `cli` (the demo's pictures and progress bars and the `smartrefine` binary's argument
//! parsing), both on by default; an embedder that needs neither builds with
//! `default-features = false`.

#![warn(missing_docs)]

#[doc(hidden)]
pub mod cpu;
pub mod data;
#[cfg(feature = "cli")]
#[doc(hidden)]
pub mod demo;
#[doc(hidden)]
pub mod engine;
#[doc(hidden)]
pub mod error;
#[doc(hidden)]
pub mod flops;
#[doc(hidden)]
pub mod fused;
#[doc(hidden)]
pub mod geometry;
#[cfg(feature = "gpu")]
#[doc(hidden)]
pub mod gpu;
#[doc(hidden)]
pub mod gpu_cost;
pub mod metrics;
pub mod model;
#[doc(hidden)]
pub mod rng;
pub mod scene;
pub mod schedule;
#[doc(hidden)]
pub mod tensor_file;
#[doc(hidden)]
pub mod tensor_stream;

#[cfg(feature = "gpu")]
pub use engine::auto_adapter;
pub use engine::{Device, Engine, EngineBuilder, adapters};
pub use error::{Error, ParseError, Result};
pub use model::{ModelConfig, Weights};
pub use scene::{RefineOutput, SceneBatch, SceneFile, read_batch, write_batch};
pub use schedule::{BudgetSplit, Policy, ScoreReduce};
pub use tensor_file::FileError;
