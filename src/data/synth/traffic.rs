//! Several simulated drivers on one map, each driving as `simulated_driver` drives, told at
//! every step what the others demand of it:
//! - Following: the nearest vehicle ahead on its path (within 1.6 m of the path, heading the same
//!   way) is its leader; the car-following law (the IDM's interaction term) keeps a gap of
//!   `2 m + v * time_gap + v * dv / (2 sqrt(a_max b))` behind its rear, so a follower brakes for
//!   its leader and stops behind a stopped vehicle.
//! - Right of way at intersections: two paths through the intersection conflict where they come
//!   within 2 m (crossing or merging) unless they share their approach lane (then following
//!   applies). Of two vehicles that have not both cleared the conflict, the one that comes first in
//!   the order (entered the intersection earlier - past its stop line or unable to stop before
//!   it; then the major road, that is the approach without a traffic control; then arrived within
//!   20 m of its stop line earlier; then the lower agent index) has the right of way; the other
//!   waits at its stop line (or, already inside, 5 m before the conflict) while the first is near
//!   (entered, or less than 5 s or 15 m from the conflict). The order is total, so no two
//!   vehicles wait for each other.
//! - Lane changes wait for a gap: the change begins only when the target lane has, beside the
//!   vehicle, at least `4 m + 0.6 s * v` ahead and `4 m + 1.2 s * v_behind` behind (bumper to
//!   bumper); it is given up when no gap comes before the road leaves no room for it.

use glam::DVec2;

use super::geometry::Path;
use super::scene::Route;
use super::simulated_driver::{
    Ahead, HARD_BRAKE, Noise, Sample, SpeedPlan, StopPlan, Style, Vehicle,
};

/// Length of every vehicle (m): gaps are measured bumper to bumper, centres this far apart.
pub const VEHICLE_LENGTH: f64 = 5.0;
/// Standstill gap kept behind a leader (m).
const STANDSTILL_GAP: f64 = 2.0;
/// A vehicle is on a path when its centre is this close to it (m).
const ON_PATH: f64 = 1.6;
/// Two paths conflict where they come this close (m).
const CONFLICT: f64 = 2.0;
/// A vehicle has cleared a conflict this far past it (m).
const CLEAR: f64 = 6.0;

/// A lane change a driver means to make: onto `target` from step `from_step` on, over
/// `duration` seconds.
pub(super) struct LaneChangePlan {
    pub target: Route,
    pub from_step: usize,
    pub duration: f64,
}

/// One driver of the traffic.
pub(super) struct Driver {
    pub route: Route,
    pub vehicle: Vehicle,
    pub style: Style,
    pub plan: SpeedPlan,
    pub noise: Noise,
    pub dwell: Option<f64>,
    /// Its approach has a traffic control (the minor road).
    pub minor: bool,
    /// The desired time gap to a leader (s).
    pub time_gap: f64,
    pub change: Option<LaneChangePlan>,
    pub lane_changed: bool,
}

/// What happened to one driver at one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepLog {
    /// Station along the driver's path (m).
    pub station: f64,
    /// The leader and the gap to it (bumper to bumper, along the follower's path).
    pub leader: Option<(usize, f64)>,
    /// The vehicle it gives way to, and the station where it waits for it.
    pub yielding_to: Option<(usize, f64)>,
}

/// The stop plan of `route` for a driver that waits `dwell` seconds at traffic controls.
pub(super) fn stop_at(route: &Route, dwell: Option<f64>) -> Option<StopPlan> {
    route
        .stop_line
        .zip(dwell)
        .map(|(station, dwell)| StopPlan { station, dwell })
}

/// Where two paths through the intersection first come within `CONFLICT`: the stations on each,
/// searched over their connectors (and a few metres either side); None when they do not, or
/// when they share their approach lane.
fn conflict(a: &Route, b: &Route) -> Option<(f64, f64)> {
    let (ea, eb) = (a.approach_end?, b.approach_end?);
    if a.path.position(ea).distance(b.path.position(eb)) < 1.0 {
        return None;
    }
    let samples = |r: &Route, end: f64| -> Vec<(f64, DVec2)> {
        let mut out = Vec::new();
        let mut s = end - 2.0;
        while s <= end + r.connector + 8.0 {
            out.push((s, r.path.position(s)));
            s += 0.5;
        }
        out
    };
    let (sa, sb) = (samples(a, ea), samples(b, eb));
    for &(x, p) in &sa {
        let nearest = sb
            .iter()
            .map(|&(y, q)| (p.distance_squared(q), y))
            .fold((f64::INFINITY, 0.0), |m, c| if c.0 < m.0 { c } else { m });
        if nearest.0 < CONFLICT * CONFLICT {
            return Some((x, nearest.1));
        }
    }
    None
}

