//! Continuous batching (`schedule::pool`, docs/scheduling.md): on a file of many scenes the
//! pooled path, whose steps mix scenes of several groups at different iterations, gives every
//! scene the chunked path's output bit for bit - adaptive and fixed, with and without a budget
//! (shared within each group), per-agent and joint weights, on the fused and the reference CPU
//! paths - and the CLI's `--pool` writes the same file as `--pool 0`.

use crate::common::{assert_same, refine_on_cpu, scratch};
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::data::synthetic_set;
use smartrefine::engine::{Device, Engine};
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneBatch, write_batch};
use smartrefine::schedule::{Policy, PoolStats, Pooling};

const AV2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/av2-lanes.safetensors");
const JOINT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/weights/argo1-joint.safetensors"
);

/// `batch` cut into groups of `size` scenes.
fn groups_of(batch: &SceneBatch, size: usize) -> Vec<SceneBatch> {
    let all: Vec<usize> = (0..batch.scenes()).collect();
    all.chunks(size).map(|g| batch.select(g)).collect()
}

/// Every group refined through the pool; the groups' outputs in stream order and the stats.
fn pooled(
    engine: &mut Engine,
    groups: &[SceneBatch],
    width: usize,
    policy: &Policy,
) -> (Vec<RefineOutput>, PoolStats) {
    let mut stream = groups.iter().cloned().map(Ok);
    let mut outs = Vec::new();
    let mut sink = |_: &SceneBatch, out: RefineOutput| {
        outs.push(out);
        Ok(())
    };
    let pooling = Pooling {
        width,
        record: true,
    };
    let stats = engine
        .refine_pooled(&mut stream, pooling, policy, &mut sink)
        .expect("pooled refine");
    (outs, stats)
}

/// Whether some step ran agents of different iterations side by side.
fn mixed(stats: &PoolStats) -> bool {
    stats
        .rows
        .iter()
        .any(|rows| rows.iter().any(|r| r.iteration != rows[0].iteration))
}

/// The pooled path against `Engine::refine` on each group (the chunked path), for every width.
fn check(what: &str, engine: &mut Engine, batch: &SceneBatch, group: usize, policy: &Policy) {
    let groups = groups_of(batch, group);
    let chunked: Vec<RefineOutput> = groups
        .iter()
        .map(|g| engine.refine(g, policy).expect("refine"))
        .collect();
    let iterations: Vec<i32> = chunked.iter().flat_map(|o| o.iterations.clone()).collect();
    let distinct = |v: &[i32]| {
        let mut v = v.to_vec();
        v.sort_unstable();
        v.dedup();
        v.len()
    };
    // A fixed run without a budget runs every agent the same iterations: groups started
    // together stay in step, so there is nothing to mix.
    let varies = !policy.fixed || policy.budget.is_some();
    assert_eq!(
        distinct(&iterations) >= 2,
        varies,
        "{what}: whether the schedule varies ({iterations:?})"
    );
    let (_, one_by_one) = pooled(engine, &groups, 0, policy);
    let mut any_mixed = false;
    for width in [1, 5, 16, 1000] {
        let (outs, stats) = pooled(engine, &groups, width, policy);
        assert_eq!(
            outs.len(),
            groups.len(),
            "{what}, width {width}: every group"
        );
        for (g, (got, want)) in outs.iter().zip(&chunked).enumerate() {
            assert_same(&format!("{what}, width {width}, group {g}"), got, want);
        }
        assert_eq!(
            stats.agent_iterations, one_by_one.agent_iterations,
            "{what}, width {width}: the same agent-iterations"
        );
        assert_eq!(
            stats.agent_iterations,
            iterations.iter().map(|&i| i as u64).sum::<u64>(),
            "{what}, width {width}: the rows are the iterations run"
        );
        // Widths 5 and 16 hold groups at different iterations side by side; 1000 starts every
        // group at once (all at the same iteration, one step per iteration).
        if width == 5 || width == 16 {
            let fewer = stats.steps < one_by_one.steps;
            assert!(fewer || !varies, "{what}, width {width}: fewer steps");
            any_mixed |= mixed(&stats);
        }
        assert!(
            stats.steps <= one_by_one.steps,
            "{what}, width {width}: fewer steps"
        );
    }
    assert_eq!(
        any_mixed, varies,
        "{what}: steps mix iterations exactly where the schedule varies"
    );
}

#[test]
fn the_pool_gives_every_scene_the_chunked_output_bit_for_bit() {
    let weights = Weights::load(std::path::Path::new(AV2)).expect("weights");
    let batch = synthetic_set(SynthConfig::AV2, 48, 11).batch;
    let policies = [
        (
            "adaptive",
            Policy::default_adaptive(weights.config.iterations),
        ),
        ("fixed", Policy::fixed(weights.config.iterations)),
        (
            "budget 2",
            Policy::default_adaptive(weights.config.iterations).with_budget(2.0),
        ),
        (
            "fixed, budget 1.5",
            Policy::fixed(weights.config.iterations).with_budget(1.5),
        ),
    ];
    let mut fused = Engine::new(weights.clone(), Device::Cpu).expect("engine");
    for (name, policy) in &policies {
        check(&format!("fused, {name}"), &mut fused, &batch, 3, policy);
    }
    let mut reference = Engine::new(weights, Device::Reference).expect("engine");
    let small = batch.select(&(0..12).collect::<Vec<_>>());
    check(
        "reference, adaptive",
        &mut reference,
        &small,
        2,
        &policies[0].1,
    );
}

#[test]
fn the_pool_schedules_joint_scenes_whole_and_bit_for_bit() {
    let weights = Weights::load(std::path::Path::new(JOINT)).expect("weights");
    let agents = AgentCount { min: 1, max: 4 };
    let set = traffic_set(
        SynthConfig::ARGO1,
        24,
        5,
        agents,
        Backbone::Kinematic,
        &mut |_| {},
    );
    let iterations = weights.config.iterations;
    let mut engine = Engine::new(weights, Device::Cpu).expect("engine");
    for (name, policy) in [
        ("adaptive", Policy::adaptive(0.9, iterations)),
        ("fixed", Policy::fixed(iterations)),
        (
            "budget 1.5",
            Policy::adaptive(0.9, iterations).with_budget(1.5),
        ),
    ] {
        check(
            &format!("joint, {name}"),
            &mut engine,
            &set.batch,
            3,
            &policy,
        );
    }
}

#[test]
fn refine_writes_the_same_file_pooled_and_chunk_by_chunk() {
    let dir = scratch("pool_cli");
    let scenes = dir.join("scenes.safetensors");
    write_batch(&synthetic_set(SynthConfig::AV2, 40, 3).batch, &scenes).expect("write");
    let s = |p: &std::path::Path| p.to_str().expect("utf-8").to_string();
    let budget = ["--budget", "1.5", "--chunk", "8"];
    for extra in [&["--chunk", "16"][..], &["--fixed"][..], &budget[..]] {
        let mut files = Vec::new();
        for pool in ["0", "1", "24", "256"] {
            let out = dir.join(format!("out-{pool}.safetensors"));
            let mut args = vec!["--pool", pool];
            args.extend(extra);
            let (ok, _, stderr) = refine_on_cpu(AV2, &s(&scenes), &s(&out), &args);
            assert!(ok, "{extra:?} --pool {pool}: {stderr}");
            files.push(std::fs::read(&out).expect("output"));
        }
        assert!(
            files.windows(2).all(|w| w[0] == w[1]),
            "{extra:?}: the pooled files differ from the chunked one"
        );
    }
}
