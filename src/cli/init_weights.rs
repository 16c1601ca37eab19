//! `smartrefine init-weights`: a fresh, untrained model initialised as the official code
//! initialises it (see `Weights::initialised`), written atomically with its provenance.

use std::path::PathBuf;

use clap::Args;
use smartrefine::Result;
use smartrefine::data::synth::SynthConfig;
use smartrefine::model::{ModelFamily, Weights, untrained_file};

#[derive(Args)]
pub struct InitWeightsArgs {
    /// Preset: argo1 (T = 30, N = 2) or av2 (T = 60, N = 4); D = 128, I = 5.
    #[arg(long, default_value_t = SynthConfig::ARGO1)]
    config: SynthConfig,
    /// Model family: official (SmartRefine) or joint (with interaction blocks, docs/joint.md).
    #[arg(long, default_value = "official", value_parser = parse_family)]
    model: ModelFamily,
    /// Seed of the initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output weight file (safetensors).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: InitWeightsArgs) -> Result<()> {
    let config = args.config.model_config();
    let weights = Weights::initialised_of(config, args.model, args.seed);
    untrained_file(&weights, args.config.name, args.seed).write_atomic(&args.out)?;
    let family = match args.model {
        ModelFamily::Official => String::new(),
        family => format!(" {family}"),
    };
    println!(
        "untrained {}{family} weights ({} parameters, seed {}) -> {}",
        args.config,
        weights.parameter_count(),
        args.seed,
        args.out.display()
    );
    Ok(())
}

fn parse_family(text: &str) -> std::result::Result<ModelFamily, String> {
    ModelFamily::parse(text)
        .ok_or_else(|| format!("unknown model `{text}` (expected official or joint)"))
}
