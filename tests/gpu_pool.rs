//! Continuous batching on the GPU (`schedule::pool`, docs/scheduling.md): the pooled GPU path,
//! whose steps run agents of several started batches side by side at different iterations in
//! one submission, gives every scene the chunked GPU path's output bit for bit - fixed,
//! adaptive and under a budget, official weights (one agent per scene and scenes of several
//! agents) and joint weights - and each step is one submission over every part's agents. Small
//! cases (the fixtures, a few synthetic joint scenes) and the tiled attention kernel (quick to
//! compile on software adapters).

mod common;
mod gpu_common;

use std::sync::Arc;

use common::{assert_same, scenes, weights};
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::gpu::{AttendKind, GpuBackend};
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneBatch};
use smartrefine::schedule::{
    Backend, Policy, PoolStats, Pooling, ScoreReduce, StopRule, refine, refine_pooled,
};

/// `batch` cut into groups of `size` scenes.
fn groups_of(batch: &SceneBatch, size: usize) -> Vec<SceneBatch> {
    let all: Vec<usize> = (0..batch.scenes()).collect();
    all.chunks(size).map(|g| batch.select(g)).collect()
}

/// Every group through the pool of `width` agents on `gpu`: the outputs in stream order, the
/// pool's stats and the submissions the run made.
fn pooled(
    gpu: &mut GpuBackend,
    weights: &Weights,
    groups: &[SceneBatch],
    width: usize,
    policy: &Policy,
) -> (Vec<RefineOutput>, PoolStats, u64) {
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
    let before = gpu.stats();
    let stats = refine_pooled(
        gpu,
        &weights.config,
        policy,
        pooling,
        &mut stream,
        &mut sink,
    )
    .expect("pooled refine");
    let after = gpu.stats();
    assert_eq!(
        after.scene_iterations - before.scene_iterations,
        stats.agent_iterations,
        "width {width}: the agent-iterations dispatched are the pool's rows"
    );
    (outs, stats, after.submissions - before.submissions)
}

/// The pooled GPU path against the chunked GPU path on each group, for widths 1, 3, 5 and
/// 1000; `varies`: whether the schedule gives agents different iterations (checked), so that
/// some step of some width mixes iterations (none does otherwise: groups started together stay
/// in step).
fn check(
    what: &str,
    gpu: &mut GpuBackend,
    weights: &Weights,
    groups: &[SceneBatch],
    policy: &Policy,
    varies: bool,
) {
    let chunked: Vec<RefineOutput> = groups
        .iter()
        .map(|g| refine(gpu, &weights.config, g, policy).expect("chunked refine"))
        .collect();
    let mut iterations: Vec<i32> = chunked.iter().flat_map(|o| o.iterations.clone()).collect();
    iterations.sort_unstable();
    iterations.dedup();
    assert_eq!(
        iterations.len() >= 2,
        varies,
        "{what}: iterations {iterations:?}"
    );
    let mut any_mixed = false;
    for width in [1, 3, 5, 1000] {
        let (outs, stats, submissions) = pooled(gpu, weights, groups, width, policy);
        assert_eq!(outs.len(), groups.len(), "{what}, width {width}");
        for (g, (got, want)) in outs.iter().zip(&chunked).enumerate() {
            assert_same(&format!("{what}, width {width}, group {g}"), got, want);
        }
        // A start and a finish per piece, one submission per step (and one per growth of
        // the buffers while batches are held, at most one per start).
        let least = 2 * stats.starts + stats.steps;
        assert!(
            (least..=least + stats.starts).contains(&submissions),
            "{what}, width {width}: {submissions} submissions for {} starts and {} steps",
            stats.starts,
            stats.steps
        );
        let mixed = stats
            .rows
            .iter()
            .any(|rows| rows.iter().any(|r| r.iteration != rows[0].iteration));
        any_mixed |= mixed;
        eprintln!(
            "{what}, width {width}: {} steps, {submissions} submissions, mixed {mixed}",
            stats.steps
        );
    }
    assert_eq!(any_mixed, varies, "{what}: steps mix iterations");
}

