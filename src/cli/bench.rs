//! `smartrefine bench`: throughput of refining a scene file in batches, with the model's FLOPs.
//! One untimed warm-up pass, then `--repeat` timed passes over the whole file; each batch is
//! timed on its own, and every timed region ends when the backend has returned its results.
//! `--stream` times what `refine` does end to end instead, file to file: streaming (the file
//! read and the output written a `--chunk` of scenes at a time) against one-shot (the whole
//! file read, refined as one batch and written), alternating, with their ratio.
//! `--one-agent-baseline` alternates the timed passes with passes over the same agents as
//! one-agent scenes (the issue-19 ratio: the shared map and its index must not cost).
//! Every report also carries the GPU cost model's prediction for `--card` from the warm-up
//! pass's real counts (`--cost`: its per-kernel table).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use smartrefine::engine::Engine;
use smartrefine::flops::Work;
use smartrefine::gpu_cost::{Card, CostModel, RunCounts};
use smartrefine::model::Weights;
use smartrefine::scene::{DEFAULT_CHUNK, OutputWriter, SceneBatch, SceneFile, read_batch};
use smartrefine::{Error, Result};

use super::{EngineArgs, PolicyArgs};

#[derive(Args)]
pub struct BenchArgs {
    #[command(flatten)]
    engine: EngineArgs,
    /// Scene batch (safetensors).
    #[arg(long)]
    scenes: PathBuf,
    /// Scenes per batch (default: the whole file as one batch).
    #[arg(long)]
    batch: Option<usize>,
    /// Timed passes over the file.
    #[arg(long, default_value_t = 10)]
    repeat: usize,
    #[command(flatten)]
    policy: PolicyArgs,
    /// Time file-to-file runs, streaming against one-shot, instead of the refinement alone.
    #[arg(long)]
    stream: bool,
    /// Scenes per chunk of the streaming runs (`--stream`).
    #[arg(long, default_value_t = DEFAULT_CHUNK as u64, value_parser = clap::value_parser!(u64).range(1..))]
    chunk: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Hardware GPU the cost model predicts for: h100-sxm, h100-pcie, or an `nvidia-smi` name.
    #[arg(long, default_value = "h100-sxm")]
    card: String,
    /// Also print the cost model's per-kernel table (markdown).
    #[arg(long)]
    cost: bool,
    /// Neighbours per tile of the attention kernel the cost model assumes: 64, or 32 (the
    /// configuration within WebGPU's default 16 KiB of workgroup memory).
    #[arg(long, default_value_t = 64)]
    tile_rows: u64,
    /// Also time the same agents as one-agent scenes (each with a copy of its scene's lane
    /// points, `SceneBatch::one_agent_scenes`), in the same batches, passes alternating with the
    /// multi-agent ones: time per agent of both, their ratio per pair of passes, and the
    /// lane-point bytes of both batches.
    #[arg(long)]
    one_agent_baseline: bool,
}

/// Median, minimum and maximum of a sample.
fn spread(values: &mut [f64]) -> (f64, f64, f64) {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let median = if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    };
    (median, values[0], values[n - 1])
}

/// Bytes of one lane point in a batch: position and vector (f32 pairs) and three flags.
const LANE_POINT_BYTES: usize = 2 * 8 + 3;

