//! The simulated driver: follows a path at 10 Hz with a longitudinal controller and a lateral
//! drift, both with noise.
//!
//! Longitudinal: the speed target is the lowest of the desired speed (a plan of changes over
//! time: speeding up, slowing down, a hard brake), the speed from which every curve ahead can be
//! reached at its comfortable speed `sqrt(a_lat / |kappa|)` braking at `b_comfort`, and, before a
//! traffic control the driver obeys, the speed that stops at the stop line. The acceleration is a
//! proportional law on that target plus an Ornstein-Uhlenbeck disturbance, jerk-limited and
//! clamped to [-HARD_BRAKE, a_max]. Stopped at a stop line, the vehicle waits out its dwell time.
//! Lateral: an offset from the path that follows a critically damped random process in distance
//! travelled (so a standing vehicle does not drift), clamped to +-MAX_DRIFT.

use glam::DVec2;

use super::geometry::{Path, direction, left_normal};
use crate::data::common::DT;

/// The strongest braking any driver applies (m/s^2).
pub const HARD_BRAKE: f64 = 6.0;
/// Largest lateral offset from the lane centre (m).
pub const MAX_DRIFT: f64 = 0.6;

/// How one driver drives.
#[derive(Debug, Clone)]
pub struct Style {
    /// Strongest acceleration (m/s^2).
    pub a_max: f64,
    /// Comfortable braking for curves and stops (m/s^2).
    pub b_comfort: f64,
    /// Comfortable lateral acceleration in curves (m/s^2).
    pub a_lateral: f64,
    /// Proportional gain of the speed controller (1/s).
    pub gain: f64,
    /// Largest rate of change of acceleration (m/s^3).
    pub jerk: f64,
    /// Standard deviation of the acceleration disturbance (m/s^2), correlation time 1 s.
    pub accel_noise: f64,
    /// Standard deviation of the lateral offset (m) and its correlation length (m).
    pub drift: f64,
    pub drift_length: f64,
}

/// Desired speed over time: `(time s, speed m/s)` changes, the first at time 0.
#[derive(Debug, Clone)]
pub struct SpeedPlan {
    pub changes: Vec<(f64, f64)>,
}

impl SpeedPlan {
    pub fn at(&self, time: f64) -> f64 {
        self.changes
            .iter()
            .take_while(|(t, _)| *t <= time)
            .last()
            .map_or(0.0, |(_, v)| *v)
    }
}

/// A traffic control the driver stops at: stop line station and time waited once stopped.
#[derive(Debug, Clone, Copy)]
pub struct StopPlan {
    pub station: f64,
    pub dwell: f64,
}

/// Standard normal deviates drawn in advance, one per step, so that two runs of the same driver
/// on two paths see the same disturbances.
#[derive(Debug, Clone)]
pub struct Noise {
    pub accel: Vec<f64>,
    pub lateral: Vec<f64>,
}

/// The vehicle at one step.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub position: DVec2,
    /// Heading of the vehicle (rad): the path's, turned by the drift's slope.
    pub heading: f64,
    pub speed: f64,
    /// Station along the path (m).
    pub station: f64,
    /// Standing at a stop line.
    pub stopped: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum StopState {
    Approaching,
    Waiting { since: f64 },
    Done,
}

/// Drives `path` from station `start` at speed `v0` for `steps` steps (the first sample is the
/// start).
#[allow(clippy::too_many_arguments)]
pub fn drive(
    path: &Path,
    start: f64,
    v0: f64,
    steps: usize,
    style: &Style,
    plan: &SpeedPlan,
    stop: Option<StopPlan>,
    noise: &Noise,
) -> Vec<Sample> {
    let mut vehicle = Vehicle::new(start, v0, stop);
    let mut out = Vec::with_capacity(steps);
    for step in 0..steps {
        out.push(vehicle.sample(path));
        vehicle.advance(path, step, style, plan, noise, &Ahead::default());
    }
    out
}