/// The station of `p` on `path` near station `hint`, and its distance from the path, when the
/// vehicle there heads along the path.
fn on_path(path: &Path, p: &Sample, hint: f64, window: f64) -> Option<(f64, f64)> {
    let u = path.project(p.position, hint, window);
    let lateral = path.position(u).distance(p.position);
    let aligned = libm::cos(p.heading - path.heading(u)) > 0.7;
    (aligned && lateral < ON_PATH).then_some((u, lateral))
}

/// The nearest vehicle ahead of sample `me` (station `s`) on `path` among `others`: its index,
/// station and speed.
fn nearest_ahead(
    path: &Path,
    s: f64,
    me: usize,
    now: &[Sample],
    reach: f64,
) -> Option<(usize, f64, f64)> {
    let mut best: Option<(usize, f64, f64)> = None;
    for (j, other) in now.iter().enumerate() {
        let d = other.position.distance(now[me].position);
        if j == me || d > reach {
            continue;
        }
        let Some((u, _)) = on_path(path, other, s + d, 8.0f64.max(0.5 * d)) else {
            continue;
        };
        if u > s && best.is_none_or(|b| u < b.1) {
            best = Some((j, u, other.speed));
        }
    }
    best
}

/// The car-following acceleration behind a leader `gap` metres ahead (bumper to bumper) at
/// speed `v_lead`.
fn follow(driver: &Driver, v: f64, gap: f64, v_lead: f64) -> f64 {
    let style = &driver.style;
    let desired = STANDSTILL_GAP
        + (v * driver.time_gap + v * (v - v_lead) / (2.0 * (style.a_max * style.b_comfort).sqrt()))
            .max(0.0);
    style.a_max * (1.0 - (desired / gap.max(0.1)).powi(2))
}

/// Whether the lane change of `driver` (station `s`, speed `v`) finds its gap on `target`.
fn gap_free(target: &Path, me: usize, s: f64, now: &[Sample]) -> bool {
    let u_me = target.project(now[me].position, s, 30.0);
    let v = now[me].speed;
    now.iter().enumerate().all(|(j, other)| {
        let d = other.position.distance(now[me].position);
        if j == me || d > 80.0 {
            return true;
        }
        let Some((u, _)) = on_path(target, other, u_me, d + 8.0) else {
            return true;
        };
        if u >= u_me {
            u - u_me - VEHICLE_LENGTH >= 4.0 + 0.6 * v
        } else {
            u_me - u - VEHICLE_LENGTH >= 4.0 + 1.2 * other.speed
        }
    })
}

/// Right-of-way bookkeeping of one driver.
#[derive(Clone, Copy)]
struct Order {
    entered: Option<usize>,
    arrived: Option<usize>,
}

