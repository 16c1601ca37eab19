//! The GPU path against the CPU reference on generated batches that sweep awkward sizes: one
//! anchor with 0, 1, 63, 64, 65 and thousands of neighbours, scenes without lane points, batches
//! of 1, 7 and 1,000 scenes, the sizes (K, T, N, D) of both fixture weight files, and chunked
//! runs. The geometry is controlled: the offset head is zeroed so that anchors stay put, and
//! every lane point keeps at least 5 cm from every retrieval radius of every iteration, so
//! neighbour counts cannot legitimately differ between the paths.

mod common;
mod gpu_common;

use std::sync::Arc;

use common::*;
use gpu_common::*;
use smartrefine::cpu::CpuBackend;
use smartrefine::geometry::{anchor, distance, path_length, to_scene_frame};
use smartrefine::model::Weights;
use smartrefine::rng::StableRng;
use smartrefine::scene::SceneBatch;
use smartrefine::schedule::{Policy, refine};

/// Smallest distance kept between a lane point and any radius, metres.
const MARGIN: f32 = 0.05;

/// Fixture weights whose offset head is zero: trajectories, anchors and radii never move.
fn still_weights(case: &str) -> Arc<Weights> {
    let mut w = (*weights(case)).clone();
    w.offset_loc.second.weight.fill(0.0);
    w.offset_loc.second.bias.fill(0.0);
    Arc::new(w)
}

/// What one generated scene holds.
struct SceneSpec {
    /// Lane points placed within 1.5 m of mode 0's first anchor (inside every radius, >= 2 m).
    near: usize,
    /// Lane points scattered over the scene, kept clear of every radius boundary and out of
    /// reach of mode 0's first anchor.
    scattered: usize,
}

/// A batch of scenes, mode k heading along angle k * 2 pi / K at 1 m per step (path length
/// T metres, so the radii run from 10 m down to the 2 m floor over the iterations).
fn generate(weights: &Weights, modes: usize, specs: &[SceneSpec], seed: u64) -> SceneBatch {
    let c = &weights.config;
    let (t, d) = (c.future_steps, c.embed_dim);
    let mut rng = StableRng::new(seed, 0);
    let mut batch = SceneBatch::empty(modes, t, d);
    let speed = 30.0 / t as f32;
    for spec in specs {
        let origin = [
            rng.uniform(-50.0, 50.0) as f32,
            rng.uniform(-50.0, 50.0) as f32,
        ];
        let heading = rng.uniform(-3.0, 3.0) as f32;
        let mut traj = Vec::with_capacity(modes * t * 2);
        for k in 0..modes {
            let angle = k as f32 * std::f32::consts::TAU / modes as f32;
            for step in 0..t {
                let r = (step + 1) as f32 * speed;
                traj.extend([r * angle.cos(), r * angle.sin()]);
            }
        }
        batch
            .embed
            .extend((0..modes * d).map(|_| rng.uniform(-1.0, 1.0) as f32));
        // Every anchor and radius of every iteration, as the reference forms them.
        let mut anchors = Vec::new();
        for k in 0..modes {
            let mode = &traj[k * t * 2..(k + 1) * t * 2];
            let scene = to_scene_frame(mode, origin, heading);
            let radii: Vec<f32> = (0..c.iterations)
                .map(|i| c.radius(i, path_length(mode)))
                .collect();
            for s in 0..c.segments {
                anchors.push((anchor(&scene, c, s).position, radii.clone()));
            }
        }
        let clear = |p: [f32; 2]| {
            anchors.iter().all(|(a, radii)| {
                let dist = distance(p, *a);
                radii.iter().all(|r| (dist - r).abs() > MARGIN)
            })
        };
        let centre = anchors[0].0;
        let mut points = Vec::new();
        while points.len() < spec.near {
            let (r, phi) = (
                rng.uniform(0.0, 1.5) as f32,
                rng.uniform(0.0, std::f64::consts::TAU) as f32,
            );
            let p = [centre[0] + r * phi.cos(), centre[1] + r * phi.sin()];
            if clear(p) {
                points.push(p);
            }
        }
        let mut scattered = 0;
        while scattered < spec.scattered {
            let p = [
                origin[0] + rng.uniform(-40.0, 40.0) as f32,
                origin[1] + rng.uniform(-40.0, 40.0) as f32,
            ];
            if clear(p) && distance(p, centre) > c.r_hi + MARGIN {
                points.push(p);
                scattered += 1;
            }
        }
        for p in points {
            batch.lanes.positions.push(p);
            batch
                .lanes
                .vectors
                .push([rng.uniform(-2.0, 2.0) as f32, rng.uniform(-2.0, 2.0) as f32]);
            batch.lanes.is_intersection.push(rng.below(2) as u8);
            batch.lanes.turn_direction.push(rng.below(3) as u8);
            batch.lanes.traffic_control.push(rng.below(2) as u8);
        }
        batch.lane_offsets.push(batch.lanes.len());
        batch.traj.extend(traj);
        batch.agent_origin.push(origin);
        batch.agent_heading.push(heading);
    }
    batch.validate().expect("generated batch is valid");
    batch
}

