//! The GPU retrieval's box hierarchy (docs/gpu.md, "Retrieval index"): lane points far from
//! every anchor, before and after each scene's own, change nothing, bit for bit, on both
//! retrieval/attention kernels and for scenes whose agents share the map; lane points in no
//! order (every box spans the map) still give the CPU reference's neighbour counts and outputs.

mod common;
mod gpu_common;

use std::sync::Arc;

use common::{bits, fixture, grouped, scenes};
use gpu_common::assert_outputs_match;
use smartrefine::cpu::CpuBackend;
use smartrefine::gpu::{AdapterRequirement, AttendKind, GpuBackend};
use smartrefine::model::Weights;
use smartrefine::rng::StableRng;
use smartrefine::scene::{LanePoints, RefineOutput, SceneBatch};
use smartrefine::schedule::{Policy, refine};

fn assert_same(what: &str, a: &RefineOutput, b: &RefineOutput) {
    assert_eq!(a.edges, b.edges, "{what}: edges");
    assert_eq!(a.iterations, b.iterations, "{what}: iterations");
    assert_eq!(bits(&a.traj), bits(&b.traj), "{what}: traj");
    assert_eq!(bits(&a.scale), bits(&b.scale), "{what}: scale");
    assert_eq!(bits(&a.pi), bits(&b.pi), "{what}: pi");
    assert_eq!(bits(&a.scores), bits(&b.scores), "{what}: scores");
}

/// `batch` with `before` and `after` copies of each scene's own lane points (cycled) around
/// them, 5 km and more away, so that no anchor retrieves one.
fn with_far_points(batch: &SceneBatch, before: usize, after: usize) -> SceneBatch {
    let mut grown = batch.clone();
    let mut lanes = LanePoints::default();
    let mut offsets = vec![0];
    for s in 0..batch.scenes() {
        let own = batch.lane_range(s);
        let far = |count: usize, lanes: &mut LanePoints, side: f32| {
            for i in 0..count {
                let j = own.start + i % own.len();
                let at = lanes.len();
                lanes.extend_from(&batch.lanes, j..j + 1);
                let copy = (i / own.len()) as f32;
                lanes.positions[at][0] += side * (5_000.0 + 1_000.0 * copy);
            }
        };
        far(before, &mut lanes, -1.0);
        lanes.extend_from(&batch.lanes, own.clone());
        far(after, &mut lanes, 1.0);
        offsets.push(lanes.len());
    }
    grown.lanes = lanes;
    grown.lane_offsets = offsets;
    grown
}

/// `batch` with each scene's lane points in a random order.
fn shuffled(batch: &SceneBatch, seed: u64) -> SceneBatch {
    let mut rng = StableRng::new(seed, 0);
    let mut out = batch.clone();
    let mut lanes = LanePoints::default();
    for s in 0..batch.scenes() {
        let mut order: Vec<usize> = batch.lane_range(s).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i + 1));
        }
        for j in order {
            lanes.extend_from(&batch.lanes, j..j + 1);
        }
    }
    out.lanes = lanes;
    out
}

#[test]
fn far_lane_points_change_nothing_and_any_order_stays_exact() {
    let weights =
        Arc::new(Weights::load(&fixture("bench32.weights.safetensors")).expect("weights"));
    let Some(mut auto) = gpu_common::gpu_backend(&weights) else {
        return;
    };
    let config = &weights.config;
    let policy = Policy::fixed(config.iterations);
    let batch = scenes("bench32");
    // 1,500 points before each scene's own (so they start inside a chunk) and 36,000 after:
    // more than 32 super-chunks per scene, several windows of either kernel.
    let far = with_far_points(&batch, 1_500, 36_000);
    assert!(far.lane_range(0).len() > 32 * 32 * 32);
    for kind in [AttendKind::Tiled, AttendKind::PerNeighbour] {
        let Ok(mut gpu) = GpuBackend::with_attend(weights.clone(), AdapterRequirement::Any, kind)
        else {
            eprintln!("{kind:?} kernel unavailable on this adapter");
            continue;
        };
        let want = refine(&mut gpu, config, &batch, &policy).unwrap();
        let got = refine(&mut gpu, config, &far, &policy).unwrap();
        assert_same(&format!("{kind:?} kernel, far lane points"), &got, &want);
    }
    // Agents sharing a map with far points: what they compute without them.
    let sizes = [1, 3, 2, 5, 4, 1, 4, 3, 5, 4];
    let multi = grouped(&batch, &sizes);
    let want = refine(&mut auto, config, &multi, &policy).unwrap();
    let got = refine(
        &mut auto,
        config,
        &with_far_points(&multi, 700, 5_000),
        &policy,
    )
    .unwrap();
    assert_same("multi-agent scenes, far lane points", &got, &want);
    // Points in no order: the boxes span the map, the walk reads everything, still exact.
    let mixed = shuffled(&batch, 3);
    let got = refine(&mut auto, config, &mixed, &policy).unwrap();
    let mut cpu = CpuBackend::new(weights.clone());
    let want = refine(&mut cpu, config, &mixed, &policy).unwrap();
    assert_outputs_match("lane points in no order", &got, &want);
}
