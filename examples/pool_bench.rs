//! Continuous batching against the chunked path, side by side in one run:
//! `cargo run --release --example pool_bench -- [--gpu] [config] [scenes] [rounds] [widths...]`
//! (default av2, 512 synthetic scenes of seed 1, 3 rounds, widths 32 and 256), the shipped
//! `<config>-lanes` weights, the default adaptive schedule, the fused CPU path (`--gpu`: the GPU
//! path on the best adapter, with the submissions and dispatches it made, measured by
//! `GpuBackend::stats`; the dispatches are then the ones measured). For each width W
//! the chunked path refines chunks of W scenes (`--pool 0 --chunk W`) and the pool steps of about
//! W agents over groups of ceil(W / 8) scenes (`--pool W`); rounds alternate the two and the
//! medians are compared. Prints per scene the steps (backend calls; on the GPU each is one
//! submission of the iteration's dispatches), the submissions a GPU would make (chunked: start,
//! one per step, finish; pooled: 2 per admission + one per step, `gpu_cost::pooled`) and the
//! kernel dispatches they hold, the measured scenes/s and the cost model's H100 SXM prediction
//! (weights in L2) for the same steps. The outputs are checked equal bit for bit.

use std::time::Instant;

use smartrefine::data::synth::SynthConfig;
use smartrefine::data::synthetic_set;
use std::sync::Arc;

use smartrefine::fused::FusedCpuBackend;
use smartrefine::gpu_cost::{CostModel, H100_SXM, RunCounts};
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneBatch};
use smartrefine::schedule::{Backend, Policy, PoolStats, Pooling, refine_pooled};

/// A compute path and, on the GPU, what it has submitted and dispatched so far.
trait Counted: Backend {
    fn counts(&self) -> Option<(u64, u64)>;
}

impl Counted for FusedCpuBackend {
    fn counts(&self) -> Option<(u64, u64)> {
        None
    }
}

#[cfg(feature = "gpu")]
impl Counted for smartrefine::gpu::GpuBackend {
    fn counts(&self) -> Option<(u64, u64)> {
        let s = self.stats();
        Some((s.submissions, s.refinement_dispatches))
    }
}

fn groups_of(batch: &SceneBatch, size: usize) -> Vec<SceneBatch> {
    let all: Vec<usize> = (0..batch.scenes()).collect();
    all.chunks(size.max(1)).map(|g| batch.select(g)).collect()
}