/// What other vehicles demand of a driver at one step: the acceleration that keeps its gap to
/// the vehicle ahead (the car-following law), and points where it must stop (metres ahead) to
/// give way.
#[derive(Debug, Clone, Default)]
pub struct Ahead {
    pub follow: Option<f64>,
    pub stops: Vec<f64>,
}

/// One vehicle's state between steps, advanced one step at a time (`drive` runs it alone; the
/// multi-agent traffic runs several, each told what the others demand).
#[derive(Debug, Clone)]
pub struct Vehicle {
    pub s: f64,
    pub v: f64,
    pub a: f64,
    drift: f64,
    drift_slope: f64,
    disturbance: f64,
    state: StopState,
    stop: Option<StopPlan>,
}

impl Vehicle {
    pub fn new(start: f64, v0: f64, stop: Option<StopPlan>) -> Self {
        Self {
            s: start,
            v: v0,
            a: 0.0,
            drift: 0.0,
            drift_slope: 0.0,
            disturbance: 0.0,
            state: if stop.is_some() {
                StopState::Approaching
            } else {
                StopState::Done
            },
            stop,
        }
    }

    /// The vehicle now on `path`.
    pub fn sample(&self, path: &Path) -> Sample {
        let base = path.position(self.s);
        let heading = path.heading(self.s);
        Sample {
            position: base + left_normal(direction(heading)) * self.drift,
            heading: heading + libm::atan(self.drift_slope),
            speed: self.v,
            station: self.s,
            stopped: matches!(self.state, StopState::Waiting { .. }),
        }
    }

    /// Moves onto `path` (a lane change from the current one) at station `s`, keeping speed and
    /// drift, with the traffic control `stop` of the new path.
    pub fn switch(&mut self, s: f64, stop: Option<StopPlan>) {
        self.s = s;
        if self.state == StopState::Approaching || stop.is_none() {
            self.state = if stop.is_some() {
                StopState::Approaching
            } else {
                StopState::Done
            };
        }
        self.stop = stop;
    }

    /// One step of 0.1 s after step `step`: the stop state, the longitudinal controller under the
    /// limits of the path and of `ahead`, and the lateral drift.
    pub fn advance(
        &mut self,
        path: &Path,
        step: usize,
        style: &Style,
        plan: &SpeedPlan,
        noise: &Noise,
        ahead: &Ahead,
    ) {
        let decay = libm::exp(-DT);
        let time = step as f64 * DT;
        let (s, v) = (self.s, self.v);
        self.disturbance = self.disturbance * decay
            + style.accel_noise * libm::sqrt(1.0 - decay * decay) * noise.accel[step];
        if let (Some(plan), StopState::Approaching) = (self.stop, self.state) {
            let to_go = plan.station - s;
            if to_go < 2.0 && v < 0.3 {
                self.state = StopState::Waiting { since: time };
            } else if to_go < -2.0 {
                self.state = StopState::Done;
            }
        }
        if let (Some(plan), StopState::Waiting { since }) = (self.stop, self.state) {
            if time - since >= plan.dwell {
                self.state = StopState::Done;
            } else {
                self.v = 0.0;
                self.a = 0.0;
                return;
            }
        }

        let stop_line = match (self.stop, self.state) {
            (Some(plan), StopState::Approaching) => Some(plan.station),
            _ => None,
        };
        let cruise = style.gain * (plan.at(time) - v);
        let mut limit = constraint(path, s, v, style, stop_line);
        for &distance in &ahead.stops {
            limit = limit.min(stop_demand(v, distance, style));
        }
        if let Some(follow) = ahead.follow {
            limit = limit.min(follow);
        }
        let command = (cruise.min(limit) + self.disturbance).clamp(-HARD_BRAKE, style.a_max);
        // Braking may build up twice as fast as acceleration.
        let change = (command - self.a).clamp(-2.0 * style.jerk * DT, style.jerk * DT);
        let mut a = (self.a + change).clamp(-HARD_BRAKE, style.a_max);
        let mut v = v;
        let ds = if v + a * DT < 0.0 {
            let travelled = if a < 0.0 { v * v / (-2.0 * a) } else { 0.0 };
            v = 0.0;
            a = a.max(0.0);
            travelled
        } else {
            let travelled = v * DT + 0.5 * a * DT * DT;
            v += a * DT;
            travelled
        };
        self.s += ds;
        self.v = v;
        self.a = a;

        // Lateral drift: x'' = -x / L^2 - 2 x' / L + sigma * white noise, in distance.
        let l = style.drift_length;
        let sigma = style.drift * 2.0 / libm::sqrt(l * l * l);
        self.drift_slope += (-self.drift / (l * l) - 2.0 * self.drift_slope / l) * ds
            + sigma * libm::sqrt(ds) * noise.lateral[step];
        self.drift += self.drift_slope * ds;
        if self.drift.abs() > MAX_DRIFT {
            self.drift = self.drift.clamp(-MAX_DRIFT, MAX_DRIFT);
            self.drift_slope = 0.0;
        }
    }
}

