//! The lanes backbone's 128-wide feature per proposal (each value scaled to order one; the
//! caller clamps to +-5):
//! - 0..16 the history's kinematics (`state_estimate::history_features`, the same for every
//!   mode);
//! - 16..24 the proposal's shape: endpoint x / 50 and y / 20, heading change / (pi / 2), length
//!   / 50, mean curvature * 10, peak yaw rate / 0.5, final speed / 10, mean acceleration / 3;
//! - 24..40 its route: on a lane (1) or kinematic (0), the agent's offset from the route / 2 and
//!   heading against it / 0.5, the start's cost / 4, lane change (+1 left, -1 right), first turn
//!   (+1 left, -1 right), distance to the intersection it enters / 50 and whether it does,
//!   distance to its stop line / 50 and whether it has one, the route's prior, its log / 3, the
//!   number of start lanes / 4 and of routes / 16, the largest curvature ahead * 10, the
//!   lowest curve speed ahead / 10;
//! - 40..48 the speed profile's kind, one-hot (keep, trend, speed up, slow down, brake, stop at
//!   the line, stay, start off);
//! - 48..56 the proposal's probability, its log / 3, its rank one-hot (6);
//! - 56..72 the proposal at 8 evenly spaced steps (x / 50, y / 20); 72..88 its heading there
//!   (sin, cos); 88..96 its speed there / 10;
//! - 96..112 the history's last 2 s at 8 evenly spaced steps (x / 50, y / 10);
//! - 112..120 the route's curvature at 8 evenly spaced stations ahead * 10; 120..125 the
//!   route's curve speed at the first five / 10; 125, 126 the profile's acceleration / 3 and
//!   delay / 3; 127 the distance to the nearest other proposal's endpoint / 10.

use super::curve::{Curve, STEP};
use super::profiles::{KINDS, Profile, Track};
use super::routes::{Route, Start};
use super::state_estimate::{Kinematics, push_history, push_shape, push_track, sample_steps};
use super::{FEATURES, MODES};
use crate::data::common::{DT, Turn};

/// What the scene's lane search found.
pub(super) struct SceneFacts {
    pub starts: usize,
    pub routes: usize,
    pub best_start: Option<Start>,
}

/// A route as the features see it.
pub(super) struct RouteFacts {
    offset: f64,
    heading_error: f64,
    start_cost: f64,
    lane_change: f64,
    turn: f64,
    intersection: Option<f64>,
    stop: Option<f64>,
    prior: f64,
    max_curvature: f64,
    min_speed: f64,
    curvature: [f64; 8],
    speed: [f64; 8],
}

impl RouteFacts {
    /// Facts of `route` over the next 80 m, with its curve speed `limits`.
    pub fn of(route: &Route, limits: &[f64]) -> Self {
        let ahead = 80.0;
        let index = |s: f64| ((s / STEP).round().max(0.0) as usize).min(route.curve.len() - 1);
        let stations: Vec<f64> = (0..8)
            .map(|j| route.start + ahead * (j as f64 + 1.0) / 8.0)
            .collect();
        let (from, to) = (index(route.start), index(route.start + ahead));
        let max_curvature = (from..=to)
            .map(|i| route.curve.curvature(i).abs())
            .fold(0.0, f64::max);
        let min_speed = (from..=to).map(|i| limits[i]).fold(f64::INFINITY, f64::min);
        Self {
            offset: route.offset,
            heading_error: route.heading_error,
            start_cost: route.start_cost,
            lane_change: f64::from(route.lane_change),
            turn: match route.turn {
                Turn::None => 0.0,
                Turn::Left => 1.0,
                Turn::Right => -1.0,
            },
            intersection: route.intersection.map(|s| s - route.start),
            stop: route.stop.map(|s| s - route.start),
            prior: route.prior,
            max_curvature,
            min_speed,
            curvature: std::array::from_fn(|j| route.curve.curvature(index(stations[j]))),
            speed: std::array::from_fn(|j| Curve::sample(limits, stations[j]).min(30.0)),
        }
    }
}

/// The feature of one proposal (see the module header for the layout).
#[allow(clippy::too_many_arguments)]
pub(super) fn lane_features(
    shared: &[f64; 16],
    history: &[[f64; 2]],
    k: &Kinematics,
    track: &Track,
    prob: f64,
    rank: usize,
    nearest_other: f64,
    scene: &SceneFacts,
    route: Option<&RouteFacts>,
    profile: Option<Profile>,
) -> Vec<f64> {
    let steps = track.points.len();
    let mut f = Vec::with_capacity(FEATURES);
    f.extend_from_slice(shared);
    let end = track.points[steps - 1];
    let mut length = track.points[0].length();
    for w in track.points.windows(2) {
        length += w[0].distance(w[1]);
    }
    let turned = track.headings[steps - 1] - k.direction;
    let peak_yaw = track
        .headings
        .windows(2)
        .map(|w| crate::data::common::wrap_angle(w[1] - w[0]).abs() / DT)
        .fold(0.0, f64::max);
    let final_speed = track.speeds[steps - 1];
    let horizon = steps as f64 * DT;
    push_shape(
        &mut f,
        [end.x, end.y],
        turned,
        length,
        peak_yaw,
        final_speed,
        k.speed,
        horizon,
    );
    let flag = |x: Option<f64>| {
        (
            x.map_or(0.0, |d| d / 50.0),
            f64::from(u8::from(x.is_some())),
        )
    };
    match route {
        Some(r) => {
            let (to_intersection, enters) = flag(r.intersection);
            let (to_stop, stops) = flag(r.stop);
            f.extend_from_slice(&[
                1.0,
                r.offset / 2.0,
                r.heading_error / 0.5,
                r.start_cost / 4.0,
                r.lane_change,
                r.turn,
                to_intersection,
                enters,
                to_stop,
                stops,
                r.prior,
                libm::log(r.prior.max(1e-6)) / 3.0,
                scene.starts as f64 / 4.0,
                scene.routes as f64 / 16.0,
                r.max_curvature * 10.0,
                r.min_speed.min(30.0) / 10.0,
            ]);
        }
        None => {
            let distance = scene.best_start.as_ref().map_or(0.0, |s| s.distance / 2.0);
            f.extend_from_slice(&[0.0, distance]);
            f.extend(std::iter::repeat_n(0.0, 14));
        }
    }
    f.extend((0..KINDS).map(|i| f64::from(u8::from(profile.map(Profile::kind_index) == Some(i)))));
    f.push(prob);
    f.push(libm::log(prob.max(1e-6)) / 3.0);
    f.extend((0..MODES).map(|m| f64::from(u8::from(m == rank))));
    let samples = sample_steps(steps, 8);
    let point = |i: usize| [track.points[i].x, track.points[i].y];
    push_track(&mut f, &samples, point, &track.headings, &track.speeds);
    push_history(&mut f, history);
    match route {
        Some(r) => {
            f.extend(r.curvature.iter().map(|c| c * 10.0));
            f.extend(r.speed[..5].iter().map(|v| v / 10.0));
        }
        None => f.extend(std::iter::repeat_n(0.0, 13)),
    }
    f.push(profile.map_or(0.0, |p| p.accel / 3.0));
    f.push(profile.map_or(0.0, |p| p.delay / 3.0));
    f.push(if nearest_other.is_finite() {
        nearest_other / 10.0
    } else {
        0.0
    });
    debug_assert_eq!(f.len(), FEATURES);
    f
}