/// Runs `drivers` together for `steps` steps: every driver's samples and log, step by step.
pub(super) fn simulate(
    drivers: &mut [Driver],
    steps: usize,
) -> (Vec<Vec<Sample>>, Vec<Vec<StepLog>>) {
    let n = drivers.len();
    let mut conflicts: Vec<Vec<Option<(f64, f64)>>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    if i == j {
                        None
                    } else {
                        conflict(&drivers[i].route, &drivers[j].route)
                    }
                })
                .collect()
        })
        .collect();
    let mut order = vec![
        Order {
            entered: None,
            arrived: None,
        };
        n
    ];
    let mut samples: Vec<Vec<Sample>> = vec![Vec::with_capacity(steps); n];
    let mut logs: Vec<Vec<StepLog>> = vec![Vec::with_capacity(steps); n];
    for step in 0..steps {
        let now: Vec<Sample> = drivers
            .iter()
            .map(|d| d.vehicle.sample(&d.route.path))
            .collect();
        for (i, d) in drivers.iter().enumerate() {
            samples[i].push(now[i]);
            if let Some(end) = d.route.approach_end {
                let (s, v) = (d.vehicle.s, d.vehicle.v);
                let o = &mut order[i];
                if o.arrived.is_none() && end - s < 20.0 {
                    o.arrived = Some(step);
                }
                if o.entered.is_none()
                    && (s > end - 0.5 || v * v / (1.6 * HARD_BRAKE) > end - 0.5 - s)
                {
                    o.entered = Some(step);
                }
            }
        }
        let key = |i: usize| {
            let o = order[i];
            (
                o.entered.unwrap_or(usize::MAX),
                usize::from(drivers[i].minor),
                o.arrived.unwrap_or(usize::MAX),
                i,
            )
        };
        let mut demands = Vec::with_capacity(n);
        for i in 0..n {
            let d = &drivers[i];
            let (s, v) = (d.vehicle.s, d.vehicle.v);
            let mut ahead = Ahead::default();
            let mut log = StepLog {
                station: s,
                ..StepLog::default()
            };
            let reach = (v * v / d.style.b_comfort + 40.0).min(120.0);
            if let Some((j, u, v_lead)) = nearest_ahead(&d.route.path, s, i, &now, reach) {
                let gap = u - s - VEHICLE_LENGTH;
                ahead.follow = Some(follow(d, v, gap, v_lead));
                log.leader = Some((j, gap));
            }
            if let Some(end) = d.route.approach_end {
                for j in 0..n {
                    let Some((x_i, x_j)) = conflicts[i][j] else {
                        continue;
                    };
                    let (s_j, v_j) = (drivers[j].vehicle.s, drivers[j].vehicle.v);
                    let pending = s < x_i + CLEAR && s_j < x_j + CLEAR;
                    let near = order[j].entered.is_some() || x_j - s_j < (5.0 * v_j).max(15.0);
                    if !pending || !near || key(j) > key(i) {
                        continue;
                    }
                    let wait_at = if order[i].entered.is_none() {
                        end - 1.0
                    } else {
                        x_i - 5.0
                    };
                    if wait_at - s > -0.5 {
                        ahead.stops.push(wait_at - s);
                        log.yielding_to.get_or_insert((j, wait_at));
                    }
                }
            }
            logs[i].push(log);
            demands.push(ahead);
        }
        for i in 0..n {
            if lane_change(&mut drivers[i], i, step, &now) {
                for j in 0..n {
                    if j != i {
                        conflicts[i][j] = conflict(&drivers[i].route, &drivers[j].route);
                        conflicts[j][i] = conflict(&drivers[j].route, &drivers[i].route);
                    }
                }
            }
        }
        for (d, ahead) in drivers.iter_mut().zip(&demands) {
            d.vehicle
                .advance(&d.route.path, step, &d.style, &d.plan, &d.noise, ahead);
        }
    }
    (samples, logs)
}

/// Begins driver `i`'s planned lane change at `step` when its gap is there; true when it did.
fn lane_change(driver: &mut Driver, i: usize, step: usize, now: &[Sample]) -> bool {
    let Some(change) = &driver.change else {
        return false;
    };
    if step < change.from_step {
        return false;
    }
    let (s, v) = (driver.vehicle.s, driver.vehicle.v);
    let begin = s + 1.0;
    let length = (v * change.duration).max(25.0);
    let base = &driver.route;
    let fits = base
        .approach_end
        .is_none_or(|end| begin + length <= end - 10.0)
        && begin + length + 20.0 < base.path.length();
    if !fits {
        driver.change = None;
        return false;
    }
    if !gap_free(&change.target.path, i, s, now) {
        return false;
    }
    let Some(change) = driver.change.take() else {
        return false;
    };
    let target = change.target;
    let path = base.path.lane_change(&target.path, begin, length);
    // Stations on the new path are offset from the target's by a constant.
    let offset = path.length() - target.path.length();
    let station = path.project(base.path.position(s), s, 5.0);
    driver.route = Route {
        path,
        stop_line: target.stop_line.map(|x| x + offset),
        approach_end: target.approach_end.map(|x| x + offset),
        turn: target.turn,
        connector: target.connector,
    };
    let stop = stop_at(&driver.route, driver.dwell);
    driver.vehicle.switch(station, stop);
    driver.lane_changed = true;
    true
}
