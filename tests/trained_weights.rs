//! The shipped trained weights (`weights/argo1-synth.safetensors`, `weights/av2-synth.safetensors`):
//! they load with the configuration their names promise, say they were trained, and on a fixed
//! synthetic set that no training run saw they make the backbone's predictions better; adaptive
//! refinement gets most of that for fewer iterations than the fixed schedule.
//!
//! The margins are measured values with slack. Measured on this set (200 scenes of seed 31 per
//! config, fused CPU path): argo1 minFDE 1.3484 -> 0.9937 with 5 fixed iterations (ratio 0.737),
//! 0.9956 adaptive (0.738) with 4.765 mean iterations; av2 6.5740 -> 4.4991 (0.684), 4.5110
//! adaptive (0.686) with 4.640 mean iterations.

use std::path::{Path, PathBuf};

use smartrefine::data::synth::SynthConfig;
use smartrefine::data::synthetic_set;
use smartrefine::engine::{Device, Engine};
use smartrefine::metrics::evaluate;
use smartrefine::model::Weights;
use smartrefine::schedule::Policy;
use smartrefine::tensor_file::TensorFile;

/// The test set: a seed used by no training, validation or results run.
const SEED: u64 = 31;
const SCENES: usize = 200;

/// What the weights must achieve on the test set.
struct Margins {
    /// Fixed I iterations: minFDE at most this fraction of the backbone's.
    fixed_fde_ratio: f64,
    /// Adaptive at the default threshold: minFDE at most this fraction of the backbone's ...
    adaptive_fde_ratio: f64,
    /// ... with mean iterations at most this fraction of I.
    adaptive_iteration_ratio: f64,
}

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("weights")
        .join(name)
}

fn check(preset: SynthConfig, segments: usize, margins: Margins) {
    let path = shipped(&format!("{preset}-synth.safetensors"));
    let file = TensorFile::open(&path).unwrap();
    let meta = file.metadata();
    assert_eq!(meta.get("trained").map(String::as_str), Some("true"));
    assert_eq!(meta.get("config").map(String::as_str), Some(preset.name));
    for seed_key in ["train_seed", "val_seed"] {
        let used: u64 = meta[seed_key].parse().unwrap();
        assert_ne!(used, SEED, "{seed_key}: the test set must be held out");
    }
    let weights = Weights::load(&path).unwrap();
    let c = weights.config.clone();
    assert_eq!(
        (c.future_steps, c.segments, c.iterations, c.embed_dim),
        (preset.future_steps, segments, 5, 128)
    );
    let set = synthetic_set(preset, SCENES, SEED);
    let mut engine = Engine::new(weights, Device::Cpu).unwrap();
    let backbone = evaluate(&set.batch, &set.batch.traj, None).unwrap();

    let fixed = engine
        .refine(&set.batch, &Policy::fixed(c.iterations))
        .unwrap();
    assert!(fixed.iterations.iter().all(|&n| n as usize == c.iterations));
    let fixed_metrics = evaluate(&set.batch, &fixed.traj, Some(&fixed.pi)).unwrap();

    let policy = Policy::default_adaptive(c.iterations);
    let adaptive = engine.refine(&set.batch, &policy).unwrap();
    let adaptive_metrics = evaluate(&set.batch, &adaptive.traj, Some(&adaptive.pi)).unwrap();
    let mean_iterations = adaptive
        .iterations
        .iter()
        .map(|&n| f64::from(n))
        .sum::<f64>()
        / SCENES as f64;

    let report = format!(
        "{preset}: backbone minFDE {:.4}, fixed {} {:.4} (ratio {:.4}), adaptive {:.4} (ratio {:.4}) \
         with {mean_iterations:.3} mean iterations",
        backbone.min_fde,
        c.iterations,
        fixed_metrics.min_fde,
        fixed_metrics.min_fde / backbone.min_fde,
        adaptive_metrics.min_fde,
        adaptive_metrics.min_fde / backbone.min_fde,
    );
    println!("{report}");
    assert!(
        fixed_metrics.min_fde <= margins.fixed_fde_ratio * backbone.min_fde,
        "fixed refinement does not cut minFDE enough: {report}"
    );
    assert!(
        fixed_metrics.min_ade < backbone.min_ade,
        "fixed refinement makes minADE worse: {report}"
    );
    assert!(
        adaptive_metrics.min_fde <= margins.adaptive_fde_ratio * backbone.min_fde,
        "adaptive refinement does not cut minFDE enough: {report}"
    );
    assert!(
        mean_iterations <= margins.adaptive_iteration_ratio * c.iterations as f64,
        "adaptive refinement does not save iterations: {report}"
    );
}

#[test]
fn argo1_weights_refine_held_out_scenes() {
    check(
        SynthConfig::ARGO1,
        2,
        Margins {
            fixed_fde_ratio: 0.80,
            adaptive_fde_ratio: 0.80,
            adaptive_iteration_ratio: 0.98,
        },
    );
}

#[test]
fn av2_weights_refine_held_out_scenes() {
    check(
        SynthConfig::AV2,
        4,
        Margins {
            fixed_fde_ratio: 0.75,
            adaptive_fde_ratio: 0.75,
            adaptive_iteration_ratio: 0.98,
        },
    );
}
