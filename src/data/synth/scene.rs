//! One synthetic scene: a map, a route through it (with an optional lane change and a stop at a
//! traffic control), a driver, and the result in the frames the scene batch uses.
//!
//! The route starts on a lane of a road, or on an approach lane of an intersection and leaves it
//! through one of that lane's connectors. The present (the last history step) is placed about
//! 150-260 m along a road, or from 60 m before to 25 m past the stop line of an intersection; a
//! driver who will stop there starts close enough to reach it within the window. A lane change
//! starts only after the present, so the history runs on a lane (within `MAX_DRIFT` of its
//! centre); it is kept only when it ends 10 m before a stop line. The driver is simulated twice
//! with the same disturbances when it changes lanes: once on the lane it starts on (to find the
//! present), once on the path with the lane change.

use glam::DVec2;

use super::SynthConfig;
use super::geometry::{Path, Rotation};
use super::map::{Chain, Map, MapKind, build, chain_points};
use super::map_graph::from_synth_map;
use super::simulated_driver::{Noise, Sample, SpeedPlan, StopPlan, Style, drive, safe_speed};
use crate::data::common::{DT, Turn, wrap_angle};
use crate::data::lane_graph::LaneGraph;
use crate::rng::StableRng;
use crate::scene::LanePoints;

/// Lane points farther than this from the agent are dropped (metres).
pub const LANE_RADIUS: f64 = 150.0;

/// What the agent does in a scene, for captions and statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Behaviour {
    /// The turn it takes at an intersection during the future (None on roads, straight through,
    /// or when the turn lies beyond the horizon).
    pub turn: Turn,
    /// It changes lanes during the future.
    pub lane_change: bool,
    /// It stands at a stop line at some step.
    pub stops: bool,
}

/// A generated scene, before the backbone.
#[derive(Debug, Clone)]
pub struct SynthScene {
    /// What kind of map the scene is on.
    pub kind: MapKind,
    /// What the agent does in the future.
    pub behaviour: Behaviour,
    /// `[H]` positions in the agent frame; the last is the origin.
    pub history: Vec<[f64; 2]>,
    /// `[T]` positions in the agent frame.
    pub future: Vec<[f64; 2]>,
    /// Agent position and heading now, scene frame.
    pub origin: [f64; 2],
    /// The agent's heading now (rad, scene frame).
    pub heading: f64,
    /// Lane points within `LANE_RADIUS` of the agent, scene frame.
    pub lanes: LanePoints,
    /// The map's lane graph near the agent, agent frame (what the lanes backbone drives on).
    pub graph: LaneGraph,
    /// The agent's position and heading now in the frame of its map (`scene_map`).
    pub map_pose: ([f64; 2], f64),
}

/// The lanes a route runs on.
pub(super) struct Route {
    pub(super) path: Path,
    /// Stop line station, when the route's approach is controlled.
    pub(super) stop_line: Option<f64>,
    /// Station of the point where the route leaves its approach (the stop line) on any map.
    pub(super) approach_end: Option<f64>,
    pub(super) turn: Turn,
    /// Length of the connector through the intersection.
    pub(super) connector: f64,
}

impl Route {
    /// The route's turn if the agent is on its connector at some step of `future`.
    pub(super) fn turn_during(&self, future: &[Sample], offset: f64) -> Turn {
        let Some(end) = self.approach_end else {
            return Turn::None;
        };
        let (from, to) = (end + offset, end + offset + self.connector);
        let on = future.iter().any(|s| s.station >= from && s.station <= to);
        if on { self.turn } else { Turn::None }
    }
}

pub(super) fn route(map: &Map, chain: &Chain, exit: Option<usize>) -> Route {
    let mut points = chain_points(&map.lanes, &chain.segments);
    let approach = super::geometry::polyline_length(&points);
    let mut turn = Turn::None;
    let mut connector = 0.0;
    if let Some(e) = exit.and_then(|e| chain.exits.get(e)) {
        turn = e.turn;
        connector = super::geometry::polyline_length(&map.lanes[e.connector].dense);
        points.extend_from_slice(&map.lanes[e.connector].dense[1..]);
        points.extend_from_slice(&chain_points(&map.lanes, &e.outgoing)[1..]);
    }
    let is_intersection = chain.approach;
    Route {
        path: Path::new(&points),
        stop_line: (is_intersection && chain.controlled).then_some(approach),
        approach_end: is_intersection.then_some(approach),
        turn,
        connector,
    }
}

pub(super) fn pick_exit(rng: &mut StableRng, chain: &Chain) -> Option<usize> {
    if chain.exits.is_empty() {
        return None;
    }
    let weights: Vec<(usize, f64)> = chain
        .exits
        .iter()
        .enumerate()
        .map(|(i, e)| (i, if e.turn == Turn::None { 0.4 } else { 0.3 }))
        .collect();
    Some(rng.weighted(&weights))
}

