//! `smartrefine av2-submit`: refined trajectories (or a batch's own proposals) as an Argoverse 2
//! motion-forecasting challenge submission (parquet, world coordinates, probabilities
//! `softmax(pi)`); for a multi-agent batch (`av2 --agents scored`), the multi-agent protocol:
//! K worlds per scenario, ordered by the focal agent's probabilities (`submission.rs`). Reads a
//! chunk of scenes at a time and writes one row group per chunk; the file appears only when
//! every chunk succeeded.

use std::path::PathBuf;

use clap::Args;
use smartrefine::data::av2::submission::{SubmissionWriter, mode_probabilities};
use smartrefine::scene::DEFAULT_CHUNK;
use smartrefine::tensor_file::AtomicFile;
use smartrefine::{Error, Result};

use super::{open_inputs, prediction_chunk, progress};

#[derive(Args)]
pub struct Av2SubmitArgs {
    /// Scene batch written by `smartrefine av2` (it carries the scenario and track ids), or its
    /// shards (a folder, a glob, several files): one submission over all of them.
    #[arg(long, num_args = 1.., required = true)]
    scenes: Vec<PathBuf>,
    /// Output of `smartrefine refine` on that batch (for shards: the folder it wrote); without
    /// it, the batch's own proposals and probabilities are submitted.
    #[arg(long)]
    pred: Option<PathBuf>,
    /// Submission file (parquet).
    #[arg(long)]
    out: PathBuf,
    /// Scenes read at a time (the rows do not depend on it).
    #[arg(long, default_value_t = DEFAULT_CHUNK as u64, value_parser = clap::value_parser!(u64).range(1..))]
    chunk: u64,
}

pub fn run(args: Av2SubmitArgs) -> Result<()> {
    let inputs = open_inputs(&args.scenes, args.pred.as_deref())?;
    let mut out = AtomicFile::create(&args.out)?;
    let mut writer = SubmissionWriter::new(out.file())?;
    let total: usize = inputs.iter().map(|(file, _)| file.scenes()).sum();
    let bar = progress(total as u64, "submitting");
    let (mut modes, mut steps) = (0, 0);
    for (file, pred) in &inputs {
        for range in file.chunks(args.chunk as usize) {
            let batch = file.chunk(range.clone())?;
            (modes, steps) = (batch.modes, batch.steps);
            let (traj, logits) = match pred {
                Some((pred, path)) => {
                    let refined = prediction_chunk(pred, path, file, range.clone(), &batch)?;
                    (refined.traj, Some(refined.pi))
                }
                None => (batch.traj.clone(), None),
            };
            let probabilities = mode_probabilities(&batch, logits.as_deref());
            writer
                .append(&batch, &traj, &probabilities)
                .map_err(|e| Error::Input(format!("{}: {e}", file.label())))?;
            bar.inc(range.len() as u64);
        }
    }
    let (scenarios, rows) = (writer.scenarios, writer.rows);
    writer.finish()?;
    out.commit()?;
    bar.finish_and_clear();
    println!(
        "{scenarios} scenarios, {rows} rows ({modes} modes of {steps} steps each, world coordinates) -> {}",
        args.out.display()
    );
    Ok(())
}
