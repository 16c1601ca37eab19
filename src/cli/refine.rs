//! `smartrefine refine`: a scene batch in, refined trajectories out. The file is read in groups
//! of scenes (at most `--chunk`), refined through a pool whose steps hold about `--pool` agents,
//! later groups started beside earlier ones as their agents stop (docs/scheduling.md,
//! "Continuous batching"; `--pool 0`: chunk by chunk), and the output is written group by group
//! into its final layout, so memory stays bounded however large the file; the output appears
//! only when every group succeeded. Shards (a folder, a glob, several files) give one output each,
//! under the same name in the `--out` folder.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use smartrefine::engine::Engine;
use smartrefine::model::ModelConfig;
use smartrefine::model::Weights;
use smartrefine::scene::RefineOutput;
use smartrefine::scene::{
    DEFAULT_CHUNK, OutputWriter, SceneFile, ShardEntry, ShardIndex, output_in, scene_inputs,
};
use smartrefine::schedule::{Policy, Pooling};
use smartrefine::{Error, Result};

use super::{EngineArgs, PolicyArgs, progress};

#[derive(Args)]
pub struct RefineArgs {
    #[command(flatten)]
    engine: EngineArgs,
    /// Scene batch (safetensors), or shards: a folder of them, a glob, several files.
    #[arg(long, num_args = 1.., required = true)]
    scenes: Vec<PathBuf>,
    /// Output file (safetensors), or for shards a folder that gets one output per shard (and
    /// an index); each file is written only when its run succeeds.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    policy: PolicyArgs,
    /// Scenes read and refined at a time. Without --budget the output does not depend on it;
    /// with --budget each chunk is a batch the budget is shared in.
    #[arg(long, default_value_t = DEFAULT_CHUNK as u64, value_parser = clap::value_parser!(u64).range(1..))]
    chunk: u64,
    /// Continuous batching: each iteration runs about this many agents, the next scenes of the
    /// file started beside the running ones as they stop (docs/scheduling.md, "Continuous
    /// batching"); 0: chunk by chunk. The output does not depend on it (every path pools).
    #[arg(long, default_value_t = DEFAULT_POOL_WIDTH as u64)]
    pool: u64,
    /// Say which device ran and how the scenes were scheduled.
    #[arg(short, long)]
    verbose: bool,
}

/// What refining some files did.
/// `--pool`'s default: the agents one pooled step aims at.
const DEFAULT_POOL_WIDTH: usize = 256;

/// Scenes a group holds without a budget: an eighth of the width (at most `--chunk`), so that
/// a step overshoots the width by little; with a budget a group is a chunk, the budget's batch.
fn group_scenes(policy: &Policy, chunk: usize, width: usize) -> usize {
    match (policy.budget, width) {
        (Some(_), _) | (None, 0) => chunk,
        (None, w) => w.div_ceil(8).clamp(1, chunk),
    }
}

#[derive(Default)]
struct Tally {
    scenes: usize,
    agents: usize,
    iterations: i64,
    skipped: usize,
    allowed: u64,
    refining: Duration,
    /// Iteration steps (backend calls).
    steps: u64,
    histogram: Vec<usize>,
}

