//! The joint model against its PyTorch twin (`train/smartrefine_train/joint.py`, docs/joint.md):
//! the fixture `tests/fixtures/joint.*` (scenes of 1, 2, 8 and 30 agents, av2 sizes, five fixed
//! iterations; tests/fixtures/README.md). The reference must find every pair's `t*` (`closest`)
//! and every neighbour count exactly and every output within 5e-4 + 1e-4 |ref| per element, after
//! every iteration; the fused path its final outputs and neighbour counts the same way.

use crate::common::{
    ATOL, Expected, RTOL, assert_close, assert_exact, max_abs_err, scenes, weights,
};
use smartrefine::cpu::joint::{Interaction, iterate_joint_scene_observed};
use smartrefine::cpu::refine::start_scene;
use smartrefine::engine::{Device, Engine};
use smartrefine::geometry::{closest_step, to_scene_frame};
use smartrefine::schedule::Policy;

#[test]
fn the_reference_equals_the_pytorch_twin_iteration_by_iteration() {
    let weights = weights("joint");
    assert!(weights.is_joint());
    let batch = scenes("joint");
    let expected = Expected::load("joint");
    let (a, k, t) = (batch.agents(), batch.modes, batch.steps);
    let (n, iterations) = (weights.config.segments, weights.config.iterations);
    let per_segment = weights.config.steps_per_segment();
    assert_eq!((batch.scenes(), a), (4, 41));

    // Pair p of the fixture: by scene, then query, then source != query, ascending.
    let mut pair_base = Vec::new();
    let mut pairs = 0;
    for s in 0..batch.scenes() {
        pair_base.push(pairs);
        let m = batch.agent_range(s).len();
        pairs += m * (m - 1);
    }
    let mut closest = vec![-1i32; iterations * n * k * pairs];
    let mut states: Vec<_> = (0..a)
        .map(|agent| start_scene(&weights, &batch, agent, iterations).0)
        .collect();
    let mut traj_iter = vec![0.0f32; a * (iterations + 1) * k * t * 2];
    let mut scale_iter = vec![0.0f32; a * iterations * k * t * 2];
    let mut pi_iter = vec![0.0f32; a * iterations * k];
    let per = k * t * 2;
    for (agent, state) in states.iter().enumerate() {
        traj_iter[agent * (iterations + 1) * per..][..per].copy_from_slice(&state.traj);
    }
    for i in 0..iterations {
        for s in 0..batch.scenes() {
            let range = batch.agent_range(s);
            let m = range.len();
            let mut observe = |o: Interaction| {
                for qa in 0..m {
                    for sb in (0..m).filter(|&b| b != qa) {
                        let p = pair_base[s] + qa * (m - 1) + sb - usize::from(sb > qa);
                        let at = ((i * n + o.segment) * k + o.mode) * pairs + p;
                        // The fixture counts t* from the segment's first step.
                        closest[at] = (o.closest[qa * m + sb] - o.segment * per_segment) as i32;
                    }
                }
            };
            iterate_joint_scene_observed(
                &weights,
                &batch,
                s,
                &mut states[range.clone()],
                i,
                &mut observe,
            );
        }
        for (agent, state) in states.iter().enumerate() {
            traj_iter[(agent * (iterations + 1) + i + 1) * per..][..per]
                .copy_from_slice(&state.traj);
            scale_iter[(agent * iterations + i) * per..][..per].copy_from_slice(&state.scale);
            pi_iter[(agent * iterations + i) * k..][..k].copy_from_slice(&state.pi);
        }
    }

    // t* first: a flipped decision explains any difference after it.
    let want = expected.i32("closest");
    let (_, gap) = expected.f32("closest_gap");
    let flips: Vec<String> = (0..want.len())
        .filter(|&j| want[j] != closest[j])
        .map(|j| {
            format!(
                "element {j}: {} for {} (gap {:.1e})",
                closest[j], want[j], gap[j]
            )
        })
        .collect();
    assert!(
        flips.is_empty(),
        "{} t* decisions differ: {:?}",
        flips.len(),
        &flips[..flips.len().min(5)]
    );
    let edges: Vec<i32> = states.iter().flat_map(|s| s.edges.clone()).collect();
    assert_exact(
        "joint edges",
        &edges,
        &expected.i32("edges"),
        &[a, iterations, n, k],
    );
    for (name, got) in [
        ("traj_iter", &traj_iter),
        ("scale_iter", &scale_iter),
        ("pi_iter", &pi_iter),
    ] {
        let (shape, want) = expected.f32(name);
        assert_close(&format!("reference {name}"), got, &want, &shape, ATOL, RTOL);
        eprintln!(
            "reference {name}: max |err| {:.3e}",
            max_abs_err(got, &want)
        );
    }

    // The engine's run of the same: the final outputs and the scores.
    let mut engine = Engine::new((*weights).clone(), Device::Reference).expect("engine");
    let out = engine
        .refine(&batch, &Policy::fixed(iterations))
        .expect("refine");
    assert_eq!(
        out.traj,
        traj_iter[..]
            .chunks(per)
            .skip(iterations)
            .step_by(iterations + 1)
            .flatten()
            .copied()
            .collect::<Vec<_>>()
    );
    compare_outputs("reference", &out, &expected);
}