pub fn run(args: BenchArgs) -> Result<()> {
    if args.stream {
        return stream(args);
    }
    let weights = Weights::load(&args.engine.weights)?;
    let file = read_batch(&args.scenes)?;
    file.check_model(&weights.config)
        .map_err(|p| p.in_file(&args.scenes.display().to_string()))?;
    if file.scenes() == 0 || args.repeat == 0 {
        return Err(Error::Input(
            "bench needs at least one scene and --repeat of at least 1".into(),
        ));
    }
    let policy = args.policy.policy(weights.config.iterations)?;
    let card = Card::named(&args.card)?;
    if args.tile_rows != 32 && args.tile_rows != 64 {
        return Err(Error::Input(format!(
            "--tile-rows {}: the attention kernel's tiles are 64 or 32 rows",
            args.tile_rows
        )));
    }
    let config = weights.config.clone();
    // The warm-up pass and the timed ones.
    let expected = file.scenes() * (args.repeat + 1);
    let mut engine = Engine::builder()
        .device(args.engine.device)
        .expected_scenes(expected)
        .build(weights)?;
    let size = args.batch.unwrap_or(file.scenes()).clamp(1, file.scenes());
    let indices: Vec<usize> = (0..file.scenes()).collect();
    let batches: Vec<_> = indices.chunks(size).map(|c| file.select(c)).collect();

    // Warm-up pass: also gives the work done, which every timed pass repeats exactly.
    let mut work = Work::default();
    let mut counts = RunCounts::default();
    for b in &batches {
        let out = engine.refine(b, &policy)?;
        counts.add(&RunCounts::with_tiles(b, &out, args.tile_rows)?);
        let w = Work::of(&out);
        work.scenes += w.scenes;
        work.neighbours += w.neighbours;
        work.mode_iterations += w.mode_iterations;
        work.anchors += w.anchors;
    }
    // The one-agent baseline: the same agents, same batches, one scene per agent (warmed up).
    let alone: Vec<SceneBatch> = if args.one_agent_baseline {
        batches.iter().map(SceneBatch::one_agent_scenes).collect()
    } else {
        Vec::new()
    };
    let mut alone_neighbours = 0;
    for b in &alone {
        alone_neighbours += Work::of(&engine.refine(b, &policy)?).neighbours;
    }
    let mut batch_ms = Vec::with_capacity(args.repeat * batches.len());
    let mut pass_s = Vec::with_capacity(args.repeat);
    let mut alone_pass_s = Vec::with_capacity(args.repeat);
    for _ in 0..args.repeat {
        let pass = Instant::now();
        for b in &batches {
            let t = Instant::now();
            engine.refine(b, &policy)?;
            batch_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        pass_s.push(pass.elapsed().as_secs_f64());
        if !alone.is_empty() {
            let pass = Instant::now();
            for b in &alone {
                engine.refine(b, &policy)?;
            }
            alone_pass_s.push(pass.elapsed().as_secs_f64());
        }
    }
    let baseline = (!alone.is_empty()).then(|| {
        Baseline::new(
            &pass_s,
            &alone_pass_s,
            file.agents(),
            file.lanes.len(),
            alone.iter().map(|b| b.lanes.len()).sum(),
            work.neighbours == alone_neighbours,
        )
    });
    let (ms, ms_min, ms_max) = spread(&mut batch_ms);
    // `spread` sorted the sample: the 99th percentile by the nearest rank.
    let p99 = batch_ms[(batch_ms.len() * 99).div_ceil(100).clamp(1, batch_ms.len()) - 1];
    let (pass, pass_min, pass_max) = spread(&mut pass_s);
    let scenes = file.scenes() as f64;
    let agents = file.agents() as f64;
    let flops = work.flops(&config, file.modes) as f64;
    let scenes_per_sec = scenes / pass;
    let agents_per_sec = agents / pass;
    let mean_iterations = work.mode_iterations as f64 / file.modes as f64 / agents;
    // The map as the batch holds it: every lane point once per scene (positions, vectors, flags).
    let map_bytes_per_scene = (file.lanes.len() * LANE_POINT_BYTES) as f64 / scenes;
    let (device, adapter) = (args.engine.device.to_string(), engine.describe());
    let cost = CostModel::new(&config, file.embed_dim, counts, card);
    let (predicted, predicted_dram) = cost.ms_per_batch();
    if args.json {
        let report = serde_json::json!({
            "scenes": file.scenes(),
            "agents": file.agents(),
            "batch": size,
            "repeat": args.repeat,
            "fixed": policy.fixed,
            "threshold": policy.threshold,
            "score_reduce": policy.reduce.to_string(),
            "budget": policy.budget,
            "scenes_per_sec": scenes_per_sec,
            "scenes_per_sec_min": scenes / pass_max,
            "scenes_per_sec_max": scenes / pass_min,
            "agents_per_sec": agents_per_sec,
            "agents_per_sec_min": agents / pass_max,
            "agents_per_sec_max": agents / pass_min,
            "map_bytes_per_scene": map_bytes_per_scene,
            "ms_per_batch": ms,
            "ms_per_batch_min": ms_min,
            "ms_per_batch_max": ms_max,
            "ms_per_batch_p99": p99,
            "threads": rayon::current_num_threads(),
            "edges_per_scene": work.neighbours as f64 / scenes,
            "edges_per_agent": work.neighbours as f64 / agents,
            "mflops_per_scene": flops / scenes / 1e6,
            "mflops_per_agent": flops / agents / 1e6,
            "gflops_per_sec": flops / pass / 1e9,
            "mean_iterations": mean_iterations,
            "device": device,
            "adapter": adapter,
            "cost_model": cost.to_json(),
            "one_agent_baseline": baseline.as_ref().map(Baseline::to_json),
        });
        println!("{report}");
    } else {
        println!("device        {adapter} (--device {device})");
        println!(
            "scenes        {} ({} agents) in batches of {size} scenes, {} timed passes",
            file.scenes(),
            file.agents(),
            args.repeat
        );
        println!(
            "ms per batch  {ms:.3} median, {p99:.3} p99 ({ms_min:.3} - {ms_max:.3}; {} batches timed)",
            batch_ms.len()
        );
        println!(
            "scenes/s      {scenes_per_sec:.1} median ({:.1} - {:.1})",
            scenes / pass_max,
            scenes / pass_min
        );
        println!(
            "agents/s      {agents_per_sec:.1} median ({:.1} - {:.1})",
            agents / pass_max,
            agents / pass_min
        );
        println!("map           {map_bytes_per_scene:.0} bytes of lane points per scene");
        println!(
            "iterations    {mean_iterations:.2} per agent{}{}",
            if policy.fixed { " (fixed)" } else { "" },
            policy.budget.map_or(String::new(), |b| format!(
                " (budget {b} per batch of {size})"
            ))
        );
        println!(
            "neighbours    {:.0} per agent",
            work.neighbours as f64 / agents
        );
        println!(
            "model FLOPs   {:.1} MFLOPs per scene, {:.1} GFLOP/s",
            flops / scenes / 1e6,
            flops / pass / 1e9
        );
        println!(
            "cost model    {predicted:.3} - {predicted_dram:.3} ms per batch predicted on {} (weights in L2 - re-read from memory)",
            card.name
        );
        if args.cost {
            print!("{}", cost.table());
        }
        if let Some(b) = &baseline {
            b.print(file.scenes());
        }
    }
    Ok(())
}

/// `--one-agent-baseline`: the multi-agent passes against the same agents as one-agent scenes.
struct Baseline {
    /// Microseconds per agent of a pass, median (multi-agent, one-agent).
    us_per_agent: (f64, f64),
    /// Multi-agent over one-agent time, per pair of passes: (median, min, max).
    ratio: (f64, f64, f64),
    /// Lane points held (multi-agent batch, one-agent batches).
    lane_points: (usize, usize),
    agents: usize,
    /// Whether both retrieved the same neighbours in all (they must).
    same_neighbours: bool,
}

impl Baseline {
    fn new(
        multi_s: &[f64],
        alone_s: &[f64],
        agents: usize,
        multi_points: usize,
        alone_points: usize,
        same_neighbours: bool,
    ) -> Self {
        let mut ratios: Vec<f64> = multi_s.iter().zip(alone_s).map(|(m, a)| m / a).collect();
        let per_agent = |s: &[f64]| spread(&mut s.to_vec()).0 * 1e6 / agents as f64;
        Self {
            us_per_agent: (per_agent(multi_s), per_agent(alone_s)),
            ratio: spread(&mut ratios),
            lane_points: (multi_points, alone_points),
            agents,
            same_neighbours,
        }
    }

    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "us_per_agent": self.us_per_agent.0,
            "one_agent_us_per_agent": self.us_per_agent.1,
            "time_ratio": self.ratio.0,
            "time_ratio_min": self.ratio.1,
            "time_ratio_max": self.ratio.2,
            "lane_point_bytes": self.lane_points.0 * LANE_POINT_BYTES,
            "one_agent_lane_point_bytes": self.lane_points.1 * LANE_POINT_BYTES,
            "same_neighbours": self.same_neighbours,
        })
    }

    fn print(&self, scenes: usize) {
        let (m, a) = self.lane_points;
        println!(
            "one-agent baseline: the same {} agents as {} one-agent scenes (each with a copy of its \
             scene's lanes), passes alternating",
            self.agents, self.agents
        );
        println!(
            "  time per agent  {:.1} us multi-agent, {:.1} us one-agent (medians)",
            self.us_per_agent.0, self.us_per_agent.1
        );
        println!(
            "  ratio           {:.3}x multi-agent / one-agent, median of the pairs of passes \
             ({:.3} - {:.3})",
            self.ratio.0, self.ratio.1, self.ratio.2
        );
        println!(
            "  lane points     {} bytes multi-agent ({:.0} per scene), {} bytes one-agent ({:.0} \
             per agent scene, {:.1}x)",
            m * LANE_POINT_BYTES,
            (m * LANE_POINT_BYTES) as f64 / scenes as f64,
            a * LANE_POINT_BYTES,
            (a * LANE_POINT_BYTES) as f64 / self.agents as f64,
            a as f64 / m.max(1) as f64
        );
        if !self.same_neighbours {
            println!("  WARNING: the two retrieved different neighbour counts");
        }
    }
}

