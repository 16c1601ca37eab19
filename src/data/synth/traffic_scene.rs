//! One synthetic scene with several agents: a map (the same as the one-agent scene of that index,
//! `scene_map`), several drivers placed on it, driven together by `traffic`, and each agent's
//! history and future in its own frame, with the map's lane graph as that agent sees it (what the
//! lanes backbone proposes from, for that agent alone).
//!
//! Placement: each driver draws its route, style, speed plan and start as the one-agent scene's
//! driver does (present near the stop line at intersections, anywhere along a road); a start
//! closer to an earlier driver's than `12 m + v^2 / 8 m/s^2` (the faster one's speed) is drawn
//! again, up to 20 times, then tried 5 m from the beginning of its path; where that is taken too,
//! the driver is left out (the scene has fewer agents than asked, never none). Maps are not
//! cropped; the scene's lane points are those within `LANE_RADIUS` of any agent now.

use glam::DVec2;

use super::geometry::Rotation;
use super::map::{Map, MapKind};
use super::map_graph::from_synth_map;
use super::scene::{
    Behaviour, LANE_RADIUS, draw_map, kind_is_road, pick_exit, route, scene_lanes, speed_plan,
    style,
};
use super::simulated_driver::{Noise, Sample, Vehicle, safe_speed};
use super::traffic::{Driver, LaneChangePlan, StepLog, simulate, stop_at};
use crate::data::common::{DT, SynthConfig, wrap_angle};
use crate::data::lane_graph::LaneGraph;
use crate::rng::StableRng;
use crate::scene::LanePoints;

/// One agent of a traffic scene, as the one-agent scene's agent.
#[derive(Debug, Clone)]
pub struct TrafficAgent {
    /// What the agent does in the future.
    pub behaviour: Behaviour,
    /// `[H]` positions in the agent frame; the last is the origin.
    pub history: Vec<[f64; 2]>,
    /// `[T]` positions in the agent frame.
    pub future: Vec<[f64; 2]>,
    /// Position and heading now, scene frame.
    pub origin: [f64; 2],
    /// Heading now (rad, scene frame).
    pub heading: f64,
    /// The map's lane graph, this agent's frame.
    pub graph: LaneGraph,
    /// Every step's position in the scene frame (history then future), and what the traffic
    /// demanded of the driver there.
    pub track: Vec<[f64; 2]>,
    /// What happened to the driver at each step, in `track`'s order.
    pub log: Vec<StepLog>,
}

/// A generated scene with several agents, before the backbone.
#[derive(Debug, Clone)]
pub struct TrafficScene {
    /// What kind of map the scene is on.
    pub kind: MapKind,
    /// The agents placed (at least one, at most the count asked for).
    pub agents: Vec<TrafficAgent>,
    /// Lane points within `LANE_RADIUS` of any agent now, scene frame.
    pub lanes: LanePoints,
}

/// How many agents a scene has: a fixed count or a range drawn per scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentCount {
    /// The fewest agents (at least 1).
    pub min: usize,
    /// The most agents, inclusive.
    pub max: usize,
}

impl std::str::FromStr for AgentCount {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parse = |x: &str| {
            x.trim()
                .parse::<usize>()
                .ok()
                .filter(|&n| n >= 1)
                .ok_or_else(|| format!("`{s}`: an agent count is N or MIN-MAX, each at least 1"))
        };
        let (min, max) = match s.split_once('-') {
            Some((a, b)) => (parse(a)?, parse(b)?),
            None => (parse(s)?, parse(s)?),
        };
        if min > max {
            return Err(format!("`{s}`: the range's low end exceeds its high end"));
        }
        Ok(Self { min, max })
    }
}

impl std::fmt::Display for AgentCount {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.min == self.max {
            write!(f, "{}", self.min)
        } else {
            write!(f, "{}-{}", self.min, self.max)
        }
    }
}