fn compare_outputs(path: &str, out: &smartrefine::scene::RefineOutput, expected: &Expected) {
    for name in ["traj", "scale", "pi", "scores"] {
        let (shape, want) = expected.f32(name);
        let got = match name {
            "traj" => &out.traj,
            "scale" => &out.scale,
            "pi" => &out.pi,
            _ => &out.scores,
        };
        assert_close(&format!("{path} {name}"), got, &want, &shape, ATOL, RTOL);
        eprintln!("{path} {name}: max |err| {:.3e}", max_abs_err(got, &want));
    }
    let shape = expected.file.shape("edges").unwrap().to_vec();
    assert_exact(
        &format!("{path} edges"),
        &out.edges,
        &expected.i32("edges"),
        &shape,
    );
}

#[test]
fn the_fused_path_equals_the_pytorch_twin() {
    let weights = weights("joint");
    let batch = scenes("joint");
    let expected = Expected::load("joint");
    let config = &weights.config;
    let (k, t, iterations) = (batch.modes, batch.steps, config.iterations);
    let per_segment = config.steps_per_segment();
    let mut engine = Engine::new((*weights).clone(), Device::Cpu).expect("engine");
    let out = engine
        .refine(&batch, &Policy::fixed(iterations))
        .expect("refine");
    compare_outputs("fused", &out, &expected);

    // Iteration i starts from the trajectories after i iterations: the fused path decides t*
    // with the shared `pair_geometry` on those, so its decisions are these.
    let (_, traj_iter) = expected.f32("traj_iter");
    let want = expected.i32("closest");
    let per = k * t * 2;
    let mut at = 0;
    let mut worst: f32 = 0.0;
    for i in 0..iterations {
        let start = engine.refine(&batch, &Policy::fixed(i)).expect("refine");
        let want_i: Vec<f32> = (0..batch.agents())
            .flat_map(|a| traj_iter[(a * (iterations + 1) + i) * per..][..per].to_vec())
            .collect();
        assert_close(
            &format!("fused traj after {i}"),
            &start.traj,
            &want_i,
            &[batch.agents(), k, t, 2],
            ATOL,
            RTOL,
        );
        worst = worst.max(max_abs_err(&start.traj, &want_i));
        let scene_trajs: Vec<Vec<Vec<[f32; 2]>>> = (0..batch.agents())
            .map(|a| {
                (0..k)
                    .map(|m| {
                        let y = &start.traj[(a * k + m) * t * 2..][..t * 2];
                        to_scene_frame(y, batch.agent_origin[a], batch.agent_heading[a])
                    })
                    .collect()
            })
            .collect();
        for s in 0..config.segments {
            let steps = s * per_segment..(s + 1) * per_segment;
            for m in 0..k {
                for scene in 0..batch.scenes() {
                    for qa in batch.agent_range(scene) {
                        for sb in batch.agent_range(scene).filter(|&b| b != qa) {
                            let (step, _) = closest_step(
                                &scene_trajs[qa][m],
                                &scene_trajs[sb][m],
                                steps.clone(),
                            );
                            assert_eq!(
                                (step - steps.start) as i32,
                                want[at],
                                "closest element {at}"
                            );
                            at += 1;
                        }
                    }
                }
            }
        }
    }
    assert_eq!(at, want.len());
    eprintln!("fused traj_iter: max |err| {worst:.3e}; every t* as the fixture's");
}
