//! Subcommands of the `smartrefine` binary; each lives in its own file.

mod av2;
mod av2_submit;
mod bench;
mod demo;
mod eval;
mod info;
mod init_weights;
mod refine;
mod synth;

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};
use smartrefine::engine::Device;
use smartrefine::scene::{
    OutputFile, RefineOutput, SceneBatch, SceneFile, output_in, scene_inputs,
};
use smartrefine::schedule::{
    AgentReduce, BudgetSplit, DEFAULT_AGENT_REDUCE, DEFAULT_REDUCE, DEFAULT_SPLIT, DEFAULT_STOP,
    DEFAULT_THRESHOLD, Policy, ScoreReduce, StopRule,
};
use smartrefine::{Error, Result};

#[derive(Parser)]
#[command(
    name = "smartrefine",
    version,
    about = "SmartRefine trajectory refinement, exact and adaptive"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole system on synthetic scenes: table and pictures (start here).
    Demo(demo::DemoArgs),
    /// Generate a synthetic scene batch with the built-in backbone's proposals.
    Synth(synth::SynthArgs),
    /// Write fresh, untrained weights initialised as the official code initialises them.
    InitWeights(init_weights::InitWeightsArgs),
    /// Print a weight file's configuration and parameter count.
    Info(info::InfoArgs),
    /// Refine the proposals of a scene batch.
    Refine(refine::RefineArgs),
    /// Score predictions (or the batch's own proposals) against the ground truth.
    Eval(eval::EvalArgs),
    /// Measure throughput and FLOPs of refining a scene file.
    Bench(bench::BenchArgs),
    /// Read Argoverse 2 scenarios and maps into a scene batch with the built-in backbone's proposals.
    Av2(av2::Av2Args),
    /// Write refined Argoverse 2 predictions as a motion-forecasting challenge submission.
    Av2Submit(av2_submit::Av2SubmitArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Refine(a) => refine::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Synth(a) => synth::run(a),
        Command::InitWeights(a) => init_weights::run(a),
        Command::Av2(a) => av2::run(a),
        Command::Av2Submit(a) => av2_submit::run(a),
    }
}

/// The adaptive-refinement options every command that refines shares.
#[derive(Args, Clone)]
pub struct PolicyArgs {
    /// Skip a scene whose initial quality score is above this.
    #[arg(long, default_value_t = DEFAULT_THRESHOLD)]
    pub threshold: f32,
    /// Iterations at most (default: the iterations the weights were trained with).
    #[arg(long)]
    pub max_iterations: Option<usize>,
    /// Run every iteration on every scene, as the official code does (a --budget still
    /// applies).
    #[arg(long)]
    pub fixed: bool,
    /// How a scene's per-mode scores become one: mean, max, min, top (the most probable mode's)
    /// or weighted (probability-weighted mean).
    #[arg(long, default_value_t = DEFAULT_REDUCE)]
    pub score_reduce: ScoreReduce,
    /// At most B iterations per scene on average over a batch (floor(B x S) in all); each round
    /// refines the lowest-scored running scenes its share of the budget pays for.
    #[arg(long, allow_negative_numbers = true)]
    pub budget: Option<f32>,
    /// How a budget is shared out over the rounds: paced, even or greedy
    /// (docs/scheduling.md).
    #[arg(long, default_value_t = DEFAULT_SPLIT)]
    pub budget_split: BudgetSplit,
    /// When a running scene stops: fall (the paper's: as soon as its score falls) or
    /// plateau:M (unless its score rose by at least M).
    #[arg(long, default_value_t = DEFAULT_STOP)]
    pub stop_rule: StopRule,
    /// With joint weights: how a scene's agents' scores become one (mean, min or max), as a
    /// scene's agents are refined together or not at all.
    #[arg(long, default_value_t = DEFAULT_AGENT_REDUCE)]
    pub agent_reduce: AgentReduce,
}

impl PolicyArgs {
    /// The policy these options give, checked (a bad --budget is an error here).
    pub fn policy(&self, trained_iterations: usize) -> Result<Policy> {
        let policy = Policy {
            threshold: self.threshold,
            max_iterations: self.max_iterations.unwrap_or(trained_iterations),
            fixed: self.fixed,
            reduce: self.score_reduce,
            budget: self.budget,
            split: self.budget_split,
            stop: self.stop_rule,
            agents: self.agent_reduce,
        };
        policy
            .stop
            .check()
            .map_err(|e| Error::Input(format!("--stop-rule {}: {e}", self.stop_rule)))?;
        policy.check().map_err(|e| budget_hint(self.budget, e))?;
        Ok(policy)
    }
}

/// A policy error as the command line says it: the library's `budget B: ...` names the
/// option as it is typed, `--budget B: ...`.
pub fn budget_hint(budget: Option<f32>, e: Error) -> Error {
    match budget {
        Some(_) => Error::Input(format!("--{e}")),
        None => e,
    }
}

/// Weights and device, shared by every command that builds an engine.
#[derive(Args, Clone)]
pub struct EngineArgs {
    /// Weight file (safetensors, official parameter names).
    #[arg(long)]
    pub weights: PathBuf,
    /// Compute path: cpu (fused), reference (readable f64 reference), gpu, or auto.
    #[arg(long, default_value_t = Device::Auto)]
    pub device: Device,
}

/// A progress bar on standard error over `len` scenes, with their rate; hidden unless standard
/// error is a terminal.
pub fn progress(len: u64, message: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:32}] {pos}/{len} scenes, {per_sec}, {elapsed_precise} (eta {eta})",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message.to_string());
    bar
}

/// The scene files `scenes` names (a file, shards) each opened with its prediction: `pred` is
/// the `refine` output for a single file, or for shards the folder `refine` wrote one output per
/// shard into (`eval --pred`, `av2-submit --pred`). Each prediction must hold its file's S
/// scenes.
fn open_inputs(
    scenes: &[PathBuf],
    pred: Option<&Path>,
) -> Result<Vec<(SceneFile, Option<(OutputFile, PathBuf)>)>> {
    let inputs = scene_inputs(scenes)?;
    let sharded = inputs.len() > 1 || scenes.iter().any(|p| p.is_dir());
    inputs
        .iter()
        .map(|input| {
            let file = SceneFile::open(input)?;
            let pred = match pred {
                None => None,
                Some(p) => {
                    let path = if sharded {
                        output_in(p, input)
                    } else {
                        p.to_path_buf()
                    };
                    let out = OutputFile::open(&path)?;
                    if out.agents() != file.agents() {
                        return Err(Error::Input(format!(
                            "{}: holds A = {} agents, but the scene batch has A = {}",
                            path.display(),
                            out.agents(),
                            file.agents()
                        )));
                    }
                    Some((out, path))
                }
            };
            Ok((file, pred))
        })
        .collect()
}

/// The rows (agents) of the scenes `range` of `file`, read from an output opened by
/// `open_inputs`, as `batch` (that chunk of `file`): its K and T must be the batch's.
fn prediction_chunk(
    pred: &OutputFile,
    path: &Path,
    file: &SceneFile,
    range: std::ops::Range<usize>,
    batch: &SceneBatch,
) -> Result<RefineOutput> {
    let out = pred.chunk(file.agent_range(range))?;
    out.check_batch(batch)
        .map_err(|problem| Error::Input(format!("{}: {problem}", path.display())))?;
    Ok(out)
}
