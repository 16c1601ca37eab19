//! The synthetic scene generator: determinism, map sanity, the agent on its lanes, and the
//! kinematic limits of what it drives.

use glam::DVec2;
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::map::{Lane, Map, build};
use smartrefine::data::synth::{
    AgentCount, DT, LANE_RADIUS, MapKind, SynthConfig, Turn, generate_scenes, generate_traffic,
    wrap_angle,
};
use smartrefine::data::{scene_batch, synthetic_set};
use smartrefine::rng::StableRng;
use smartrefine::scene::{SceneBatch, read_batch, write_batch};

const KINDS: [MapKind; 4] = [
    MapKind::StraightRoad,
    MapKind::CurvedRoad,
    MapKind::FourWay,
    MapKind::TJunction,
];

fn maps() -> Vec<Map> {
    (0..40u64)
        .flat_map(|seed| KINDS.map(|kind| build(kind, &mut StableRng::new(seed, 99))))
        .collect()
}

fn heading_change(lane: &Lane) -> f64 {
    let p = &lane.points;
    let first = p[1] - p[0];
    let last = p[p.len() - 1] - p[p.len() - 2];
    wrap_angle(libm::atan2(last.y, last.x) - libm::atan2(first.y, first.x))
}

#[test]
fn a_seed_gives_the_same_set_whatever_its_size_or_thread_count() {
    let a = synthetic_set(SynthConfig::ARGO1, 40, 7).batch;
    let b = synthetic_set(SynthConfig::ARGO1, 40, 7).batch;
    assert_eq!(a, b);
    let first = synthetic_set(SynthConfig::ARGO1, 10, 7).batch;
    let prefix: Vec<usize> = (0..10).collect();
    let mut expected = a.select(&prefix);
    expected.metadata = first.metadata.clone();
    assert_eq!(first, expected, "scene i does not depend on the set's size");
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| synthetic_set(SynthConfig::ARGO1, 40, 7).batch);
    assert_eq!(a, one_thread);
    let other = synthetic_set(SynthConfig::ARGO1, 40, 8).batch;
    assert_ne!(a.gt, other.gt);
}

/// FNV-1a over the bits of every tensor of a batch.
fn fingerprint(b: &SceneBatch) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |bytes: &[u8]| {
        for &x in bytes {
            h = (h ^ u64::from(x)).wrapping_mul(0x100_0000_01b3);
        }
    };
    let floats = [
        &b.traj,
        &b.embed,
        b.gt.as_ref().unwrap(),
        b.history.as_ref().unwrap(),
        b.prob.as_ref().unwrap(),
        &b.agent_heading,
    ];
    for v in floats {
        v.iter().for_each(|x| eat(&x.to_le_bytes()));
    }
    b.agent_origin
        .as_flattened()
        .iter()
        .for_each(|x| eat(&x.to_le_bytes()));
    b.lanes
        .positions
        .as_flattened()
        .iter()
        .for_each(|x| eat(&x.to_le_bytes()));
    b.lanes
        .vectors
        .as_flattened()
        .iter()
        .for_each(|x| eat(&x.to_le_bytes()));
    eat(&b.lanes.is_intersection);
    eat(&b.lanes.turn_direction);
    eat(&b.lanes.traffic_control);
    h
}

#[test]
fn the_set_for_a_seed_is_pinned() {
    // Every value comes from integer arithmetic, IEEE basic operations and libm, so these hold on
    // every platform. A deliberate change to the generator or the backbone updates them.
    let argo1 = fingerprint(&synthetic_set(SynthConfig::ARGO1, 24, 1).batch);
    let av2 = fingerprint(&synthetic_set(SynthConfig::AV2, 24, 1).batch);
    assert_eq!(
        (argo1, av2),
        (PINNED_ARGO1, PINNED_AV2),
        "got ({argo1:#018x}, {av2:#018x})"
    );
}

const PINNED_ARGO1: u64 = 0xcbc7_2519_6cab_757a;
const PINNED_AV2: u64 = 0xfc49_4284_3a0e_2090;