pub fn run(args: RefineArgs) -> Result<()> {
    let weights = Weights::load(&args.engine.weights)?;
    let inputs = scene_inputs(&args.scenes)?;
    let sharded = inputs.len() > 1 || args.scenes.iter().any(|p| p.is_dir());
    let policy = args.policy.policy(weights.config.iterations)?;
    let config = weights.config.clone();
    let files = inputs
        .iter()
        .map(|p| SceneFile::open(p))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let total: usize = files.iter().map(SceneFile::scenes).sum();
    let mut engine = Engine::builder()
        .device(args.engine.device)
        .expected_scenes(total)
        .build(weights)?;
    if args.verbose {
        eprintln!("device: {}", engine.describe());
    }
    let mut tally = Tally {
        histogram: vec![0; policy.max_iterations + 1],
        ..Tally::default()
    };
    let bar = progress(total as u64, "refining");
    let mut index = ShardIndex::default();
    if sharded {
        std::fs::create_dir_all(&args.out)
            .map_err(|e| Error::Input(format!("{}: cannot create: {e}", args.out.display())))?;
    }
    for (input, file) in inputs.iter().zip(&files) {
        let out = if sharded {
            output_in(&args.out, input)
        } else {
            args.out.clone()
        };
        // A path that does not pool reads chunks, as with --pool 0.
        let width = if engine.pools() {
            args.pool as usize
        } else {
            0
        };
        let setup = (&config, &policy, args.chunk as usize, width);
        refine_file(&mut engine, file, &out, setup, &mut tally, &|n| bar.inc(n))?;
        index.shards.push(ShardEntry {
            file: out.file_name().unwrap_or_default().to_string_lossy().into(),
            scenes: file.scenes(),
        });
        index.scenes += file.scenes();
    }
    if sharded {
        index.write(&args.out)?;
    }
    bar.finish_and_clear();
    let s = tally.scenes;
    let budget = match policy.budget {
        Some(b) => format!(
            " (budget {b}: {} of {} agent-iterations)",
            tally.iterations, tally.allowed
        ),
        None => String::new(),
    };
    let shards = if sharded {
        format!(" in {} shards", inputs.len())
    } else {
        String::new()
    };
    let a = tally.agents;
    let agents = if a == s {
        String::new()
    } else {
        format!(" ({a} agents)")
    };
    println!(
        "refined {s} scenes{agents}{shards}: {:.2} iterations on average per agent{budget}, {} \
         agents skipped, {:.1} ms -> {}",
        if a > 0 {
            tally.iterations as f64 / a as f64
        } else {
            0.0
        },
        tally.skipped,
        tally.refining.as_secs_f64() * 1e3,
        args.out.display()
    );
    if args.verbose {
        eprintln!(
            "agents by iterations run (0..={}): {:?}; {} iteration steps ({})",
            policy.max_iterations,
            tally.histogram,
            tally.steps,
            if args.pool > 0 && engine.pools() {
                format!("pooled, about {} agents each", args.pool)
            } else {
                "chunk by chunk".into()
            }
        );
    }
    Ok(())
}

/// Refines every scene of `file` into `out`, group by group (`group_scenes`), pooled.
fn refine_file(
    engine: &mut Engine,
    file: &SceneFile,
    out: &Path,
    (config, policy, chunk, width): (&ModelConfig, &Policy, usize, usize),
    tally: &mut Tally,
    done: &(dyn Fn(u64) + Sync),
) -> Result<()> {
    let s = file.scenes();
    // One output row per agent.
    let mut writer = OutputWriter::create(
        out,
        file.agents(),
        file.modes(),
        file.steps(),
        config.segments,
        policy.max_iterations,
    )?;
    let mut reading = Duration::ZERO;
    let mut writing = Duration::ZERO;
    let mut groups = file
        .chunks(group_scenes(policy, chunk, width))
        .map(|range| -> Result<_> {
            let started = Instant::now();
            let batch = file.chunk(range)?;
            batch
                .check_model(config)
                .map_err(|p| p.in_file(file.label()))?;
            reading += started.elapsed();
            Ok(batch)
        });
    let mut sink = |batch: &smartrefine::scene::SceneBatch, refined: RefineOutput| -> Result<()> {
        let started = Instant::now();
        writer.append(&refined)?;
        tally.iterations += refined
            .iterations
            .iter()
            .map(|&i| i64::from(i))
            .sum::<i64>();
        tally.skipped += refined.iterations.iter().filter(|&&i| i == 0).count();
        tally.allowed += policy.total_budget(batch.agents()).unwrap_or(0);
        for &i in &refined.iterations {
            tally.histogram[i as usize] += 1;
        }
        done(batch.scenes() as u64);
        writing += started.elapsed();
        Ok(())
    };
    let pooling = Pooling {
        width,
        record: false,
    };
    let started = Instant::now();
    let stats = engine.refine_pooled(&mut groups, pooling, policy, &mut sink)?;
    let elapsed = started.elapsed();
    tally.refining += elapsed.saturating_sub(reading + writing);
    tally.steps += stats.steps;
    tally.scenes += s;
    tally.agents += file.agents();
    writer.finish()?;
    Ok(())
}
