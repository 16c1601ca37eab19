//! `smartrefine av2`: Argoverse 2 scenario folders into a scene batch with the built-in
//! backbone's proposals, the history, the ground truth where the future exists and every
//! scene's identity (written atomically): one agent per scene (the focal track, `--agents
//! focal`) or every scored agent of each scenario over its one map (`--agents scored`). A
//! folder that cannot be read is reported and skipped; the run fails only when no folder could
//! be read (or, with `--strict`, when any was skipped).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use smartrefine::data::av2::{
    Agents, Av2Error, av2_batch, av2_scored_batch, load_all, load_all_scored, scenario_dirs,
};
use smartrefine::data::backbone::Backbone;
use smartrefine::demo::bar;
use smartrefine::scene::{SceneBatch, ShardEntry, ShardIndex, shard_name, write_batch};
use smartrefine::{Error, Result};

#[derive(Args)]
pub struct Av2Args {
    /// Scenario folders, each holding scenario_<id>.parquet and log_map_archive_<id>.json.
    #[arg(long, num_args = 1.., required_unless_present = "root", conflicts_with = "root")]
    scenario: Vec<PathBuf>,
    /// A dataset split (e.g. val/): every sub-folder that holds a scenario, in name order.
    #[arg(long)]
    root: Option<PathBuf>,
    /// Output scene batch (safetensors), or with --shard-size a new folder of shards and their
    /// index; written only when at least one scenario was read.
    #[arg(long)]
    out: PathBuf,
    /// Write shards of at most this many scenes (numbered files and an `index.json` in the
    /// --out folder) instead of one batch: memory then holds one shard, whatever the dataset's
    /// size.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    shard_size: Option<u64>,
    /// Fail when any scenario is skipped.
    #[arg(long)]
    strict: bool,
    /// The built-in backbone that proposes: lanes (follows the map's lane graph) or kinematic
    /// (ignores the map).
    #[arg(long, default_value_t = Backbone::Lanes)]
    backbone: Backbone,
    /// Which agents of each scenario: focal (its focal track, one agent per scene) or scored
    /// (the focal track first, then every scored track valid at step 49, each with its own
    /// proposals, over the scene's one map).
    #[arg(long, default_value_t = Agents::Focal)]
    agents: Agents,
}

/// What reading a group of folders gave: the batch and what to say about it.
struct Read {
    batch: SceneBatch,
    skipped: Vec<(PathBuf, Av2Error)>,
    /// Agents with a future (scenes for `--agents focal`).
    with_future: usize,
    /// Lane points and lane segments of all scenes.
    points: usize,
    segments: usize,
    /// Scored tracks left out (no row at step 49).
    left_out: usize,
}

/// Reads `dirs` (in parallel) into one batch of `args.agents`.
fn read(args: &Av2Args, dirs: &[PathBuf], progress: &mut dyn FnMut(usize)) -> Read {
    match args.agents {
        Agents::Focal => {
            let loaded = load_all(dirs, progress);
            let scenes = &loaded.scenes;
            Read {
                batch: av2_batch(scenes, args.backbone),
                with_future: scenes.iter().filter(|s| s.future.is_some()).count(),
                points: scenes.iter().map(|s| s.lanes.len()).sum(),
                segments: scenes.iter().map(|s| s.lane_segments).sum(),
                left_out: 0,
                skipped: loaded.skipped,
            }
        }
        Agents::Scored => {
            let loaded = load_all_scored(dirs, progress);
            let scenes = &loaded.scenes;
            let (mut batch, offsets) = av2_scored_batch(scenes, args.backbone);
            batch.agent_offsets = Some(offsets);
            let agents = || scenes.iter().flat_map(|s| &s.agents);
            Read {
                batch,
                with_future: agents().filter(|a| a.future.is_some()).count(),
                points: scenes.iter().map(|s| s.lanes.len()).sum(),
                segments: scenes.iter().map(|s| s.lane_segments).sum(),
                left_out: scenes.iter().map(|s| s.left_out).sum(),
                skipped: loaded.skipped,
            }
        }
    }
}