#[test]
fn lanes_are_connected_and_spaced_1_to_2_m() {
    for map in maps() {
        for (id, lane) in map.lanes.iter().enumerate() {
            let end = lane.points[lane.points.len() - 1];
            for &next in &lane.successors {
                let start = map.lanes[next].points[0];
                assert!(
                    end.distance(start) < 1e-9,
                    "{:?} lane {id} -> {next}",
                    map.kind
                );
                assert!(map.lanes[next].predecessors.contains(&id));
            }
            for w in lane.points.windows(2) {
                let d = w[0].distance(w[1]);
                assert!(
                    (1.0..=2.0 + 1e-9).contains(&d),
                    "{:?} lane {id}: spacing {d}",
                    map.kind
                );
            }
            if lane.is_intersection {
                assert_eq!((lane.predecessors.len(), lane.successors.len()), (1, 1));
            }
            if let Some(left) = lane.left {
                assert_eq!(map.lanes[left].right, Some(id));
                let gap = lane.points[0].distance(map.lanes[left].points[0]);
                assert!((2.85..4.25).contains(&gap), "neighbour {gap} m away");
            }
        }
        for chain in &map.chains {
            for w in chain.segments.windows(2) {
                assert!(map.lanes[w[0]].successors.contains(&w[1]));
            }
            assert_eq!(
                !chain.exits.is_empty(),
                chain.approach,
                "approaches and only they exit"
            );
            if chain.approach {
                assert!(matches!(map.kind, MapKind::FourWay | MapKind::TJunction));
            }
        }
    }
}

#[test]
fn turn_directions_follow_the_geometry() {
    let mut seen = [0usize; 3];
    for map in maps() {
        for lane in &map.lanes {
            let change = heading_change(lane);
            seen[lane.turn as usize] += usize::from(lane.is_intersection);
            match (lane.is_intersection, lane.turn) {
                (true, Turn::Left) => assert!(change > 0.8, "left turn turns {change} rad"),
                (true, Turn::Right) => assert!(change < -0.8, "right turn turns {change} rad"),
                (true, Turn::None) => assert!(change.abs() < 0.5, "straight turns {change}"),
                (false, turn) => {
                    assert_eq!(turn, Turn::None);
                    let length: f64 = lane.points.windows(2).map(|w| w[0].distance(w[1])).sum();
                    assert!(
                        change.abs() / length < 1.0 / 40.0,
                        "road lane bends {change} rad in {length} m"
                    );
                }
            }
        }
    }
    assert!(
        seen.iter().all(|&n| n > 50),
        "connectors of each kind: {seen:?}"
    );
}

#[test]
fn four_way_approaches_offer_left_straight_and_right() {
    for seed in 0..20 {
        let map = build(MapKind::FourWay, &mut StableRng::new(seed, 5));
        let mut turns = [false; 3];
        for chain in &map.chains {
            for exit in &chain.exits {
                turns[exit.turn as usize] = true;
                assert_eq!(map.lanes[exit.connector].turn, exit.turn);
            }
        }
        assert_eq!(turns, [true; 3], "seed {seed}");
    }
}

fn scene_frame(b: &SceneBatch, s: usize, p: [f32; 2]) -> DVec2 {
    let h = f64::from(b.agent_heading[s]);
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    let o = b.agent_origin[s];
    DVec2::new(
        libm::cos(h) * x - libm::sin(h) * y + f64::from(o[0]),
        libm::sin(h) * x + libm::cos(h) * y + f64::from(o[1]),
    )
}