/// Neighbours of mode 0's first anchor at iteration 0, `edges[s, 0, 0, 0]`.
fn first_anchor_counts(edges: &[i32], scenes: usize) -> Vec<i32> {
    let per = edges.len() / scenes.max(1);
    (0..scenes).map(|s| edges[s * per]).collect()
}

#[test]
fn neighbour_counts_sweep_awkward_sizes_on_both_weight_files() {
    let sizes = [0usize, 1, 63, 64, 65, 3000];
    for (case, seed) in [("argo1", 7u64), ("av2", 11)] {
        let weights = still_weights(case);
        let Some(mut gpu) = gpu_backend(&weights) else {
            return;
        };
        let mut specs: Vec<SceneSpec> = sizes
            .iter()
            .map(|&near| SceneSpec {
                near,
                scattered: 40,
            })
            .collect();
        specs.push(SceneSpec {
            near: 0,
            scattered: 0,
        });
        let batch = generate(&weights, 3, &specs, seed);
        let policy = Policy::fixed(weights.config.iterations);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        let mut cpu = CpuBackend::new(weights.clone());
        let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match(&format!("{case} sweep"), &got, &want);
        let counts = first_anchor_counts(&want.edges, batch.scenes());
        for (s, &near) in sizes.iter().enumerate() {
            assert_eq!(
                counts[s] as usize, near,
                "{case} scene {s}: neighbours of one anchor"
            );
        }
        assert_eq!(
            counts[sizes.len()],
            0,
            "{case}: a scene without lane points"
        );
        eprintln!("{case}: first-anchor neighbours per scene {counts:?}");
    }
}

#[test]
fn batches_of_one_and_seven_scenes_reuse_one_backend() {
    let weights = still_weights("argo1");
    let Some(mut gpu) = gpu_backend(&weights) else {
        return;
    };
    let mut cpu = CpuBackend::new(weights.clone());
    let policy = Policy::fixed(weights.config.iterations);
    for (scenes, seed) in [(7usize, 3u64), (1, 5), (7, 9)] {
        let specs: Vec<SceneSpec> = (0..scenes)
            .map(|s| SceneSpec {
                near: [65, 0, 64, 1, 63, 130, 2][s],
                scattered: 25 * s,
            })
            .collect();
        let batch = generate(&weights, 6, &specs, seed);
        let got = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
        let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
        assert_outputs_match(&format!("batch of {scenes}"), &got, &want);
    }
}

#[test]
fn a_thousand_scenes_in_chunks_give_identical_results() {
    let weights = still_weights("av2");
    let Some(mut gpu) = gpu_backend(&weights) else {
        return;
    };
    let specs: Vec<SceneSpec> = (0..1000)
        .map(|s| SceneSpec {
            near: s % 5,
            scattered: s % 7,
        })
        .collect();
    let batch = generate(&weights, 1, &specs, 13);
    let policy = Policy::fixed(1);
    let whole = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
    gpu.set_scene_cap(Some(300));
    let chunked = refine(&mut gpu, &weights.config, &batch, &policy).unwrap();
    assert_eq!(
        chunked, whole,
        "chunks of 300 scenes must reproduce the whole batch exactly"
    );
    let mut cpu = CpuBackend::new(weights.clone());
    let want = refine(&mut cpu, &weights.config, &batch, &policy).unwrap();
    assert_outputs_match("1000 scenes", &whole, &want);
    assert_eq!(gpu.stats().scene_iterations, 2000);
}
