//! The built-in backbones. Kinematic: shapes and ranges, the kinematics it reads from a
//! history. Lanes: proposals follow the lane graph, a stop line gives a stopping proposal, the
//! agent off every lane gets the kinematic hypotheses. Both: determinism, reproducible from a
//! batch, accuracy on a fixed synthetic set (the lanes backbone far ahead of the kinematic one).

use glam::DVec2;
use smartrefine::data::backbone::{
    Backbone, FEATURES, MODES, estimate, propose, propose_kinematic, propose_stored,
};
use smartrefine::data::lane_graph::{GraphLane, LaneGraph};
use smartrefine::data::synth::{DT, SynthConfig, Turn, generate_scenes};
use smartrefine::data::synthetic_set_with;
use smartrefine::metrics::evaluate;

/// A history of `h` steps on a circle of radius `r` (straight when infinite) at `speed`,
/// ending at the origin heading along +x.
fn arc(h: usize, speed: f64, r: f64) -> Vec<[f64; 2]> {
    (0..h)
        .map(|i| {
            let back = (h - 1 - i) as f64 * DT * speed;
            if r.is_infinite() {
                [-back, 0.0]
            } else {
                let a = back / r;
                [-r * a.sin(), r * (1.0 - a.cos())]
            }
        })
        .collect()
}

