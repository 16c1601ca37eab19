//! `smartrefine info`: the compute adapters found and which one `--device auto` takes, and what
//! a weight file holds.

use std::path::PathBuf;

use clap::Args;
use smartrefine::Result;
#[cfg(feature = "gpu")]
use smartrefine::engine::auto_adapter;
#[cfg(feature = "gpu")]
use smartrefine::gpu::adapter;
use smartrefine::model::Weights;

#[derive(Args)]
pub struct InfoArgs {
    /// Weight file to describe.
    #[arg(long)]
    weights: Option<PathBuf>,
}

pub fn run(args: InfoArgs) -> Result<()> {
    print_devices();
    if let Some(path) = &args.weights {
        let w = Weights::load(path)?;
        let c = &w.config;
        println!("weights          {}", path.display());
        println!("model            {}", w.family());
        println!("embedding D      {}", c.embed_dim);
        println!("future steps T   {}", c.future_steps);
        println!(
            "segments N       {} (anchors at steps {:?})",
            c.segments,
            (0..c.segments)
                .map(|s| c.segment_end(s))
                .collect::<Vec<_>>()
        );
        println!("iterations I     {}", c.iterations);
        println!("heads            {}", c.num_heads);
        if let Some(k) = c.num_modes {
            println!("modes K          {k}");
        }
        println!(
            "radius           r_lo {} m, r_hi {} m, decay {}",
            c.r_lo, c.r_hi, c.radius_decay
        );
        println!("parameters       {}", w.parameter_count());
    }
    Ok(())
}

#[cfg(not(feature = "gpu"))]
fn print_devices() {
    println!("adapters         none (this build has no GPU path: the `gpu` feature is off)");
    println!("device auto      cpu");
}

#[cfg(feature = "gpu")]
fn print_devices() {
    let found = adapter::list();
    if found.is_empty() {
        println!("adapters         none (WGPU_BACKEND selects vulkan, gl, metal or dx12)");
    }
    for (i, a) in found.iter().enumerate() {
        let label = if i == 0 { "adapters" } else { "" };
        println!("{label:<16} {a}");
    }
    match auto_adapter() {
        Some(a) => println!("device auto      gpu: {a}"),
        None => println!("device auto      cpu (no hardware GPU adapter)"),
    }
    match adapter::choose(&found, adapter::AdapterRequirement::Any) {
        Some(i) => println!("device gpu       {}", found[i]),
        None => println!("device gpu       unavailable (no adapter)"),
    }
}
