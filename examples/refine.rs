//! The README's Rust example: refine a scene batch on the CPU with the default adaptive policy
//! (Algorithm 1); print the mean iterations and minFDE before and after.
//! `cargo run --release --example refine -- [WEIGHTS SCENES]`, by default the eight
//! Argoverse-1-shaped fixture scenes and their weights from tests/fixtures.

use std::path::PathBuf;

use smartrefine::metrics::evaluate;
use smartrefine::{Device, Engine, Error, Policy, Weights, read_batch};

fn main() -> Result<(), Error> {
    let [weights, scenes] = weights_and_scenes();
    let weights = Weights::load(&weights)?;
    let scenes = read_batch(&scenes)?;
    let mut engine = Engine::new(weights, Device::Cpu)?;
    let policy = Policy::default_adaptive(engine.config().iterations);
    let refined = engine.refine(&scenes, &policy)?;
    let before = evaluate(&scenes, &scenes.traj, None)?.min_fde;
    let after = evaluate(&scenes, &refined.traj, Some(&refined.pi))?.min_fde;
    let mean = refined.iterations.iter().sum::<i32>() as f64 / refined.iterations.len() as f64;
    println!("{}: {mean:.2} iterations on average", engine.describe());
    println!("minFDE {before:.3} -> {after:.3} m");
    Ok(())
}

/// The weight and scene files the command line names, else the argo1 fixtures.
fn weights_and_scenes() -> [PathBuf; 2] {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let weights = args.next();
    let scenes = args.next();
    [
        weights.unwrap_or_else(|| fixtures.join("argo1.weights.safetensors")),
        scenes.unwrap_or_else(|| fixtures.join("argo1.scenes.safetensors")),
    ]
}