/// `--stream`: `refine`'s work file to file, streaming and one-shot in turn.
fn stream(args: BenchArgs) -> Result<()> {
    let weights = Weights::load(&args.engine.weights)?;
    let policy = args.policy.policy(weights.config.iterations)?;
    let segments = weights.config.segments;
    let mut engine = Engine::new(weights, args.engine.device)?;
    let scratch = std::env::temp_dir().join(format!("smartrefine-bench-{}", std::process::id()));
    std::fs::create_dir_all(&scratch)
        .map_err(|e| Error::Input(format!("{}: {e}", scratch.display())))?;
    let out = scratch.join("out.safetensors");
    let scenes = SceneFile::open(&args.scenes)?.scenes();
    if scenes == 0 || args.repeat == 0 {
        return Err(Error::Input(
            "bench needs at least one scene and --repeat of at least 1".into(),
        ));
    }
    let streaming = |engine: &mut Engine| -> Result<f64> {
        let t = Instant::now();
        let file = SceneFile::open(&args.scenes)?;
        let mut writer = OutputWriter::create(
            &out,
            scenes,
            file.modes(),
            file.steps(),
            segments,
            policy.max_iterations,
        )?;
        for range in file.chunks(args.chunk as usize) {
            let batch = file.chunk(range)?;
            writer.append(&engine.refine(&batch, &policy)?)?;
        }
        writer.finish()?;
        Ok(t.elapsed().as_secs_f64())
    };
    let one_shot = |engine: &mut Engine| -> Result<f64> {
        let t = Instant::now();
        let batch = read_batch(&args.scenes)?;
        engine.refine(&batch, &policy)?.write(&out)?;
        Ok(t.elapsed().as_secs_f64())
    };
    // Warm-up of both, then alternating timed passes.
    streaming(&mut engine)?;
    one_shot(&mut engine)?;
    let (mut stream_s, mut whole_s) = (Vec::new(), Vec::new());
    for _ in 0..args.repeat {
        stream_s.push(streaming(&mut engine)?);
        whole_s.push(one_shot(&mut engine)?);
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let (stream_t, _, _) = spread(&mut stream_s);
    let (whole_t, _, _) = spread(&mut whole_s);
    let n = scenes as f64;
    let adapter = engine.describe();
    if args.json {
        let report = serde_json::json!({
            "scenes": scenes,
            "chunk": args.chunk,
            "repeat": args.repeat,
            "streaming_scenes_per_sec": n / stream_t,
            "one_shot_scenes_per_sec": n / whole_t,
            "streaming_time_ratio": stream_t / whole_t,
            "adapter": adapter,
        });
        println!("{report}");
    } else {
        println!("device        {adapter} (--device {})", args.engine.device);
        println!(
            "scenes        {scenes}, file to file, {} timed passes each",
            args.repeat
        );
        println!(
            "streaming     {:.1} scenes/s median (chunks of {})",
            n / stream_t,
            args.chunk
        );
        println!("one-shot      {:.1} scenes/s median", n / whole_t);
        println!(
            "streaming takes {:.3}x the one-shot time (median against median)",
            stream_t / whole_t
        );
    }
    Ok(())
}