pub fn run(args: Av2Args) -> Result<()> {
    let dirs = match &args.root {
        Some(root) => scenario_dirs(root)?,
        None => args.scenario.clone(),
    };
    if let Some(size) = args.shard_size {
        return shards(&args, &dirs, size as usize);
    }
    let started = Instant::now();
    let progress = bar(
        std::io::stderr().is_terminal() && dirs.len() > 1,
        dirs.len() as u64,
        "reading scenarios",
    );
    let read = read(&args, &dirs, &mut |n| progress.set_position(n as u64));
    progress.finish_and_clear();
    for (_, reason) in &read.skipped {
        eprintln!("skipped: {reason}");
    }
    let batch = &read.batch;
    if batch.scenes() == 0 {
        return Err(Error::Input(format!(
            "none of the {} scenario folders could be read (reasons above); nothing written",
            dirs.len()
        )));
    }
    if args.strict && !read.skipped.is_empty() {
        return Err(Error::Input(format!(
            "{} of {} scenario folders skipped (reasons above) and --strict is set; nothing \
             written",
            read.skipped.len(),
            dirs.len()
        )));
    }
    let seconds = started.elapsed().as_secs_f64();
    write_batch(batch, &args.out)?;
    let s = batch.scenes();
    let (a, with_future) = (batch.agents(), read.with_future);
    let counted = match args.agents {
        Agents::Focal => format!(
            "{s} scenes ({with_future} with ground truth, {} history only)",
            s - with_future
        ),
        Agents::Scored => format!(
            "{s} scenes of {a} scored agents ({with_future} with ground truth, {} history only; \
             {} scored tracks without step {} left out)",
            a - with_future,
            read.left_out,
            smartrefine::data::av2::PRESENT
        ),
    };
    println!(
        "{counted}: {:.0} lane points ({:.0} lane segments) per scene within 150 m, read and \
         proposed in {:.2} s ({:.0} scenes/s) -> {}",
        read.points as f64 / s as f64,
        read.segments as f64 / s as f64,
        seconds,
        s as f64 / seconds.max(1e-9),
        args.out.display()
    );
    if !read.skipped.is_empty() {
        println!(
            "{} of {} scenario folders skipped (reasons on standard error)",
            read.skipped.len(),
            dirs.len()
        );
    }
    Ok(())
}

/// `--shard-size`: the folders in groups of `size`, each group read (in parallel), proposed and
/// written as one shard into a staging folder beside --out, renamed into place at the end.
fn shards(args: &Av2Args, dirs: &[PathBuf], size: usize) -> Result<()> {
    let out = &args.out;
    let fail = |e: std::io::Error| Error::Input(format!("{}: {e}", out.display()));
    if out.exists() {
        let empty = out.is_dir() && std::fs::read_dir(out).map_err(fail)?.next().is_none();
        if !empty {
            return Err(Error::Input(format!(
                "{}: exists; shards go into a new (or empty) folder",
                out.display()
            )));
        }
    }
    let name = out.file_name().unwrap_or_default().to_string_lossy();
    let staging = out.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    std::fs::create_dir_all(&staging).map_err(fail)?;
    let result = write_shards(args, dirs, size, &staging);
    let result = result.and_then(|index| {
        if out.exists() {
            std::fs::remove_dir(out).map_err(fail)?;
        }
        std::fs::rename(&staging, out).map_err(fail)?;
        Ok(index)
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    let (index, seconds) = result?;
    println!(
        "{} scenes in {} shards of at most {size}, read and proposed in {seconds:.2} s ({:.0} scenes/s) -> {}",
        index.scenes,
        index.shards.len(),
        index.scenes as f64 / seconds.max(1e-9),
        out.display()
    );
    if !index.skipped.is_empty() {
        println!(
            "{} of {} scenario folders skipped (reasons on standard error and in the index)",
            index.skipped.len(),
            dirs.len()
        );
    }
    Ok(())
}

fn write_shards(
    args: &Av2Args,
    dirs: &[PathBuf],
    size: usize,
    staging: &std::path::Path,
) -> Result<(ShardIndex, f64)> {
    let started = Instant::now();
    let progress = bar(
        std::io::stderr().is_terminal() && dirs.len() > 1,
        dirs.len() as u64,
        "reading scenarios",
    );
    let mut index = ShardIndex::default();
    for (g, group) in dirs.chunks(size).enumerate() {
        let base = g * size;
        let read = read(args, group, &mut |n| {
            progress.set_position((base + n) as u64)
        });
        for (_, reason) in &read.skipped {
            progress.suspend(|| eprintln!("skipped: {reason}"));
            index.skipped.push(reason.to_string());
        }
        if args.strict && !read.skipped.is_empty() {
            return Err(Error::Input(
                "a scenario folder was skipped (reason above) and --strict is set; nothing written"
                    .into(),
            ));
        }
        let batch = read.batch;
        if batch.scenes() == 0 {
            continue;
        }
        let file = shard_name(index.shards.len());
        write_batch(&batch, &staging.join(&file))?;
        index.scenes += batch.scenes();
        index.shards.push(ShardEntry {
            file,
            scenes: batch.scenes(),
        });
    }
    progress.finish_and_clear();
    if index.shards.is_empty() {
        return Err(Error::Input(format!(
            "none of the {} scenario folders could be read (reasons above); nothing written",
            dirs.len()
        )));
    }
    index.write(staging)?;
    Ok((index, started.elapsed().as_secs_f64()))
}
