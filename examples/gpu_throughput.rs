//! Side-by-side throughput of the GPU path and the CPU reference on one scene batch:
//! `cargo run --release --example gpu_throughput -- [case] [repeats]` (default bench32, 5),
//! with the case's weights and scenes from tests/fixtures, fixed iterations. Prints the median
//! milliseconds per batch and scenes per second of each path, measured in the same run, and the
//! CPU time each path used per batch (all threads; on a shared machine the steadier figure).
//! `GPU_ONLY=1` skips the CPU reference.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use smartrefine::cpu::CpuBackend;
use smartrefine::gpu::{AdapterRequirement, GpuBackend};
use smartrefine::model::Weights;
use smartrefine::scene::{SceneBatch, read_batch};
use smartrefine::schedule::{Backend, Policy, refine};

/// CPU seconds this process has used (all threads), from /proc/self/stat; 0 where unavailable.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = fields
        .get(11..13)
        .map(|f| f.iter().filter_map(|v| v.parse::<f64>().ok()).sum())
        .unwrap_or(0.0);
    ticks / 100.0
}

fn median_ms(
    backend: &mut dyn Backend,
    weights: &Weights,
    batch: &SceneBatch,
    repeats: usize,
) -> f64 {
    let policy = Policy::fixed(weights.config.iterations);
    refine(backend, &weights.config, batch, &policy).expect("warm-up");
    let cpu = cpu_seconds();
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            refine(backend, &weights.config, batch, &policy).expect("run");
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    println!(
        "  {}: {:.0} CPU ms per batch (all threads)",
        backend.describe(),
        (cpu_seconds() - cpu) * 1e3 / repeats as f64
    );
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let case = args.next().unwrap_or_else(|| "bench32".into());
    let repeats: usize = args.next().and_then(|r| r.parse().ok()).unwrap_or(5);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let weights =
        Arc::new(Weights::load(&dir.join(format!("{case}.weights.safetensors"))).expect("weights"));
    let batch = read_batch(&dir.join(format!("{case}.scenes.safetensors"))).expect("scenes");
    let s = batch.scenes() as f64;

    let mut gpu = GpuBackend::new(weights.clone(), AdapterRequirement::Any).expect("gpu backend");
    let gpu_ms = median_ms(&mut gpu, &weights, &batch, repeats);
    let mut cpu = CpuBackend::new(weights.clone());
    if std::env::var_os("GPU_ONLY").is_some() {
        println!(
            "{:<40} {gpu_ms:>9.1} ms/batch {:>8.1} scenes/s",
            gpu.describe(),
            s / gpu_ms * 1e3
        );
        return;
    }
    let cpu_ms = median_ms(&mut cpu, &weights, &batch, repeats);
    println!(
        "case {case}: {} scenes, {repeats} timed runs each, median",
        batch.scenes()
    );
    println!(
        "{:<40} {gpu_ms:>9.1} ms/batch {:>8.1} scenes/s",
        gpu.describe(),
        s / gpu_ms * 1e3
    );
    println!(
        "{:<40} {cpu_ms:>9.1} ms/batch {:>8.1} scenes/s",
        cpu.describe(),
        s / cpu_ms * 1e3
    );
    println!("gpu / cpu throughput: {:.2}x", cpu_ms / gpu_ms);
}
