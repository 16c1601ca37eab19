//! The lanes backbone (`--backbone lanes`, the default): proposals that follow the lane graph.
//!
//! 1. The state now (`state_estimate::estimate`) and the lanes the agent may be on (`routes::
//!    start_lanes`: near it, heading its way, fitting its last two seconds).
//! 2. Every route from there through successors (straight on, turns) and lane changes where the
//!    map has a neighbour, long enough for the horizon, with a prior (`routes::routes`).
//! 3. On each route every speed profile that fits the state (`profiles`): keep the speed,
//!    continue the acceleration, speed up, slow down, brake, stop at the stop line, stay or
//!    start off. Routes x profiles are the candidates, each with prior route x profile.
//! 4. K = 6 diverse proposals: a greedy cover of the candidates' endpoints, each step adding
//!    the candidate that most lowers the prior-weighted distance from every candidate's
//!    endpoint to its nearest chosen one (capped at `cover_cap`), so near-duplicates are never
//!    both chosen while likely futures are covered. A proposal's probability is the prior mass
//!    of the candidates nearest to it.
//!
//! Without any start lane (an agent off the map) the kinematic backbone's hypotheses stand in.
//! No learned parts; deterministic (ties broken by candidate order).

use glam::DVec2;

use super::features::{RouteFacts, SceneFacts, lane_features};
use super::kinematic::{hypotheses, probabilities};
use super::profiles::{Profile, STANDING, Track, roll};
use super::routes::{Route, routes, start_lanes};
use super::state_estimate::{Kinematics, history_features};
use super::{FEATURES, MODES, Proposals};
use crate::data::common::DT;
use crate::data::lane_graph::LaneGraph;

/// One candidate future.
pub(super) struct Candidate {
    pub track: Track,
    pub prior: f64,
    pub route: Option<usize>,
    pub profile: Option<Profile>,
}

/// Endpoint distances beyond this count as this much in the cover (metres), growing with the
/// distance the agent would cover at its speed.
fn cover_cap(speed: f64, horizon: f64) -> f64 {
    2.0 + 0.05 * speed * horizon
}

/// Lateral acceleration the routes' curves are taken at: a comfortable 3 m/s^2, or what the
/// agent is taking now if more.
fn lateral_limit(k: &Kinematics) -> f64 {
    (1.15 * k.accel_lat.abs()).clamp(3.0, 6.0)
}

/// Greedy cover of the candidates' endpoints: `MODES` indices (or fewer when there are fewer
/// candidates).
fn choose(candidates: &[Candidate], cap: f64) -> Vec<usize> {
    let ends: Vec<DVec2> = candidates
        .iter()
        .map(|c| c.track.points[c.track.points.len() - 1])
        .collect();
    let total: f64 = candidates.iter().map(|c| c.prior).sum::<f64>().max(1e-12);
    let weights: Vec<f64> = candidates.iter().map(|c| c.prior / total).collect();
    let mut nearest = vec![cap; candidates.len()];
    let mut chosen: Vec<usize> = Vec::with_capacity(MODES);
    while chosen.len() < MODES.min(candidates.len()) {
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (c, end) in ends.iter().enumerate() {
            if chosen.contains(&c) {
                continue;
            }
            let gain: f64 = ends
                .iter()
                .zip(&nearest)
                .zip(&weights)
                .map(|((e, &n), &w)| w * (n - e.distance(*end).min(n)))
                .sum::<f64>()
                + 1e-9 * weights[c];
            if gain > best.0 {
                best = (gain, c);
            }
        }
        let c = best.1;
        chosen.push(c);
        for (n, e) in nearest.iter_mut().zip(&ends) {
            *n = n.min(e.distance(ends[c]));
        }
    }
    chosen
}

/// Each chosen proposal's probability: the prior mass of the candidates whose endpoint is
/// nearest to it, plus a floor.
fn masses(candidates: &[Candidate], chosen: &[usize]) -> Vec<f64> {
    let end = |i: usize| candidates[i].track.points[candidates[i].track.points.len() - 1];
    let mut mass = vec![0.0; chosen.len()];
    for (i, c) in candidates.iter().enumerate() {
        let (mut best, mut at) = (f64::INFINITY, 0);
        for (j, &k) in chosen.iter().enumerate() {
            let d = end(i).distance(end(k));
            if d < best {
                (best, at) = (d, j);
            }
        }
        mass[at] += c.prior;
    }
    let total: f64 = mass.iter().sum::<f64>().max(1e-12);
    let floored: Vec<f64> = mass.iter().map(|m| m / total + 0.02).collect();
    let sum: f64 = floored.iter().sum();
    floored.iter().map(|m| m / sum).collect()
}

