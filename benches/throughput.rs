//! `cargo bench`: the engine's stages and its whole pass on the official `bench32` fixture
//! (32 scenes, ~5,300 neighbours per scene over five iterations), for every compute path this
//! machine has: retrieval alone, step 0 (compress and score), one refinement iteration, and the
//! whole five-iteration pass; and retrieval against the size of the map (1,000 to 100,000 lane
//! points at one density), by the spatial index and by the linear scan. Every timed region ends
//! when the backend has returned its results (for the GPU, after the read-back).
//! `cargo bench -- --test` runs each once (CI's smoke run).

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use smartrefine::cpu::CpuBackend;
use smartrefine::fused::FusedCpuBackend;
use smartrefine::geometry::{
    LaneIndex, anchor, neighbours, neighbours_into, path_length, to_scene_frame,
};
use smartrefine::gpu::{AdapterRequirement, GpuBackend};
use smartrefine::model::Weights;
use smartrefine::rng::StableRng;
use smartrefine::scene::{SceneBatch, read_batch};
use smartrefine::schedule::{Backend, Policy, refine};

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn load() -> (Arc<Weights>, SceneBatch) {
    let weights = Weights::load(&fixture("bench32.weights.safetensors")).expect("bench32 weights");
    let batch = read_batch(&fixture("bench32.scenes.safetensors")).expect("bench32 scenes");
    (Arc::new(weights), batch)
}

fn backends(weights: &Arc<Weights>) -> Vec<(&'static str, Box<dyn Backend>)> {
    let mut v: Vec<(&'static str, Box<dyn Backend>)> = vec![
        ("reference", Box::new(CpuBackend::new(weights.clone()))),
        ("cpu", Box::new(FusedCpuBackend::new(weights.clone()))),
    ];
    match GpuBackend::new(weights.clone(), AdapterRequirement::Any) {
        Ok(gpu) => v.push(("gpu", Box::new(gpu))),
        Err(e) => eprintln!("no GPU benchmark: {e}"),
    }
    v
}

fn retrieval(c: &mut Criterion) {
    let (weights, batch) = load();
    let config = &weights.config;
    let (k, t) = (batch.modes, batch.steps);
    c.bench_function("retrieval/iteration 0, all anchors", |b| {
        b.iter(|| {
            let mut found = 0;
            for s in 0..batch.scenes() {
                let lanes = &batch.lanes.positions[batch.lane_range(s)];
                for mode in batch.traj_of(s).chunks_exact(t * 2).take(k) {
                    let scene = to_scene_frame(mode, batch.agent_origin[s], batch.agent_heading[s]);
                    let radius = config.radius(0, path_length(mode));
                    for segment in 0..config.segments {
                        found +=
                            neighbours(lanes, anchor(&scene, config, segment).position, radius)
                                .len();
                    }
                }
            }
            found
        })
    });
}

fn stages(c: &mut Criterion) {
    let (weights, batch) = load();
    let config = weights.config.clone();
    let all: Vec<u32> = (0..batch.scenes() as u32).collect();
    for (name, mut backend) in backends(&weights) {
        let mut group = c.benchmark_group(name);
        group
            .sample_size(10)
            .warm_up_time(Duration::from_millis(500));
        group.bench_function("step 0 (compress and score)", |b| {
            b.iter(|| backend.start(&batch, config.iterations).expect("start"))
        });
        group.bench_function("one iteration", |b| {
            b.iter_custom(|n| {
                let mut total = Duration::ZERO;
                for _ in 0..n {
                    backend.start(&batch, config.iterations).expect("start");
                    let t0 = Instant::now();
                    backend.iterate(&batch, 0, &all).expect("iterate");
                    total += t0.elapsed();
                }
                total
            })
        });
        group.bench_function("whole pass, 5 fixed iterations", |b| {
            b.iter(|| {
                refine(
                    backend.as_mut(),
                    &config,
                    &batch,
                    &Policy::fixed(config.iterations),
                )
                .expect("refine")
            })
        });
        group.finish();
    }
}

/// One anchor's retrieval on maps of growing size at a fixed density (one lane point per 4 m2,
/// about bench32's maps near the agent), radius 10 m (the model's largest): the index's time per
/// anchor should not grow with the map, the linear scan's does.
fn retrieval_by_map_size(c: &mut Criterion) {
    let mut group = c.benchmark_group("retrieval/map size");
    for points in [1_000usize, 10_000, 100_000] {
        let side = (points as f64 * 4.0).sqrt();
        let mut rng = StableRng::new(5, points as u64);
        let map: Vec<[f32; 2]> = (0..points)
            .map(|_| [rng.uniform(0.0, side) as f32, rng.uniform(0.0, side) as f32])
            .collect();
        let anchors: Vec<[f32; 2]> = (0..256)
            .map(|_| [rng.uniform(0.0, side) as f32, rng.uniform(0.0, side) as f32])
            .collect();
        let index = LaneIndex::new(&map, 10.0);
        let mut out = Vec::new();
        group.bench_function(format!("index, {points} points, 256 anchors"), |b| {
            b.iter(|| {
                let mut found = 0;
                for &a in &anchors {
                    index.neighbours_into(&map, a, 10.0, 0, &mut out);
                    found += out.len();
                }
                found
            })
        });
        group.bench_function(format!("linear scan, {points} points, 256 anchors"), |b| {
            b.iter(|| {
                let mut found = 0;
                for &a in &anchors {
                    neighbours_into(&map, a, 10.0, 0, &mut out);
                    found += out.len();
                }
                found
            })
        });
    }
    group.finish();
}

criterion_group!(benches, retrieval, stages, retrieval_by_map_size);
criterion_main!(benches);