#[test]
fn shapes_ranges_and_probabilities() {
    for (h, t) in [(20, 30), (50, 60)] {
        let p = propose_kinematic(&arc(h, 9.0, 40.0), None, t);
        assert_eq!(p.traj.len(), MODES * t * 2);
        assert_eq!(p.embed.len(), MODES * FEATURES);
        assert_eq!(p.prob.len(), MODES);
        assert!((p.prob.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(p.traj.iter().chain(&p.embed).all(|v| v.is_finite()));
        assert!(p.embed.iter().all(|v| v.abs() <= 5.0));
        // Each mode's one-hot slot is set in its own feature row.
        for m in 0..MODES {
            assert_eq!(p.embed[m * FEATURES + 24 + m], 1.0);
        }
    }
    // Degenerate inputs still give well-formed output.
    let standing = propose_kinematic(&vec![[0.0, 0.0]; 20], None, 30);
    assert!(
        standing.traj[..60].iter().all(|&v| v == 0.0),
        "constant velocity at rest stays"
    );
    assert_eq!(propose_kinematic(&[], None, 30).traj.len(), MODES * 60);
}

#[test]
fn reads_speed_and_yaw_rate_from_the_history() {
    let k = estimate(&arc(20, 10.0, f64::INFINITY), &[true; 20]);
    assert!(
        (k.speed - 10.0).abs() < 1e-9 && k.yaw_rate.abs() < 1e-9,
        "{k:?}"
    );
    let k = estimate(&arc(20, 8.0, 40.0), &[true; 20]);
    assert!((k.speed - 8.0).abs() < 0.05, "{k:?}");
    assert!((k.yaw_rate - 8.0 / 40.0).abs() < 0.01, "{k:?}");
    // Constant velocity continues the line; constant yaw rate continues the circle.
    let p = propose_kinematic(&arc(20, 10.0, f64::INFINITY), None, 30);
    let end = &p.traj[58..60];
    assert!(
        (end[0] - 30.0).abs() < 1e-4 && end[1].abs() < 1e-4,
        "{end:?}"
    );
    let r = 40.0;
    let p = propose_kinematic(&arc(20, 8.0, r), None, 30);
    let ctrv = &p.traj[3 * 60..4 * 60];
    let (x, y) = (f64::from(ctrv[58]), f64::from(ctrv[59]));
    let off_circle = (x * x + (y - r) * (y - r)).sqrt() - r;
    assert!(off_circle.abs() < 0.3, "{off_circle} m off the circle");
    // Gaps in the history are skipped.
    let mut valid = [true; 20];
    valid[17] = false;
    valid[18] = false;
    let k = estimate(&arc(20, 10.0, f64::INFINITY), &valid);
    assert!((k.speed - 10.0).abs() < 1e-9);
}

#[test]
fn deterministic_and_reproducible_from_a_batch() {
    for backbone in [Backbone::Lanes, Backbone::Kinematic] {
        let set = synthetic_set_with(SynthConfig::ARGO1, 30, 4, backbone, &mut |_| {});
        assert_eq!(set.batch.metadata["backbone"], backbone.name());
        reproduces(&set.batch, &set.scenes, backbone);
    }
}

fn reproduces(
    b: &smartrefine::scene::SceneBatch,
    scenes: &[smartrefine::data::synth::SynthScene],
    backbone: Backbone,
) {
    let h = b.history_steps().unwrap();
    for s in 0..b.scenes() {
        let history = &b.history.as_ref().unwrap()[s * h * 2..(s + 1) * h * 2];
        let again = propose_stored(backbone, history, None, &scenes[s].graph, b.steps);
        assert_eq!(again.traj, b.traj_of(s));
        assert_eq!(again.embed, b.embed_of(s));
        assert_eq!(
            again.prob,
            b.prob.as_ref().unwrap()[s * MODES..(s + 1) * MODES]
        );
    }
}

#[test]
fn accuracy_on_a_fixed_set_is_in_its_measured_band() {
    // Kinematic, measured on these sets (seed 2024, 400 scenes): argo1 minFDE 1.63 m, av2 6.54 m.
    // The bands leave +-10% for deliberate tuning; a change outside them changes what
    // refinement sees.
    for (config, lo, hi) in [
        (SynthConfig::ARGO1, 1.44, 1.76),
        (SynthConfig::AV2, 5.9, 7.2),
    ] {
        let set = synthetic_set_with(config, 400, 2024, Backbone::Kinematic, &mut |_| {});
        let m = evaluate(&set.batch, &set.batch.traj, None).unwrap();
        eprintln!(
            "{config}: minADE {:.3} minFDE {:.3} MR {:.3} brier {:.3}",
            m.min_ade, m.min_fde, m.miss_rate, m.brier_min_fde
        );
        assert!(
            (lo..hi).contains(&m.min_fde),
            "{config}: minFDE {}",
            m.min_fde
        );
        // Imperfect on purpose: it misses often enough for refinement to matter.
        assert!(m.miss_rate > 0.1, "{config}: MR {}", m.miss_rate);
    }
}

#[test]
fn the_lanes_backbone_is_far_ahead_of_the_kinematic_one() {
    // Measured on seed 2024, 400 scenes: argo1 0.706 m against 1.632 m, av2 2.429 m against
    // 6.542 m (docs/synthetic.md's backbone table has a held-out set).
    for config in [SynthConfig::ARGO1, SynthConfig::AV2] {
        let fde = |backbone| {
            let set = synthetic_set_with(config, 400, 2024, backbone, &mut |_| {});
            evaluate(&set.batch, &set.batch.traj, None).unwrap()
        };
        let (lanes, kinematic) = (fde(Backbone::Lanes), fde(Backbone::Kinematic));
        eprintln!(
            "{config}: lanes minFDE {:.3} MR {:.3}, kinematic {:.3} MR {:.3}",
            lanes.min_fde, lanes.miss_rate, kinematic.min_fde, kinematic.miss_rate
        );
        assert!(lanes.min_fde < 0.6 * kinematic.min_fde, "{config}");
        assert!(lanes.miss_rate < kinematic.miss_rate, "{config}");
    }
}

/// Distance from `p` to the nearest centerline of `graph`.
fn off_lanes(graph: &LaneGraph, p: DVec2) -> f64 {
    let mut best = f64::INFINITY;
    for lane in &graph.lanes {
        for w in lane.points.windows(2) {
            let ab = w[1] - w[0];
            let u = ((p - w[0]).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
            best = best.min(p.distance(w[0] + ab * u));
        }
    }
    best
}

#[test]
fn proposals_follow_the_lane_graph() {
    // On maps without lane changes (neighbours removed), every proposal point lies within a
    // lane width (2.9-4.2 m on synthetic maps) of a centerline, and no mode is kinematic. Where
    // a map ends ahead of the agent, proposals go on straight: points beyond it are not checked.
    for config in [SynthConfig::ARGO1, SynthConfig::AV2] {
        for mut scene in generate_scenes(config, 60, 11) {
            for lane in &mut scene.graph.lanes {
                lane.left = None;
                lane.right = None;
            }
            let p = propose(
                Backbone::Lanes,
                &scene.history,
                None,
                &scene.graph,
                config.future_steps,
            );
            for m in 0..MODES {
                assert_eq!(p.embed[m * FEATURES + 24], 1.0, "mode {m} follows a lane");
            }
            let end = scene
                .graph
                .lanes
                .iter()
                .flat_map(|l| l.points.iter().map(|q| q.x))
                .fold(f64::NEG_INFINITY, f64::max);
            for q in p.traj.chunks_exact(2) {
                let point = DVec2::new(f64::from(q[0]), f64::from(q[1]));
                if point.x > end - 5.0 {
                    continue;
                }
                let d = off_lanes(&scene.graph, point);
                assert!(d < 2.9, "{config}: {point} is {d:.2} m off every lane");
            }
        }
    }
}

/// A straight lane along +x from `x0` to `x1`.
fn lane(x0: f64, x1: f64, successors: Vec<usize>, predecessors: Vec<usize>) -> GraphLane {
    GraphLane {
        points: (0..=((x1 - x0) / 2.0) as usize)
            .map(|i| DVec2::new(x0 + 2.0 * i as f64, 0.0))
            .collect(),
        successors,
        predecessors,
        left: None,
        right: None,
        is_intersection: false,
        turn: Turn::None,
        stop_at_end: false,
    }
}

#[test]
fn a_stop_line_gives_a_stopping_proposal() {
    // 8 m/s, 24 m before a stop line: one proposal is at the line, below 0.5 m/s, after 6 s.
    let mut approach = lane(-60.0, 24.0, vec![1], vec![]);
    approach.stop_at_end = true;
    let graph = LaneGraph {
        lanes: vec![approach, lane(24.0, 200.0, vec![], vec![0])],
    };
    let history = arc(50, 8.0, f64::INFINITY);
    let p = propose(Backbone::Lanes, &history, None, &graph, 60);
    let stops: Vec<usize> = (0..MODES)
        .filter(|&m| {
            let t = &p.traj[m * 120..(m + 1) * 120];
            let (end, before) = (f64::from(t[118]), f64::from(t[116]));
            (21.0..24.0).contains(&end) && (end - before).abs() < 0.05
        })
        .collect();
    assert!(
        !stops.is_empty(),
        "no proposal stops at the line: {:?}",
        p.traj
    );
    // Its feature names the stop-line profile (slot 45) and the stop line ahead (slot 33).
    let m = stops[0];
    assert_eq!(p.embed[m * FEATURES + 45], 1.0);
    assert_eq!(p.embed[m * FEATURES + 33], 1.0);
    // Without the stop line, nothing stands still there.
    let mut free = graph.clone();
    free.lanes[0].stop_at_end = false;
    let q = propose(Backbone::Lanes, &history, None, &free, 60);
    assert!(q.traj != p.traj);
}

#[test]
fn forks_give_every_branch_and_no_lane_gives_kinematic_hypotheses() {
    // A fork 4 m ahead: one branch straight on, one bending left.
    let left: Vec<DVec2> = (0..30)
        .map(|i| {
            let a = i as f64 * 0.05;
            DVec2::new(4.0 + 20.0 * libm::sin(a), 20.0 * (1.0 - libm::cos(a)))
        })
        .collect();
    let mut branch = lane(0.0, 1.0, vec![], vec![0]);
    branch.points = left;
    branch.turn = Turn::Left;
    let graph = LaneGraph {
        lanes: vec![
            lane(-40.0, 4.0, vec![1, 2], vec![]),
            lane(4.0, 120.0, vec![], vec![0]),
            branch,
        ],
    };
    let history = arc(20, 8.0, f64::INFINITY);
    let p = propose(Backbone::Lanes, &history, None, &graph, 30);
    let ends: Vec<(f32, f32)> = (0..MODES)
        .map(|m| (p.traj[m * 60 + 58], p.traj[m * 60 + 59]))
        .collect();
    assert!(
        ends.iter().any(|e| e.1.abs() < 0.5 && e.0 > 25.0),
        "{ends:?}"
    );
    assert!(ends.iter().any(|e| e.1 > 2.0), "{ends:?}");
    assert!((p.prob.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    // Every lane far away: the kinematic hypotheses, marked as not on a lane.
    let mut far = graph.clone();
    for lane in &mut far.lanes {
        for q in &mut lane.points {
            q.y += 50.0;
        }
    }
    let k = propose(Backbone::Lanes, &history, None, &far, 30);
    assert!((0..MODES).all(|m| k.embed[m * FEATURES + 24] == 0.0));
    let again = propose(Backbone::Lanes, &history, None, &far, 30);
    assert_eq!(k, again);
}