/// One pass: seconds, the outputs, the stats and (on the GPU) the submissions and refinement
/// dispatches it made.
fn pass(
    backend: &mut dyn Counted,
    config: &smartrefine::ModelConfig,
    groups: &[SceneBatch],
    width: usize,
    policy: &Policy,
) -> (f64, Vec<RefineOutput>, PoolStats, Option<(u64, u64)>) {
    let mut stream = groups.iter().cloned().map(Ok);
    let mut outs = Vec::with_capacity(groups.len());
    let mut sink = |_: &SceneBatch, out: RefineOutput| {
        outs.push(out);
        Ok(())
    };
    let pooling = Pooling {
        width,
        record: true,
    };
    let before = backend.counts();
    let started = Instant::now();
    let stats =
        refine_pooled(backend, config, policy, pooling, &mut stream, &mut sink).expect("refine");
    let seconds = started.elapsed().as_secs_f64();
    let made = backend
        .counts()
        .zip(before)
        .map(|((s, d), (s0, d0))| (s - s0, d - d0));
    (seconds, outs, stats, made)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The H100 prediction (seconds, weights in L2) and the kernel dispatches of a run's steps.
fn predict(
    weights: &Weights,
    embed_dim: usize,
    groups: &[SceneBatch],
    outs: &[RefineOutput],
    stats: &PoolStats,
) -> (f64, u64, u64) {
    let pairs: Vec<(&SceneBatch, &RefineOutput)> = groups.iter().zip(outs).collect();
    let counts = RunCounts::of_steps(&pairs, &stats.rows, stats.admissions).expect("counts");
    let submissions = counts.submissions();
    let model = CostModel::new(&weights.config, embed_dim, counts, H100_SXM);
    let seconds = model.kernels.iter().map(|(_, p)| p.best).sum::<f64>() + model.host_s;
    let dispatches = model.kernels.iter().map(|(k, _)| k.dispatches).sum();
    (seconds, submissions, dispatches)
}

fn bits(o: &RefineOutput) -> Vec<u32> {
    let f = [&o.traj, &o.scale, &o.pi, &o.scores];
    f.iter()
        .flat_map(|v| v.iter().map(|x| x.to_bits()))
        .collect()
}

/// The backend the flags ask for.
fn backend(gpu: bool, weights: &Arc<Weights>) -> Box<dyn Counted> {
    if !gpu {
        return Box::new(FusedCpuBackend::new(weights.clone()));
    }
    #[cfg(feature = "gpu")]
    {
        use smartrefine::gpu::{AdapterRequirement, GpuBackend};
        Box::new(GpuBackend::new(weights.clone(), AdapterRequirement::Any).expect("GPU backend"))
    }
    #[cfg(not(feature = "gpu"))]
    panic!("--gpu needs the `gpu` feature")
}

fn main() {
    let all: Vec<String> = std::env::args().skip(1).collect();
    let gpu = all.iter().any(|a| a == "--gpu");
    let args: Vec<String> = all.into_iter().filter(|a| a != "--gpu").collect();
    let config_name = args.first().map_or("av2", String::as_str);
    let scenes: usize = args.get(1).map_or(512, |s| s.parse().expect("scenes"));
    let rounds: usize = args.get(2).map_or(3, |s| s.parse().expect("rounds"));
    let widths: Vec<usize> = match args.get(3..) {
        Some(w) if !w.is_empty() => w.iter().map(|s| s.parse().expect("width")).collect(),
        _ => vec![32, 256],
    };
    let config = match config_name {
        "argo1" => SynthConfig::ARGO1,
        _ => SynthConfig::AV2,
    };
    let path = format!(
        "{}/weights/{config_name}-lanes.safetensors",
        env!("CARGO_MANIFEST_DIR")
    );
    let weights = Arc::new(Weights::load(std::path::Path::new(&path)).expect("weights"));
    let batch = synthetic_set(config, scenes, 1).batch;
    let policy = Policy::default_adaptive(weights.config.iterations);
    let mut backend = backend(gpu, &weights);
    println!(
        "{config_name}, {scenes} scenes, {}, adaptive (default), {rounds} rounds, medians",
        backend.describe()
    );
    println!(
        "| W | path | steps / scene | GPU submissions / scene (measured; model) | GPU dispatches / scene | mean step width | scenes/s (measured) | H100 SXM predicted scenes/s |"
    );
    println!("|--:|---|--:|--:|--:|--:|--:|--:|");

    for &w in &widths {
        let chunks = groups_of(&batch, w);
        let small = groups_of(&batch, w.div_ceil(8));
        let c = &weights.config;
        // Warm-up, and the check that both give the same outputs.
        let (_, chunked_out, chunked, chunked_made) = pass(&mut *backend, c, &chunks, 0, &policy);
        let (_, pooled_out, pool, pooled_made) = pass(&mut *backend, c, &small, w, &policy);
        let flat = |outs: &[RefineOutput]| {
            let mut all = RefineOutput::new(0, batch.modes, batch.steps, 0, 0);
            outs.iter().for_each(|o| all.append(o.clone()));
            (bits(&all), all.iterations, all.edges)
        };
        assert!(
            flat(&chunked_out) == flat(&pooled_out),
            "pooled outputs differ from chunked ones"
        );
        let (mut t_chunked, mut t_pooled) = (Vec::new(), Vec::new());
        for _ in 0..rounds {
            t_chunked.push(pass(&mut *backend, c, &chunks, 0, &policy).0);
            t_pooled.push(pass(&mut *backend, c, &small, w, &policy).0);
        }
        let rows = [
            (
                "chunks",
                &chunks,
                &chunked_out,
                &chunked,
                chunked_made,
                median(t_chunked),
            ),
            (
                "pool",
                &small,
                &pooled_out,
                &pool,
                pooled_made,
                median(t_pooled),
            ),
        ];
        let mut rates = Vec::new();
        for (name, groups, outs, stats, made, seconds) in rows {
            let (gpu_s, modelled, dispatches) =
                predict(&weights, batch.embed_dim, groups, outs, stats);
            let dispatches = made.map_or(dispatches, |(_, d)| d);
            let s = scenes as f64;
            let per_scene = |m: u64| format!("{:.3}", m as f64 / s);
            rates.push((s / seconds, s / gpu_s));
            println!(
                "| {w} | {name} | {:.3} | {}; {} | {:.1} | {:.1} | {:.1} | {:.0} |",
                stats.steps as f64 / s,
                made.map_or("-".to_string(), |(m, _)| per_scene(m)),
                per_scene(modelled),
                dispatches as f64 / s,
                stats.agent_iterations as f64 / stats.steps.max(1) as f64,
                s / seconds,
                s / gpu_s,
            );
        }
        println!(
            "| {w} | pool / chunks | | | | | {:.2}x | {:.2}x |",
            rates[1].0 / rates[0].0,
            rates[1].1 / rates[0].1
        );
    }
}
