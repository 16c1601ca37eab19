//! `smartrefine synth`: a synthetic scene batch (maps, driven histories and futures, the
//! built-in backbone's proposals, features and probabilities), written atomically.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use smartrefine::Result;
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::data::{synthetic_set_with, traffic_set};
use smartrefine::demo::bar;
use smartrefine::scene::write_batch;

#[derive(Args)]
pub struct SynthArgs {
    /// Horizon preset: argo1 (2 s history, 3 s future) or av2 (5 s, 6 s).
    #[arg(long, default_value_t = SynthConfig::ARGO1)]
    config: SynthConfig,
    /// Number of scenes.
    #[arg(long)]
    scenes: usize,
    /// Seed of the set: the same seed gives the same scenes on every platform.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The built-in backbone that proposes: lanes (follows the lane graph) or kinematic
    /// (ignores the map).
    #[arg(long, default_value_t = Backbone::Lanes)]
    backbone: Backbone,
    /// Agents per scene, N or a range MIN-MAX drawn per scene: several drivers on one map who
    /// follow, give way and wait for gaps, each with its own proposals (a multi-agent batch).
    /// Without it, one agent per scene (a batch without `agent_offsets`).
    #[arg(long)]
    agents: Option<AgentCount>,
    /// Output scene batch (safetensors); written only when the run succeeds.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: SynthArgs) -> Result<()> {
    let started = Instant::now();
    let progress = bar(
        std::io::stderr().is_terminal(),
        args.scenes as u64,
        "generating scenes",
    );
    let mut report = |n: usize| progress.set_position(n as u64);
    let batch = match args.agents {
        None => {
            let set = synthetic_set_with(
                args.config,
                args.scenes,
                args.seed,
                args.backbone,
                &mut report,
            );
            set.batch
        }
        Some(agents) => {
            let c = args.config;
            traffic_set(
                c,
                args.scenes,
                args.seed,
                agents,
                args.backbone,
                &mut report,
            )
            .batch
        }
    };
    progress.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    write_batch(&batch, &args.out)?;
    let c = args.config;
    let agents = if args.agents.is_some() {
        format!(
            ", {} agents ({:.0} agents/s)",
            batch.agents(),
            batch.agents() as f64 / seconds.max(1e-9)
        )
    } else {
        String::new()
    };
    println!(
        "{} scenes ({c}: H = {}, T = {}, K = {}, D = {}, {} backbone){agents}, {:.0} lane points \
         per scene, generated in {:.2} s ({:.0} scenes/s) -> {}",
        batch.scenes(),
        c.history_steps,
        c.future_steps,
        batch.modes,
        batch.embed_dim,
        args.backbone,
        batch.lanes.len() as f64 / batch.scenes().max(1) as f64,
        seconds,
        batch.scenes() as f64 / seconds.max(1e-9),
        args.out.display()
    );
    Ok(())
}