/// The acceleration that stops `distance` metres ahead from speed `v` (as for a stop line): none
/// while gentler than 0.8 of the comfortable braking, unless within 2 m.
fn stop_demand(v: f64, distance: f64, style: &Style) -> f64 {
    let distance = distance.max(0.0);
    let required = if distance < 0.3 {
        v / DT
    } else {
        v * v / (2.0 * distance)
    };
    if required > 0.8 * style.b_comfort || distance < 2.0 {
        -required
    } else {
        f64::INFINITY
    }
}

/// Points ahead the driver must pass slower than it goes: `(distance, speed)` for every curve
/// within braking reach (its comfortable speed `sqrt(a_lat / |kappa|)`), the stop line (speed 0,
/// 0.3 m before it) and the end of the path.
fn limits(path: &Path, s: f64, v: f64, style: &Style, stop_line: Option<f64>) -> Vec<(f64, f64)> {
    let reach = (v * v / style.b_comfort + 20.0).min(200.0);
    let mut out = Vec::new();
    let mut ahead = 0.0;
    while ahead <= reach {
        let kappa = path.curvature_at(s + ahead).abs().max(1e-4);
        out.push((ahead, libm::sqrt(style.a_lateral / kappa)));
        ahead += 2.0;
    }
    if let Some(line) = stop_line {
        out.push(((line - 0.3 - s).max(0.0), 0.0));
    }
    out.push(((path.length() - 5.0 - s).max(0.0), 0.0));
    out
}

/// The acceleration the limits ahead demand: the constant deceleration that reaches a limit's
/// speed exactly there, once that exceeds 0.8 of the comfortable braking (gentler demands are
/// left to cruising) or, for a stop, within 2 m of it; a curve within 2 m, a firm proportional
/// law on its speed.
fn constraint(path: &Path, s: f64, v: f64, style: &Style, stop_line: Option<f64>) -> f64 {
    let mut a = f64::INFINITY;
    for (distance, speed) in limits(path, s, v, style, stop_line) {
        if speed == 0.0 {
            // Stop exactly at the point: constant deceleration, begun in time.
            let required = if distance < 0.3 {
                v / DT
            } else {
                v * v / (2.0 * distance)
            };
            if required > 0.8 * style.b_comfort || distance < 2.0 {
                a = a.min(-required);
            }
        } else if distance < 2.0 {
            a = a.min(2.0 * (speed - v));
        } else if v > speed {
            let required = (v * v - speed * speed) / (2.0 * distance);
            if required > 0.8 * style.b_comfort {
                a = a.min(-required);
            }
        }
    }
    a
}

/// The highest speed at station `s` from which every limit ahead is reached braking at
/// `0.8 b_comfort` at most.
pub fn safe_speed(path: &Path, s: f64, style: &Style, stop_line: Option<f64>) -> f64 {
    limits(path, s, 30.0, style, stop_line)
        .into_iter()
        .map(|(d, v)| libm::sqrt(v * v + 1.6 * style.b_comfort * d))
        .fold(f64::INFINITY, f64::min)
}
