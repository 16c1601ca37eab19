//! `smartrefine init-weights`: a fresh, untrained model initialised as the official code
//! initialises it (see `Weights::initialised`), written atomically with its provenance.

use std::path::PathBuf;

use clap::Args;
use smartrefine::Result;
use smartrefine::data::synth::SynthConfig;
use smartrefine::model::{Weights, untrained_file};

#[derive(Args)]
pub struct InitWeightsArgs {
    /// Preset: argo1 (T = 30, N = 2) or av2 (T = 60, N = 4); D = 128, I = 5.
    #[arg(long, default_value_t = SynthConfig::ARGO1)]
    config: SynthConfig,
    /// Seed of the initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output weight file (safetensors).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: InitWeightsArgs) -> Result<()> {
    let config = args.config.model_config();
    let weights = Weights::initialised(config, args.seed);
    untrained_file(&weights, args.config.name, args.seed).write_atomic(&args.out)?;
    println!(
        "untrained {} weights ({} parameters, seed {}) -> {}",
        args.config,
        weights.parameter_count(),
        args.seed,
        args.out.display()
    );
    Ok(())
}