/// Draws one driver on `map`, its start clear of `taken` (start positions and speeds).
fn draw_driver(
    rng: &mut StableRng,
    map: &Map,
    config: SynthConfig,
    taken: &[(DVec2, f64)],
) -> Option<Driver> {
    let history = config.history_steps.max(1);
    let steps = history + config.future_steps;
    let present = history - 1;
    let kind = map.kind;
    let starts: Vec<usize> = (0..map.chains.len())
        .filter(|&c| map.chains[c].approach || kind_is_road(kind))
        .collect();
    let chain = &map.chains[starts[rng.below(starts.len())]];
    let base = route(map, chain, pick_exit(rng, chain));
    let neighbour = match (chain.left, chain.right) {
        (Some(l), Some(r)) => Some(if rng.chance(0.5) { l } else { r }),
        (l, r) => l.or(r),
    }
    .filter(|_| rng.chance(0.3));
    let target = neighbour.map(|n| route(map, &map.chains[n], pick_exit(rng, &map.chains[n])));
    let style = style(rng);
    let plan = speed_plan(rng, map.speed_limit, steps as f64 * DT);
    let dwell = match rng.weighted(&[(0, 0.45), (1, 0.25), (2, 0.3)]) {
        0 => Some(rng.uniform(0.5, 3.0)),
        1 => Some(rng.uniform(3.0, 12.0)),
        _ => None,
    };
    let v0 = if rng.chance(0.05) {
        0.0
    } else {
        plan.changes[0].1 * rng.uniform(0.85, 1.05)
    };
    let window = steps as f64 * DT;
    let mut start = None;
    for attempt in 0..21 {
        let s = if attempt == 20 {
            5.0
        } else {
            match (base.approach_end, base.stop_line, dwell) {
                (_, Some(line), Some(_)) => line - rng.uniform(2.0, (0.8 * v0 * window).max(10.0)),
                (Some(end), ..) => end - rng.uniform(-25.0, 60.0) - v0 * present as f64 * DT,
                (None, ..) => rng.uniform(20.0, 400.0) - v0 * present as f64 * DT,
            }
            .max(1.0)
        };
        let p = base.path.position(s);
        let clear = taken.iter().all(|&(q, vq)| {
            let v = v0.max(vq);
            p.distance(q) >= 12.0 + v * v / 8.0
        });
        if clear {
            start = Some(s);
            break;
        }
    }
    let start = start?;
    let first_stop = stop_at(&base, dwell)
        .map(|p| p.station)
        .filter(|&line| line > start);
    let v0 = v0.min(safe_speed(&base.path, start, &style, first_stop));
    let noise = Noise {
        accel: (0..steps).map(|_| rng.normal()).collect(),
        lateral: (0..steps).map(|_| rng.normal()).collect(),
    };
    let lead = rng.uniform(0.3, 2.5);
    let duration = rng.uniform(3.0, 5.0);
    let time_gap = rng.uniform(1.0, 2.0);
    Some(Driver {
        vehicle: Vehicle::new(start, v0, stop_at(&base, dwell)),
        minor: chain.controlled,
        change: target.map(|target| LaneChangePlan {
            target,
            from_step: present + 1 + (lead / DT) as usize,
            duration,
        }),
        route: base,
        style,
        plan,
        noise,
        dwell,
        time_gap,
        lane_changed: false,
    })
}

/// Scene `index` of the set of `config` drawn with `seed`, with `agents` agents (a count drawn
/// per scene for a range; fewer where the map has no room).
pub fn generate_traffic(
    config: SynthConfig,
    seed: u64,
    index: u64,
    agents: AgentCount,
) -> TrafficScene {
    let history = config.history_steps.max(1);
    let steps = history + config.future_steps;
    let present = history - 1;
    let mut rng = StableRng::new(seed, index);
    let map = draw_map(&mut rng);
    let count = agents.min + rng.below(agents.max - agents.min + 1);
    let mut drivers: Vec<Driver> = Vec::with_capacity(count);
    let mut taken = Vec::with_capacity(count);
    for _ in 0..count {
        if let Some(d) = draw_driver(&mut rng, &map, config, &taken) {
            taken.push((d.route.path.position(d.vehicle.s), d.vehicle.v));
            drivers.push(d);
        }
    }
    let (psi, shift) = (
        rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
        DVec2::new(rng.uniform(-100.0, 100.0), rng.uniform(-100.0, 100.0)),
    );
    let (samples, logs) = simulate(&mut drivers, steps);
    let into_scene = Rotation::new(psi);
    let to_scene = |p: DVec2| into_scene.apply(p) + shift;
    let controls = config.traffic_controls;
    let agents: Vec<TrafficAgent> = drivers
        .iter()
        .zip(samples.iter().zip(logs))
        .map(|(d, (samples, log))| {
            assemble_agent(d, samples, log, present, &map, psi, &to_scene, controls)
        })
        .collect();
    let nows: Vec<DVec2> = samples.iter().map(|s| s[present].position).collect();
    let lanes = scene_lanes(&map, &to_scene, controls, |p| {
        nows.iter()
            .any(|&now| p.distance_squared(now) <= LANE_RADIUS * LANE_RADIUS)
    });
    TrafficScene {
        kind: map.kind,
        agents,
        lanes,
    }
}

/// One agent's tracks in its frame and the scene frame, and its lane graph.
#[allow(clippy::too_many_arguments)]
fn assemble_agent(
    driver: &Driver,
    samples: &[Sample],
    log: Vec<StepLog>,
    present: usize,
    map: &Map,
    psi: f64,
    to_scene: &dyn Fn(DVec2) -> DVec2,
    controls: bool,
) -> TrafficAgent {
    let now = samples[present];
    let into_agent = Rotation::new(-now.heading);
    let to_agent = |p: DVec2| {
        let q = into_agent.apply(p - now.position);
        [q.x, q.y]
    };
    let origin = to_scene(now.position);
    TrafficAgent {
        behaviour: Behaviour {
            turn: driver.route.turn_during(&samples[present..], 0.0),
            lane_change: driver.lane_changed,
            stops: samples.iter().any(|s| s.stopped),
        },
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
        graph: from_synth_map(map, now.position, now.heading, None, controls),
        track: samples
            .iter()
            .map(|s| {
                let p = to_scene(s.position);
                [p.x, p.y]
            })
            .collect(),
        log,
    }
}