pub(super) fn style(rng: &mut StableRng) -> Style {
    Style {
        a_max: rng.uniform(1.2, 3.0),
        b_comfort: rng.uniform(1.5, 3.0),
        a_lateral: rng.uniform(2.0, 3.5),
        gain: rng.uniform(0.8, 1.8),
        jerk: rng.uniform(4.0, 8.0),
        accel_noise: rng.uniform(0.05, 0.35),
        drift: rng.uniform(0.03, 0.2),
        drift_length: rng.uniform(15.0, 35.0),
    }
}

/// Desired speeds over `duration` seconds: a cruise speed, random changes (about one every
/// 12 s) and, sometimes, a hard brake to near standstill and back.
pub(super) fn speed_plan(rng: &mut StableRng, limit: f64, duration: f64) -> SpeedPlan {
    let mut changes = vec![(0.0, limit * rng.uniform(0.7, 1.05))];
    let mut t = 0.0;
    loop {
        t += rng.uniform(2.0, 22.0);
        if t >= duration {
            break;
        }
        changes.push((t, limit * rng.uniform(0.3, 1.1)));
    }
    if rng.chance(0.08) {
        let at = rng.uniform(0.0, duration);
        let back = at + rng.uniform(1.0, 4.0);
        let resume = changes
            .iter()
            .rev()
            .find(|c| c.0 <= back)
            .map_or(limit, |c| c.1);
        changes.retain(|c| c.0 < at || c.0 > back);
        changes.push((at, rng.uniform(0.0, 3.0)));
        changes.push((back, resume));
        changes.sort_by(|x, y| x.0.total_cmp(&y.0));
    }
    SpeedPlan { changes }
}

pub(super) fn kind_is_road(kind: MapKind) -> bool {
    matches!(kind, MapKind::StraightRoad | MapKind::CurvedRoad)
}

/// The map kind and the map: the first draws of a scene's stream.
pub(super) fn draw_map(rng: &mut StableRng) -> Map {
    let kind = rng.weighted(&[
        (MapKind::StraightRoad, 0.15),
        (MapKind::CurvedRoad, 0.2),
        (MapKind::FourWay, 0.4),
        (MapKind::TJunction, 0.25),
    ]);
    build(kind, rng)
}

/// The map of scene `index` of the set drawn with `seed` (in its own frame; the scene's
/// `map_pose` places the agent on it).
pub fn scene_map(seed: u64, index: u64) -> Map {
    draw_map(&mut StableRng::new(seed, index))
}

/// Scene `index` of the set of `config` drawn with `seed`: `config.history_steps` (at least
/// 1: the present) + `config.future_steps` steps.
pub fn generate(config: SynthConfig, seed: u64, index: u64) -> SynthScene {
    let history = config.history_steps.max(1);
    let future = config.future_steps;
    let mut rng = StableRng::new(seed, index);
    let map = draw_map(&mut rng);
    let kind = map.kind;
    let steps = history + future;
    let present = history - 1;

    // On a road any lane; at an intersection an approach.
    let starts: Vec<usize> = (0..map.chains.len())
        .filter(|&c| map.chains[c].approach || kind_is_road(kind))
        .collect();
    let chain = &map.chains[starts[rng.below(starts.len())]];
    let exit = pick_exit(&mut rng, chain);
    let base = route(&map, chain, exit);
    // A lane change target: a neighbour and the exit it takes.
    let neighbour = match (chain.left, chain.right) {
        (Some(l), Some(r)) => Some(if rng.chance(0.5) { l } else { r }),
        (l, r) => l.or(r),
    }
    .filter(|_| rng.chance(0.3));
    let changed = neighbour.map(|n| {
        let target = &map.chains[n];
        route(&map, target, pick_exit(&mut rng, target))
    });

    let style = style(&mut rng);
    let plan = speed_plan(&mut rng, map.speed_limit, steps as f64 * DT);
    let dwell = rng.weighted(&[(0, 0.45), (1, 0.25), (2, 0.3)]);
    let dwell = match dwell {
        0 => Some(rng.uniform(0.5, 3.0)),
        1 => Some(rng.uniform(3.0, 12.0)),
        _ => None,
    };
    let stop_at = |r: &Route| {
        r.stop_line
            .zip(dwell)
            .map(|(station, dwell)| StopPlan { station, dwell })
    };
    let v0 = if rng.chance(0.05) {
        0.0
    } else {
        plan.changes[0].1 * rng.uniform(0.85, 1.05)
    };
    let window = steps as f64 * DT;
    let start = match (base.approach_end, base.stop_line, dwell) {
        // A driver who will stop starts close enough to its stop line to reach it in the window.
        (_, Some(line), Some(_)) => line - rng.uniform(2.0, (0.8 * v0 * window).max(10.0)),
        (Some(end), ..) => end - rng.uniform(-25.0, 60.0) - v0 * present as f64 * DT,
        (None, ..) => rng.uniform(150.0, 260.0) - v0 * present as f64 * DT,
    }
    .max(1.0);
    let noise = Noise {
        accel: (0..steps).map(|_| rng.normal()).collect(),
        lateral: (0..steps).map(|_| rng.normal()).collect(),
    };
    let lead = rng.uniform(0.3, 2.5);
    let duration = rng.uniform(3.0, 5.0);
    let (psi, shift) = (
        rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
        DVec2::new(rng.uniform(-100.0, 100.0), rng.uniform(-100.0, 100.0)),
    );
    // Real maps often end ahead of the agent: a quarter of the maps end 30-150 m ahead.
    let crop = if rng.chance(0.25) {
        Some(rng.uniform(30.0, 150.0))
    } else {
        None
    };

    let first_stop = stop_at(&base)
        .map(|p| p.station)
        .filter(|&line| line > start);
    let v0 = v0.min(safe_speed(&base.path, start, &style, first_stop));
    let mut samples = drive(
        &base.path,
        start,
        v0,
        steps,
        &style,
        &plan,
        stop_at(&base),
        &noise,
    );
    let mut turn = base.turn_during(&samples[present..], 0.0);
    let mut lane_change = false;
    if let Some(target) = &changed {
        let now = samples[present];
        let begin = now.station + now.speed.max(3.0) * lead + 2.0;
        let length = (now.speed * duration).max(25.0);
        let fits = base
            .approach_end
            .is_none_or(|end| begin + length <= end - 10.0)
            && begin + length + 20.0 < base.path.length();
        if fits {
            let path = base.path.lane_change(&target.path, begin, length);
            let stop = target.stop_line.map(|line| {
                let offset = target.path.length() - line;
                path.length() - offset
            });
            let plan_b = stop
                .zip(dwell)
                .map(|(station, dwell)| StopPlan { station, dwell });
            let again = drive(&path, start, v0, steps, &style, &plan, plan_b, &noise);
            if again[present].station < begin - 1.0 {
                // Stations on the new path are offset from the target's by a constant.
                let offset = path.length() - target.path.length();
                turn = target.turn_during(&again[present..], offset);
                samples = again;
                lane_change = true;
            }
        }
    }
    let stops = samples.iter().any(|s| s.stopped);
    assemble(
        &map,
        &samples,
        present,
        (psi, shift),
        crop,
        config.traffic_controls,
        Behaviour {
            turn,
            lane_change,
            stops,
        },
    )
}

