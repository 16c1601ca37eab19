//! The three retrieval/attention kernels of the GPU path side by side on one adapter, in one run:
//! the per-neighbour kernel (weights compiled in), the tiled kernel in 64-row tiles and in the
//! 32-row tiles of WebGPU's default limits. For each: the seconds to build the backend (the
//! pipelines' compile, where the driver's shader cache does not hold them) and the median ms
//! per batch of `repeats` passes, fixed iterations, alternating between the kernels.
//! `cargo run --release --example attend_kernels -- WEIGHTS SCENES [scenes] [repeats] [kinds]`
//! (default all scenes, 3 passes; kinds a comma-separated subset of `neighbour,tiled64,tiled32`).
//! With `MESA_SHADER_CACHE_DIR` set to an empty folder, the build times are first-run times.
//! Last, a profile by kernel for each: one pass of every iteration kernel by kernel
//! (`GpuBackend::iterate_traced`: one submission and read-back per stage), its seconds per stage.

use std::sync::Arc;
use std::time::Instant;

use smartrefine::gpu::{AdapterRequirement, AttendKind, GpuBackend};
use smartrefine::model::Weights;
use smartrefine::scene::read_batch;
use smartrefine::schedule::{Backend, Policy, refine};

/// Seconds per kind of stage (anchors, attend, update, trajectories, head) of one pass of every
/// iteration over every scene, each stage in its own submission.
fn profile(
    gpu: &mut GpuBackend,
    batch: &smartrefine::scene::SceneBatch,
    iterations: usize,
) -> Vec<(String, f64)> {
    let active: Vec<u32> = (0..batch.scenes() as u32).collect();
    gpu.start(batch, iterations).expect("start");
    let mut by_kind: Vec<(String, f64)> = Vec::new();
    for i in 0..iterations {
        gpu.iterate_traced(i, &active).expect("traced iteration");
        for (stage, seconds) in gpu.traced_seconds() {
            let kind = stage
                .to_string()
                .split(' ')
                .next()
                .unwrap_or("")
                .to_string();
            match by_kind.iter_mut().find(|(k, _)| *k == kind) {
                Some((_, total)) => *total += seconds,
                None => by_kind.push((kind, *seconds)),
            }
        }
    }
    by_kind
}

fn build(kind: &str, weights: &Arc<Weights>) -> GpuBackend {
    let any = AdapterRequirement::Any;
    let w = weights.clone();
    match kind {
        "neighbour" => GpuBackend::with_attend(w, any, AttendKind::PerNeighbour),
        "tiled64" => GpuBackend::with_attend(w, any, AttendKind::Tiled),
        "tiled32" => {
            GpuBackend::with_attend_and_limits(w, any, AttendKind::Tiled, &wgpu::Limits::default())
        }
        other => panic!("unknown kernel {other}: neighbour, tiled64 or tiled32"),
    }
    .unwrap_or_else(|e| panic!("{kind}: {e}"))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [weights_path, scenes_path, rest @ ..] = &args[..] else {
        panic!("usage: attend_kernels WEIGHTS SCENES [scenes] [repeats] [kinds]");
    };
    let weights = Arc::new(Weights::load(weights_path.as_ref()).expect("weights"));
    let mut batch = read_batch(scenes_path.as_ref()).expect("scenes");
    if let Some(n) = rest.first().and_then(|n| n.parse::<usize>().ok()) {
        let n = n.min(batch.scenes());
        batch = batch.select(&(0..n).collect::<Vec<_>>());
    }
    let repeats: usize = rest.get(1).and_then(|r| r.parse().ok()).unwrap_or(3);
    let kinds: Vec<&str> = rest
        .get(2)
        .map_or("neighbour,tiled64,tiled32", String::as_str)
        .split(',')
        .collect();
    let policy = Policy::fixed(weights.config.iterations);
    let mut backends = Vec::new();
    for &kind in &kinds {
        let t = Instant::now();
        let mut gpu = build(kind, &weights);
        let built = t.elapsed().as_secs_f64();
        let t = Instant::now();
        refine(&mut gpu, &weights.config, &batch, &policy).expect("first pass");
        let first = t.elapsed().as_secs_f64();
        println!(
            "{kind}: {} ({:?} tiles): built in {built:.1} s, first pass {first:.2} s",
            gpu.describe(),
            gpu.attend_tile()
        );
        backends.push((kind, gpu, Vec::new()));
    }
    for _ in 0..repeats {
        for (_, gpu, times) in &mut backends {
            let t = Instant::now();
            refine(gpu, &weights.config, &batch, &policy).expect("pass");
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let scenes = batch.scenes() as f64;
    for (kind, _, times) in &mut backends {
        times.sort_by(f64::total_cmp);
        let ms = times[times.len() / 2];
        println!(
            "{kind}: median {ms:.0} ms per batch of {scenes} scenes ({:.1} scenes/s), passes {times:.0?}",
            scenes / ms * 1e3
        );
    }
    for (kind, gpu, _) in &mut backends {
        let stages = profile(gpu, &batch, weights.config.iterations);
        let total: f64 = stages.iter().map(|(_, t)| t).sum();
        let shares: Vec<String> = stages
            .iter()
            .map(|(k, t)| format!("{k} {:.0} ms ({:.0}%)", t * 1e3, 100.0 * t / total))
            .collect();
        println!(
            "{kind}: by kernel, one submission each: {}",
            shares.join(", ")
        );
    }
}
