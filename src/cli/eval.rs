//! `smartrefine eval`: minADE, minFDE, MR, brier-minFDE and smoothness of predictions or
//! proposals (per agent, averaged over agents), the smoothness of the ground truth, and for
//! multi-agent batches the joint metrics of the Argoverse 2 multi-agent track (avgMinFDE,
//! avgMinADE, actorMR, avgBrierMinFDE, the actor collision rate). Reads the scene file (and the predictions)
//! a chunk of scenes at a time; the metrics are exactly those of one pass over the whole file.

use std::path::PathBuf;

use clap::Args;
use smartrefine::metrics::{JointSum, MetricsSum};
use smartrefine::scene::DEFAULT_CHUNK;
use smartrefine::{Error, Result};

use super::{open_inputs, prediction_chunk, progress};

#[derive(Args)]
pub struct EvalArgs {
    /// Scene batch with ground truth (`gt`, optionally `gt_valid`), or shards (a folder, a
    /// glob, several files), scored together.
    #[arg(long, num_args = 1.., required = true)]
    scenes: Vec<PathBuf>,
    /// Output of `smartrefine refine` (for shards: the folder it wrote); without it, the
    /// batch's own proposals are scored.
    #[arg(long)]
    pred: Option<PathBuf>,
    /// Scenes read at a time (the metrics do not depend on it).
    #[arg(long, default_value_t = DEFAULT_CHUNK as u64, value_parser = clap::value_parser!(u64).range(1..))]
    chunk: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let inputs = open_inputs(&args.scenes, args.pred.as_deref())?;
    let total: usize = inputs.iter().map(|(file, _)| file.scenes()).sum();
    let bar = progress(total as u64, "scoring");
    let mut sum = MetricsSum::default();
    let mut joint = JointSum::default();
    let mut multi_agent = false;
    for (file, pred) in &inputs {
        if !file.contains_gt() {
            return Err(Error::Input(format!(
                "{}: has no `gt` tensor, so there is nothing to score against",
                file.label()
            )));
        }
        for range in file.chunks(args.chunk as usize) {
            let batch = file.chunk(range.clone())?;
            match pred {
                Some((pred, path)) => {
                    let out = prediction_chunk(pred, path, file, range.clone(), &batch)?;
                    sum.add(&batch, &out.traj, Some(&out.pi))?;
                    joint.add_batch(&batch, &out.traj, Some(&out.pi))?;
                }
                None => {
                    sum.add(&batch, &batch.traj, None)?;
                    joint.add_batch(&batch, &batch.traj, None)?;
                }
            }
            multi_agent |= batch.is_multi_agent();
            sum.add_truth(&batch);
            bar.inc(range.len() as u64);
        }
    }
    bar.finish_and_clear();
    let metrics = sum.metrics();
    let truth = sum.truth_smoothness();
    let j = joint.metrics();
    if args.json {
        let report = serde_json::json!({
            "scenes": j.scenes,
            "agents": metrics.scenes,
            "minADE": metrics.min_ade,
            "minFDE": metrics.min_fde,
            "MR": metrics.miss_rate,
            "brier_minFDE": metrics.brier_min_fde,
            "smoothness": metrics.smoothness,
            "smoothness_gt": truth,
            "avgMinFDE": j.avg_min_fde,
            "avgMinADE": j.avg_min_ade,
            "actorMR": j.actor_miss_rate,
            "avgBrierMinFDE": j.avg_brier_min_fde,
            "actor_collision_rate": j.actor_collision_rate,
        });
        println!("{report}");
    } else {
        println!("scenes        {} ({} agents)", j.scenes, metrics.scenes);
        println!("minADE        {:.4} m", metrics.min_ade);
        println!("minFDE        {:.4} m", metrics.min_fde);
        println!("MR (>2 m)     {:.4}", metrics.miss_rate);
        println!("brier-minFDE  {:.4}", metrics.brier_min_fde);
        println!("smoothness    {:.4} m", metrics.smoothness);
        if let Some(g) = truth {
            println!("  (gt)        {g:.4} m");
        }
        if multi_agent {
            println!("joint, over each scene's worlds (world k: every agent's mode k):");
            println!("avgMinFDE     {:.4} m", j.avg_min_fde);
            println!("avgMinADE     {:.4} m", j.avg_min_ade);
            println!("actorMR       {:.4}", j.actor_miss_rate);
            println!("avgBrierMinFDE {:.4}", j.avg_brier_min_fde);
            println!(
                "collisions    {:.4} of agents (within 1 m of another in the best world)",
                j.actor_collision_rate
            );
        }
    }
    Ok(())
}