/// The lane points of `map` that `keep` accepts (each point's map position, before the step to
/// the next point), in lane order, moved into the scene frame by `to_scene`; traffic-control
/// flags only where `controls` is on.
pub(super) fn scene_lanes(
    map: &Map,
    to_scene: &dyn Fn(DVec2) -> DVec2,
    controls: bool,
    keep: impl Fn(DVec2) -> bool,
) -> LanePoints {
    let mut lanes = LanePoints::default();
    for lane in &map.lanes {
        for w in lane.points.windows(2) {
            if !keep(w[0]) {
                continue;
            }
            let (p, q) = (to_scene(w[0]), to_scene(w[1]));
            lanes.positions.push([p.x as f32, p.y as f32]);
            lanes.vectors.push([(q.x - p.x) as f32, (q.y - p.y) as f32]);
            lanes.is_intersection.push(u8::from(lane.is_intersection));
            lanes.turn_direction.push(lane.turn as u8);
            lanes
                .traffic_control
                .push(u8::from(controls && lane.traffic_control));
        }
    }
    lanes
}

/// Frames and lanes: the agent frame from the present sample, the scene frame the rigid motion
/// `(psi, shift)` of the map's; with `crop`, the map ends that many metres ahead of the agent
/// (lane points and graph alike); without `controls`, no lane point marks a traffic control.
fn assemble(
    map: &Map,
    samples: &[Sample],
    present: usize,
    (psi, shift): (f64, DVec2),
    crop: Option<f64>,
    controls: bool,
    behaviour: Behaviour,
) -> SynthScene {
    let now = samples[present];
    let (into_agent, into_scene) = (Rotation::new(-now.heading), Rotation::new(psi));
    let to_agent = |p: DVec2| {
        let q = into_agent.apply(p - now.position);
        [q.x, q.y]
    };
    let to_scene = |p: DVec2| into_scene.apply(p) + shift;
    let origin = to_scene(now.position);
    let lanes = scene_lanes(map, &to_scene, controls, |p| {
        p.distance_squared(now.position) <= LANE_RADIUS * LANE_RADIUS
            && !crop.is_some_and(|ahead| into_agent.apply(p - now.position).x > ahead)
    });
    SynthScene {
        kind: map.kind,
        behaviour,
        history: samples[..=present]
            .iter()
            .map(|s| to_agent(s.position))
            .collect(),
        future: samples[present + 1..]
            .iter()
            .map(|s| to_agent(s.position))
            .collect(),
        origin: [origin.x, origin.y],
        heading: wrap_angle(now.heading + psi),
        lanes,
        graph: from_synth_map(map, now.position, now.heading, crop, controls),
        map_pose: ([now.position.x, now.position.y], now.heading),
    }
}
