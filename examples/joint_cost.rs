//! What the joint model's interaction costs (docs/joint.md, "Cost"), on the fused CPU path or
//! another device: `cargo run --release --example joint_cost -- [--config av2|argo1]
//! [--scenes 16] [--agents 8] [--repeat 5] [--threads N] [--device cpu|gpu|reference]`. Interacting synthetic scenes (`traffic_set`, kinematic
//! proposals) of `--agents` agents each, refined with untrained joint weights and with the
//! official weights inside them (`Weights::official`), five fixed iterations, one engine each,
//! the two runs alternating in one process after a warm-up of each. Prints the median time per
//! agent of each and their ratio (joint / official).

use std::time::Instant;

use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::engine::{Device, Engine};
use smartrefine::model::{ModelFamily, Weights};
use smartrefine::schedule::Policy;

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}: cannot parse `{v}`"))
        })
        .unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> smartrefine::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let config: SynthConfig = arg(&args, "--config", SynthConfig::AV2);
    let scenes: usize = arg(&args, "--scenes", 16);
    let agents: usize = arg(&args, "--agents", 8);
    let repeat: usize = arg(&args, "--repeat", 5);
    let threads: usize = arg(&args, "--threads", 0);
    let device: Device = arg(&args, "--device", Device::Cpu);
    let count = AgentCount {
        min: agents,
        max: agents,
    };
    let batch = traffic_set(config, scenes, 3, count, Backbone::Kinematic, &mut |_| {}).batch;
    let joint = Weights::initialised_of(config.model_config(), ModelFamily::Joint, 1);
    let official = joint.official();
    let engine = |w: &Weights| {
        let builder = Engine::builder().device(device);
        let builder = if threads > 0 {
            builder.threads(threads)
        } else {
            builder
        };
        builder.build(w.clone())
    };
    let (mut joint_engine, mut official_engine) = (engine(&joint)?, engine(&official)?);
    let policy = Policy::fixed(5);
    let time = |e: &mut Engine| -> smartrefine::Result<f64> {
        let start = Instant::now();
        e.refine(&batch, &policy)?;
        Ok(start.elapsed().as_secs_f64() / batch.agents() as f64)
    };
    time(&mut joint_engine)?;
    time(&mut official_engine)?;
    let (mut j, mut o) = (Vec::new(), Vec::new());
    for _ in 0..repeat {
        j.push(time(&mut joint_engine)?);
        o.push(time(&mut official_engine)?);
    }
    let (j, o) = (median(j), median(o));
    println!(
        "{} scenes x {agents} agents ({config}, {}): per agent official {:.3} ms, joint {:.3} ms, \
         ratio {:.3} (median of {repeat})",
        batch.scenes(),
        joint_engine.describe(),
        o * 1e3,
        j * 1e3,
        j / o
    );
    Ok(())
}