/// The kinematic hypotheses as candidates (an agent with no lane to follow).
fn kinematic_candidates(k: &Kinematics, steps: usize) -> Vec<Candidate> {
    let prob = probabilities(k);
    hypotheses(k, steps)
        .into_iter()
        .zip(prob)
        .map(|(r, p)| Candidate {
            track: Track {
                points: r.points.iter().map(|q| DVec2::new(q[0], q[1])).collect(),
                headings: r.headings,
                speeds: r.speeds,
            },
            prior: p,
            route: None,
            profile: None,
        })
        .collect()
}

/// Proposals for a history `[H, 2]` (agent frame, last step now) with validity `valid` on the
/// lane graph `graph` (agent frame), for `steps` future steps.
pub fn propose_lanes(
    history: &[[f64; 2]],
    valid: &[bool],
    k: &Kinematics,
    graph: &LaneGraph,
    steps: usize,
) -> Proposals {
    let horizon = steps as f64 * DT;
    let moving = k.speed >= STANDING;
    let direction = if k.speed > 1.0 { k.direction } else { 0.0 };
    let h = history.len();
    let recent: Vec<DVec2> = (h.saturating_sub(21)..h.saturating_sub(1))
        .step_by(2)
        .filter(|&i| valid[i])
        .map(|i| DVec2::new(history[i][0], history[i][1]))
        .collect();
    let starts = start_lanes(graph, direction, &recent);
    let reach = if moving {
        k.speed * horizon + 0.6 * horizon * horizon
    } else {
        0.75 * horizon * horizon
    };
    let routes: Vec<Route> = routes(graph, &starts, direction, k.speed, reach + 10.0);
    let a_lat = lateral_limit(k);
    let mut candidates = Vec::new();
    for (r, route) in routes.iter().enumerate() {
        let limits = route.curve.speed_limits(a_lat, 2.0);
        let stop = route.stop.map(|line| line - route.start);
        for (profile, weight) in Profile::choices(k.speed, k.accel_long, stop) {
            candidates.push(Candidate {
                track: roll(route, &limits, profile, k.speed, k.accel_long, steps),
                prior: route.prior * weight,
                route: Some(r),
                profile: Some(profile),
            });
        }
    }
    if candidates.len() < MODES {
        // No lane to follow (or, never with today's profiles, too few candidates on it).
        let scale = if candidates.is_empty() { 1.0 } else { 1e-3 };
        candidates.extend(kinematic_candidates(k, steps).into_iter().map(|mut c| {
            c.prior *= scale;
            c
        }));
    }
    let chosen = choose(&candidates, cover_cap(k.speed, horizon));
    let probs = masses(&candidates, &chosen);
    let mut order: Vec<usize> = (0..chosen.len()).collect();
    order.sort_by(|&a, &b| probs[b].total_cmp(&probs[a]).then(a.cmp(&b)));
    let shared = history_features(history, valid, k);
    let scene = SceneFacts {
        starts: starts.len(),
        routes: routes.len(),
        best_start: starts.first().cloned(),
    };
    let ends: Vec<DVec2> = order
        .iter()
        .map(|&j| {
            let t = &candidates[chosen[j]].track;
            t.points[t.points.len() - 1]
        })
        .collect();
    let mut traj = Vec::with_capacity(MODES * steps * 2);
    let mut embed = Vec::with_capacity(MODES * FEATURES);
    let mut prob = Vec::with_capacity(MODES);
    for (rank, &j) in order.iter().enumerate() {
        let c = &candidates[chosen[j]];
        traj.extend(c.track.points.iter().flat_map(|p| [p.x as f32, p.y as f32]));
        let route = c.route.map(|r| {
            let route = &routes[r];
            RouteFacts::of(route, &route.curve.speed_limits(a_lat, 2.0))
        });
        let others = ends
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != rank)
            .map(|(_, e)| e.distance(ends[rank]))
            .fold(f64::INFINITY, f64::min);
        let f = lane_features(
            &shared,
            history,
            k,
            &c.track,
            probs[j],
            rank,
            others,
            &scene,
            route.as_ref(),
            c.profile,
        );
        embed.extend(f.iter().map(|v| v.clamp(-5.0, 5.0) as f32));
        prob.push(probs[j] as f32);
    }
    Proposals { traj, embed, prob }
}
