//! The joint metrics against the av2 API's numbers (tests/fixtures/joint_metrics.json, written by
//! scripts/joint_metrics_expected.py with the av2 package), and their input checks.

use serde_json::Value;

use super::*;

struct Fixture {
    json: Value,
    offsets: Vec<usize>,
    traj: Vec<f32>,
    prob: Vec<f32>,
    gt: Vec<f32>,
    gt_valid: Vec<u8>,
    origin: Vec<[f32; 2]>,
    heading: Vec<f32>,
}

fn floats(v: &Value) -> Vec<f32> {
    let values = v.as_array().expect("an array");
    values.iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

fn ints(v: &Value) -> Vec<usize> {
    let values = v.as_array().expect("an array");
    values
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect()
}

fn fixture() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/joint_metrics.json"
    );
    let json: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let origin = floats(&json["agent_origin"]);
    Fixture {
        offsets: ints(&json["agent_offsets"]),
        traj: floats(&json["traj"]),
        prob: floats(&json["prob"]),
        gt: floats(&json["gt"]),
        gt_valid: ints(&json["gt_valid"]).iter().map(|&v| v as u8).collect(),
        origin: origin.chunks_exact(2).map(|p| [p[0], p[1]]).collect(),
        heading: floats(&json["agent_heading"]),
        json,
    }
}

impl Fixture {
    fn input(&self) -> JointInput<'_> {
        JointInput {
            modes: self.json["modes"].as_u64().unwrap() as usize,
            steps: self.json["steps"].as_u64().unwrap() as usize,
            agent_offsets: &self.offsets,
            traj: &self.traj,
            prob: &self.prob,
            gt: &self.gt,
            gt_valid: Some(&self.gt_valid),
            agent_origin: &self.origin,
            agent_heading: &self.heading,
        }
    }
}

fn close(ours: f64, theirs: f64, what: &str) {
    assert!(
        (ours - theirs).abs() <= 1e-9 * (1.0 + theirs.abs()),
        "{what}: ours {ours}, av2 {theirs}"
    );
}

#[test]
fn every_scene_equals_the_av2_api() {
    let f = fixture();
    let input = f.input();
    let expected = f.json["scenes"].as_array().unwrap();
    assert_eq!(expected.len(), f.offsets.len() - 1);
    let mut collided = 0;
    for (s, e) in expected.iter().enumerate() {
        let ours = scene_joint(&input, s).expect("every scene has an observed agent");
        for (name, values) in [
            ("world_fde", &ours.world_fde),
            ("world_ade", &ours.world_ade),
            ("world_brier_fde", &ours.world_brier_fde),
        ] {
            let theirs = e[name].as_array().unwrap();
            assert_eq!(values.len(), theirs.len());
            for (k, (a, b)) in values.iter().zip(theirs).enumerate() {
                close(*a, b.as_f64().unwrap(), &format!("scene {s} {name}[{k}]"));
            }
        }
        for (name, value) in [
            ("best_world", ours.best_world),
            ("agents", ours.agents),
            ("missed", ours.missed),
            ("collided", ours.collided),
        ] {
            assert_eq!(value as u64, e[name].as_u64().unwrap(), "scene {s} {name}");
        }
        collided += ours.collided;
    }
    assert!(
        collided > 2 && collided < input.agents(),
        "the fixture has both kinds"
    );
}

#[test]
fn the_averages_equal_the_av2_api_and_do_not_depend_on_chunks() {
    let f = fixture();
    let input = f.input();
    let m = evaluate_joint(&input).unwrap();
    let e = &f.json["metrics"];
    assert_eq!(m.scenes as u64, e["scenes"].as_u64().unwrap());
    assert_eq!(m.agents as u64, e["agents"].as_u64().unwrap());
    for (name, value) in [
        ("avg_min_fde", m.avg_min_fde),
        ("avg_min_ade", m.avg_min_ade),
        ("actor_miss_rate", m.actor_miss_rate),
        ("avg_brier_min_fde", m.avg_brier_min_fde),
        ("actor_collision_rate", m.actor_collision_rate),
    ] {
        close(value, e[name].as_f64().unwrap(), name);
    }
    // Scene by scene, each a chunk of its own, as `eval` streams whole scenes.
    let (k, t) = (input.modes, input.steps);
    let mut sum = JointSum::default();
    for s in 0..f.offsets.len() - 1 {
        let (a0, a1) = (f.offsets[s], f.offsets[s + 1]);
        let offsets = [0, a1 - a0];
        let chunk = JointInput {
            agent_offsets: &offsets,
            traj: &f.traj[a0 * k * t * 2..a1 * k * t * 2],
            prob: &f.prob[a0 * k..a1 * k],
            gt: &f.gt[a0 * t * 2..a1 * t * 2],
            gt_valid: Some(&f.gt_valid[a0 * t..a1 * t]),
            agent_origin: &f.origin[a0..a1],
            agent_heading: &f.heading[a0..a1],
            ..input
        };
        sum.add(&chunk).unwrap();
    }
    assert_eq!(sum.metrics(), m);
}

#[test]
fn a_collision_needs_the_same_step_and_the_scene_frame() {
    // Two agents 10 m apart facing each other: agent 1 at (10, 0) heading pi. Agent 0 drives to
    // (5, 0) at step 1; agent 1 reaches scene (5.5, 0) at step 1 (0.5 m: a collision), but only
    // in the scene frame - in their own frames both are near (5, 0) at every step.
    let offsets = [0, 2];
    let traj0 = [2.5f32, 0.0, 5.0, 0.0];
    let traj1 = [2.0f32, 0.0, 4.5, 0.0];
    let traj: Vec<f32> = traj0.iter().chain(&traj1).copied().collect();
    let gt = traj.clone();
    let origin = [[0.0f32, 0.0], [10.0, 0.0]];
    let heading = [0.0f32, std::f32::consts::PI];
    let input = JointInput {
        modes: 1,
        steps: 2,
        agent_offsets: &offsets,
        traj: &traj,
        prob: &[1.0, 1.0],
        gt: &gt,
        gt_valid: None,
        agent_origin: &origin,
        agent_heading: &heading,
    };
    assert_eq!(scene_joint(&input, 0).unwrap().collided, 2);
    // Agent 1 passes the same places at other steps: scene (5, 0) at step 0, (2, 0) at step 1,
    // where agent 0 is at step 1 and near step 0; never within 1 m at the same step.
    let late = [5.0f32, 0.0, 8.0, 0.0];
    let traj: Vec<f32> = traj0.iter().chain(&late).copied().collect();
    let input = JointInput {
        traj: &traj,
        gt: &traj,
        ..input
    };
    assert_eq!(scene_joint(&input, 0).unwrap().collided, 0);
}

#[test]
fn broken_inputs_are_named() {
    let f = fixture();
    let input = f.input();
    let err = |i: JointInput| evaluate_joint(&i).unwrap_err().to_string();
    assert!(
        err(JointInput {
            traj: &f.traj[1..],
            ..input
        })
        .contains("`traj`")
    );
    assert!(
        err(JointInput {
            agent_heading: &f.heading[1..],
            ..input
        })
        .contains("`agent_heading`")
    );
    let empty_scene = [0, 1, 1, 3];
    let e = err(JointInput {
        agent_offsets: &empty_scene,
        ..input
    });
    assert!(
        e.contains("`agent_offsets`") && e.contains("scene 1"),
        "{e}"
    );
}