/// A threshold halfway between two neighbouring initial mean scores near the median, so that
/// some scenes skip and others run.
fn threshold(gpu: &mut GpuBackend, weights: &Weights, batch: &SceneBatch) -> f32 {
    let i = weights.config.iterations;
    let out = refine(gpu, &weights.config, batch, &Policy::fixed(i)).expect("probe");
    let k = batch.modes;
    let mut q: Vec<f32> = (0..batch.agents())
        .map(|a| out.scores[a * (i + 1) * k..][..k].iter().sum::<f32>() / k as f32)
        .collect();
    q.sort_by(f32::total_cmp);
    let m = q.len() / 2;
    (q[m - 1] + q[m]) / 2.0
}

fn tiled(weights: &Arc<Weights>) -> Option<GpuBackend> {
    gpu_common::gpu_backend_with(weights, AttendKind::Tiled)
}

#[test]
fn pooled_gpu_steps_give_the_chunked_gpu_outputs_bit_for_bit() {
    // One agent per scene (av2: 8 scenes, one without lane points), and scenes of 1, 3 and 6
    // agents (ragged rows per started batch).
    for case in ["av2", "agents"] {
        let weights = weights(case);
        let Some(mut gpu) = tiled(&weights) else {
            return;
        };
        assert!(gpu.pools());
        let i = weights.config.iterations;
        let batch = scenes(case);
        let groups = groups_of(&batch, 2);
        // Mean scores against a threshold between them (some scenes skip) and the paper's stop
        // rule (on these untrained weights the default plateau rule stops every scene at once).
        let adaptive = Policy {
            reduce: ScoreReduce::Mean,
            stop: StopRule::Fall,
            ..Policy::adaptive(threshold(&mut gpu, &weights, &batch), i)
        };
        for (name, policy, varies) in [
            ("fixed", Policy::fixed(i), false),
            ("adaptive", adaptive.clone(), true),
            (
                "adaptive, budget 1.5",
                adaptive.clone().with_budget(1.5),
                true,
            ),
            ("fixed, budget 1.5", Policy::fixed(i).with_budget(1.5), true),
        ] {
            let what = format!("{case}, {name}");
            check(&what, &mut gpu, &weights, &groups, &policy, varies);
        }
    }
}

#[test]
fn pooled_gpu_steps_schedule_joint_scenes_whole_and_bit_for_bit() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/weights/argo1-joint.safetensors"
    );
    let weights = Arc::new(Weights::load(std::path::Path::new(path)).expect("joint weights"));
    let Some(mut gpu) = tiled(&weights) else {
        return;
    };
    let agents = AgentCount { min: 1, max: 3 };
    let set = traffic_set(
        SynthConfig::ARGO1,
        8,
        5,
        agents,
        Backbone::Kinematic,
        &mut |_| {},
    );
    let groups = groups_of(&set.batch, 2);
    let i = weights.config.iterations;
    for (name, policy) in [
        ("fixed", Policy::fixed(i)),
        ("adaptive", Policy::adaptive(0.9, i)),
    ] {
        let varies = !policy.fixed;
        check(
            &format!("joint, {name}"),
            &mut gpu,
            &weights,
            &groups,
            &policy,
            varies,
        );
    }
}

#[test]
fn a_batch_that_cannot_share_the_buffers_waits_and_a_taken_slot_is_refused() {
    let weights = weights("av2");
    let Some(mut gpu) = tiled(&weights) else {
        return;
    };
    let batch = scenes("av2");
    let groups = groups_of(&batch, 4);
    let i = weights.config.iterations;
    gpu.pool_reset();
    let first = gpu.pool_start(0, &groups[0], i).expect("start");
    assert_eq!(first.map(|q| q.len()), Some(4 * batch.modes));
    let taken = gpu
        .pool_start(0, &groups[1], i)
        .expect_err("slot 0 is taken");
    assert!(taken.to_string().contains("slot 0"), "{taken}");
    // Rows of another iteration count have another layout: not beside the held batch, but
    // alone once it has finished.
    assert_eq!(gpu.pool_start(1, &groups[1], i - 1).expect("start"), None);
    let mut out = RefineOutput::new(4, batch.modes, batch.steps, weights.config.segments, i);
    gpu.pool_finish(0, &groups[0], &mut out).expect("finish");
    assert!(
        gpu.pool_start(1, &groups[1], i - 1)
            .expect("start")
            .is_some()
    );
    let missing = gpu
        .pool_finish(0, &groups[0], &mut out)
        .expect_err("slot 0 is free");
    assert!(missing.to_string().contains("slot 0"), "{missing}");
    gpu.pool_reset();
}
