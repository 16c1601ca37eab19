//! The integration tests in one binary (one link of the engine with wgpu and parquet), a module
//! a subject; `cargo test --release --test it MODULE::` runs one. The GPU parity, limits and
//! sweep tests keep binaries of their own, which CI runs again on other adapters.

#[path = "../common/mod.rs"]
mod common;
#[path = "../gpu_common/mod.rs"]
mod gpu_common;

mod av2;
mod av2_agents;
mod backbone;
mod budget;
mod calibrated_weights;
mod cli_errors;
mod cpu_adaptive;
mod cpu_parity;
mod demo;
mod docs;
mod fused_parity;
mod joint;
mod joint_parity;
mod multi_agent;
mod pool;
mod shipped_weights;
mod stop_rule;
mod streaming;
mod synth;
mod trained_weights;
mod unseen_parity;
mod weights;