fn distance_to_lanes(b: &SceneBatch, s: usize, p: DVec2) -> f64 {
    b.lane_range(s)
        .map(|j| {
            let a = DVec2::new(
                f64::from(b.lanes.positions[j][0]),
                f64::from(b.lanes.positions[j][1]),
            );
            let v = DVec2::new(
                f64::from(b.lanes.vectors[j][0]),
                f64::from(b.lanes.vectors[j][1]),
            );
            let u = ((p - a).dot(v) / v.length_squared()).clamp(0.0, 1.0);
            p.distance(a + v * u)
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_history_runs_on_lanes_and_the_lanes_surround_the_agent() {
    for config in [SynthConfig::ARGO1, SynthConfig::AV2] {
        let set = synthetic_set(config, 150, 3);
        let b = &set.batch;
        let h = config.history_steps;
        assert_eq!(b.history_steps(), Some(h));
        let history = b.history.as_ref().unwrap();
        let mut worst = 0.0f64;
        for s in 0..b.scenes() {
            let own = &history[s * h * 2..(s + 1) * h * 2];
            assert_eq!(
                &own[(h - 1) * 2..],
                &[0.0, 0.0],
                "the last history step is the origin"
            );
            for p in own.chunks_exact(2) {
                let d = distance_to_lanes(b, s, scene_frame(b, s, [p[0], p[1]]));
                worst = worst.max(d);
            }
            let o = b.agent_origin[s];
            for j in b.lane_range(s) {
                let p = b.lanes.positions[j];
                let d = f64::from((p[0] - o[0]).hypot(p[1] - o[1]));
                assert!(d <= LANE_RADIUS + 1e-3, "lane point {d} m away");
                let v = b.lanes.vectors[j];
                assert!((0.99..=2.001).contains(&v[0].hypot(v[1])));
            }
            assert!(!b.lane_range(s).is_empty());
        }
        eprintln!("{config}: history at most {worst:.3} m from a lane centerline");
        assert!(
            worst < 1.0,
            "{config}: a history point is {worst} m from every lane"
        );
    }
}

#[test]
fn the_ground_truth_respects_kinematic_limits() {
    for config in [SynthConfig::ARGO1, SynthConfig::AV2] {
        let scenes = generate_scenes(config, 400, 11);
        let (mut top_speed, mut top_accel, mut top_yaw) = (0.0f64, 0.0f64, 0.0f64);
        for scene in &scenes {
            let path: Vec<[f64; 2]> = scene.history.iter().chain(&scene.future).copied().collect();
            let v: Vec<[f64; 2]> = path
                .windows(2)
                .map(|w| [(w[1][0] - w[0][0]) / DT, (w[1][1] - w[0][1]) / DT])
                .collect();
            for w in v.windows(2) {
                let speed = w[1][0].hypot(w[1][1]);
                let accel = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / DT;
                top_speed = top_speed.max(speed);
                top_accel = top_accel.max(accel);
                if w[0][0].hypot(w[0][1]) > 2.0 && speed > 2.0 {
                    let turn =
                        wrap_angle(libm::atan2(w[1][1], w[1][0]) - libm::atan2(w[0][1], w[0][0]));
                    top_yaw = top_yaw.max(turn.abs() / DT);
                }
            }
        }
        eprintln!(
            "{config}: top speed {top_speed:.2} m/s, acceleration {top_accel:.2} m/s^2, yaw rate {top_yaw:.3} rad/s"
        );
        assert!(top_speed < 30.0, "{config}: {top_speed} m/s");
        assert!(top_accel < 8.0, "{config}: {top_accel} m/s^2");
        // Tight right turns at intersections (4-8 m corners) at walking pace reach about 1.4 rad/s.
        assert!(top_yaw < 1.5, "{config}: {top_yaw} rad/s");
    }
}

#[test]
fn scenes_cover_every_kind_and_behaviour() {
    let scenes = generate_scenes(SynthConfig::ARGO1, 400, 5);
    let count = |f: &dyn Fn(&smartrefine::data::synth::SynthScene) -> bool| {
        scenes.iter().filter(|s| f(s)).count()
    };
    for kind in KINDS {
        assert!(count(&|s| s.kind == kind) > 30, "{kind:?}");
    }
    let left = count(&|s| s.behaviour.turn == Turn::Left);
    let right = count(&|s| s.behaviour.turn == Turn::Right);
    let change = count(&|s| s.behaviour.lane_change);
    let stops = count(&|s| s.behaviour.stops);
    eprintln!(
        "of 400: {left} left turns, {right} right turns, {change} lane changes, {stops} stops"
    );
    assert!(left > 10 && right > 10 && change > 20 && stops > 20);
    // A batch of these scenes is valid and holds every scene's lanes.
    let batch = scene_batch(SynthConfig::ARGO1, &scenes, Backbone::Lanes);
    batch.validate().unwrap();
}

#[test]
fn a_batch_with_history_survives_its_file_and_selection() {
    let batch = synthetic_set(SynthConfig::AV2, 5, 2).batch;
    let path = std::env::temp_dir().join(format!(
        "smartrefine-synth-{}.safetensors",
        std::process::id()
    ));
    write_batch(&batch, &path).unwrap();
    let back = read_batch(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(back, batch);
    assert_eq!(back.history_steps(), Some(50));
    let picked = batch.select(&[3, 1]);
    let h = batch.history.as_ref().unwrap();
    assert_eq!(picked.history.as_ref().unwrap()[..100], h[300..400]);
    let mut broken = batch.clone();
    broken.history.as_mut().unwrap().pop();
    assert!(
        broken.validate().is_err(),
        "a history of the wrong size is refused"
    );
}

// Scenes of several agents whose drivers interact (`synth --agents`).

fn traffic(count: u64, agents: &str) -> Vec<smartrefine::data::synth::TrafficScene> {
    let agents: AgentCount = agents.parse().unwrap();
    (0..count)
        .map(|i| generate_traffic(SynthConfig::AV2, 3, i, agents))
        .collect()
}

fn distance(p: [f64; 2], q: [f64; 2]) -> f64 {
    (p[0] - q[0]).hypot(p[1] - q[1])
}

#[test]
fn a_follower_never_passes_through_its_leader() {
    let scenes = traffic(150, "8");
    let (mut follows, mut closest) = (0, f64::INFINITY);
    for scene in &scenes {
        for (i, a) in scene.agents.iter().enumerate() {
            // Each run of steps behind one leader: from a gap (the leader ahead, bumper to
            // bumper) the gap never closes, so the follower never reaches or passes it. A run
            // may begin without a gap where a vehicle cuts in from a merging lane.
            let mut t = 0;
            while t < a.log.len() {
                let Some((j, first)) = a.log[t].leader else {
                    t += 1;
                    continue;
                };
                assert_ne!(i, j);
                let end = (t..a.log.len())
                    .find(|&u| a.log[u].leader.is_none_or(|(k, _)| k != j))
                    .unwrap_or(a.log.len());
                if first > 0.0 {
                    follows += usize::from(first < 15.0);
                    for u in t..end {
                        let gap = a.log[u].leader.unwrap().1;
                        assert!(
                            gap > 0.0,
                            "agent {i} closed up on {j} to {gap} m at step {u}"
                        );
                    }
                }
                t = end;
            }
            for b in &scene.agents[i + 1..] {
                for (p, q) in a.track.iter().zip(&b.track) {
                    closest = closest.min(distance(*p, *q));
                }
            }
        }
    }
    assert!(follows > 40, "runs behind a leader within 15 m: {follows}");
    // No two agents of the ground truth ever within the collision distance of the av2 metric.
    assert!(closest > 1.0, "two agents came within {closest} m");
}

#[test]
fn a_yielding_vehicle_waits_for_the_one_with_the_right_of_way() {
    let scenes = traffic(150, "8");
    let (mut episodes, mut stood) = (0, 0);
    for scene in &scenes {
        for (i, a) in scene.agents.iter().enumerate() {
            let mut t = 0;
            while t < a.log.len() {
                let Some((j, _)) = a.log[t].yielding_to else {
                    t += 1;
                    continue;
                };
                // An episode: the steps it gives way to j.
                let end = (t..a.log.len())
                    .find(|&u| a.log[u].yielding_to.is_none_or(|(k, _)| k != j))
                    .unwrap_or(a.log.len());
                if end - t >= 20 {
                    episodes += 1;
                    // It does not pass where it waits while it waits.
                    let (last, wait_at) = (
                        a.log[end - 1].station,
                        a.log[end - 1].yielding_to.unwrap().1,
                    );
                    assert!(
                        last <= wait_at + 1.0,
                        "passed its wait point by {}",
                        last - wait_at
                    );
                    let speed = |u: usize| distance(a.track[u], a.track[u - 1]) / DT;
                    stood += usize::from((t + 1..end).any(|u| speed(u) < 0.2));
                    // The vehicle with the right of way never waits for this one meanwhile.
                    let other = &scene.agents[j].log;
                    assert!((t..end).all(|u| other[u].yielding_to.is_none_or(|(k, _)| k != i)));
                }
                t = end;
            }
        }
    }
    assert!(episodes > 100, "yield episodes of 2 s or more: {episodes}");
    assert!(stood > 100, "{stood} of {episodes} came to a standstill");
}

#[test]
fn traffic_scenes_are_deterministic_per_seed() {
    let fingerprint = |scenes: &[smartrefine::data::synth::TrafficScene]| {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for s in scenes {
            for a in &s.agents {
                for p in a.history.iter().chain(&a.future) {
                    for v in p {
                        h = (h ^ v.to_bits()).wrapping_mul(0x100_0000_01b3);
                    }
                }
            }
        }
        h
    };
    let a = traffic(12, "1-12");
    let b = traffic(12, "1-12");
    assert_eq!(fingerprint(&a), fingerprint(&b));
    let counts: Vec<usize> = a.iter().map(|s| s.agents.len()).collect();
    assert!(counts.iter().all(|&n| (1..=12).contains(&n)), "{counts:?}");
    assert!(
        counts.iter().any(|&n| n != counts[0]),
        "a range draws counts: {counts:?}"
    );
    // The scene's map is the one-agent scene's of that index.
    assert!(
        a.iter()
            .zip(0..)
            .all(|(s, i)| s.kind == smartrefine::data::synth::scene_map(3, i).kind)
    );
}

#[test]
fn synth_agents_makes_a_multi_agent_batch_with_each_agents_own_proposals() {
    let agents: AgentCount = "2-6".parse().unwrap();
    let set = smartrefine::data::traffic_set(
        SynthConfig::ARGO1,
        6,
        5,
        agents,
        Backbone::Lanes,
        &mut |_| {},
    );
    let b = &set.batch;
    b.validate().unwrap();
    assert_eq!(b.scenes(), 6);
    let total: usize = set.scenes.iter().map(|s| s.agents.len()).sum();
    assert_eq!(b.agents(), total);
    for (s, scene) in set.scenes.iter().enumerate() {
        assert_eq!(b.agent_range(s).len(), scene.agents.len());
        assert_eq!(
            b.lane_range(s).len(),
            scene.lanes.len(),
            "lane points once per scene"
        );
    }
    // Each agent's proposals are the backbone's for its own history and graph alone.
    let (k, t) = (b.modes, b.steps);
    let a = b.agent_range(3).start + 1;
    let agent = &set.scenes[3].agents[1];
    let h: Vec<f32> = agent
        .history
        .iter()
        .flat_map(|p| [p[0] as f32, p[1] as f32])
        .collect();
    let own =
        smartrefine::data::backbone::propose_stored(Backbone::Lanes, &h, None, &agent.graph, t);
    assert_eq!(&b.traj[a * k * t * 2..(a + 1) * k * t * 2], &own.traj[..]);
    // The file keeps the agents.
    let path = std::env::temp_dir().join("smartrefine-traffic-set.safetensors");
    write_batch(b, &path).unwrap();
    assert_eq!(&read_batch(&path).unwrap(), b);
    let _ = std::fs::remove_file(path);
    // The joint metrics read the batch: the backbone's proposals against the ground truth.
    let mut joint = smartrefine::metrics::JointSum::default();
    joint.add_batch(b, &b.traj, None).unwrap();
    let m = joint.metrics();
    assert_eq!((m.scenes, m.agents), (6, total));
    assert!(m.avg_min_fde > 0.0 && m.avg_min_fde >= m.avg_min_ade);
}
