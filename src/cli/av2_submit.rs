//! `smartrefine av2-submit`: refined trajectories (or a batch's own proposals) as an Argoverse 2
//! motion-forecasting challenge submission (parquet, world coordinates, probabilities
//! `softmax(pi)`), written atomically.

use std::path::PathBuf;

use clap::Args;
use smartrefine::data::av2::submission::{mode_probabilities, submission};
use smartrefine::scene::read_batch;

use super::read_prediction;
use smartrefine::tensor_file::write_atomic;
use smartrefine::{Error, Result};

#[derive(Args)]
pub struct Av2SubmitArgs {
    /// Scene batch written by `smartrefine av2` (it carries the scenario and track ids).
    #[arg(long)]
    scenes: PathBuf,
    /// Output of `smartrefine refine` on that batch; without it, the batch's own proposals and
    /// probabilities are submitted.
    #[arg(long)]
    pred: Option<PathBuf>,
    /// Submission file (parquet).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Av2SubmitArgs) -> Result<()> {
    let batch = read_batch(&args.scenes)?;
    let (traj, logits) = match &args.pred {
        None => (batch.traj.clone(), None),
        Some(path) => {
            let pred = read_prediction(path, &batch)?;
            (pred.traj, Some(pred.pi))
        }
    };
    let probabilities = mode_probabilities(&batch, logits.as_deref());
    let sub = submission(&batch, &traj, &probabilities)
        .map_err(|e| Error::Input(format!("{}: {e}", args.scenes.display())))?;
    write_atomic(&args.out, &sub.bytes)?;
    println!(
        "{} scenarios, {} rows ({} modes of {} steps each, world coordinates) -> {}",
        sub.scenarios,
        sub.rows,
        batch.modes,
        batch.steps,
        args.out.display()
    );
    Ok(())
}
