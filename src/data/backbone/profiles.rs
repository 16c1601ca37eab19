//! Speed profiles along a route and the proposals they make: from the agent's speed and
//! acceleration now, keep the speed, continue the current acceleration for a while, speed up,
//! slow down, brake, or stop at the route's stop line; a standing agent stays or starts off.
//! Acceleration changes at a bounded jerk, and no profile is faster than the route's curves allow
//! (lateral acceleration `a_lat`, braking ahead of a curve). The lateral offset of the agent from
//! the route's centerline, and its heading against it, blend out smoothly (a lane change blends
//! the whole lane width out after a short delay).

use glam::DVec2;

use super::curve::Curve;
use super::routes::Route;
use crate::data::common::DT;

/// The kinds of speed profile, in feature order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Keep,
    Trend,
    SpeedUp,
    SlowDown,
    Brake,
    StopAtLine,
    Stay,
    StartOff,
}

pub const KINDS: usize = 8;

/// One speed profile: its kind, the acceleration it aims for (m/s^2; for `StartOff` the
/// acceleration it starts with) and, for `StartOff`, how long it waits first (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    pub kind: Kind,
    pub accel: f64,
    pub delay: f64,
}

/// Acceleration changes at most this fast (m/s^3).
const JERK: f64 = 5.0;
/// The agent's acceleration now is trusted within these bounds (m/s^2).
const ACCEL_RANGE: (f64, f64) = (-4.0, 2.5);
/// Below this speed the agent counts as standing (m/s).
pub const STANDING: f64 = 0.5;

impl Profile {
    fn new(kind: Kind, accel: f64, delay: f64) -> Self {
        Self { kind, accel, delay }
    }

    /// The profiles worth trying for an agent at `speed` with acceleration `accel` on a route
    /// whose stop line (if any) is `stop` metres ahead, with their prior weights; at least six.
    pub fn choices(speed: f64, accel: f64, stop: Option<f64>) -> Vec<(Profile, f64)> {
        use Kind::*;
        if speed < STANDING {
            return vec![
                (Self::new(Stay, 0.0, 0.0), 0.4),
                (Self::new(StartOff, 1.5, 0.0), 0.15),
                (Self::new(StartOff, 1.5, 1.5), 0.15),
                (Self::new(StartOff, 1.5, 3.0), 0.1),
                (Self::new(StartOff, 0.7, 0.0), 0.1),
                (Self::new(StartOff, 2.5, 0.5), 0.1),
            ];
        }
        let mut out = vec![
            (Self::new(Keep, 0.0, 0.0), 0.24),
            (Self::new(SpeedUp, 0.6, 0.0), 0.1),
            (Self::new(SpeedUp, 1.5, 0.0), 0.06),
            (Self::new(SlowDown, -0.7, 0.0), 0.12),
            (Self::new(SlowDown, -1.5, 0.0), 0.08),
            (Self::new(Brake, -3.0, 0.0), 0.06),
        ];
        if accel.abs() > 0.4 {
            out.push((
                Self::new(Trend, accel.clamp(ACCEL_RANGE.0, ACCEL_RANGE.1), 0.0),
                0.2,
            ));
        }
        if let Some(d) = stop {
            // Reachable with at most 6 m/s^2 of braking.
            if d > 1.5 && speed * speed / (2.0 * (d - 1.0)) < 6.0 {
                let weight = if accel < -0.5 { 0.4 } else { 0.18 };
                out.push((Self::new(StopAtLine, 0.0, 0.0), weight));
            }
        }
        out
    }

    pub fn kind_index(self) -> usize {
        self.kind as usize
    }

    /// Acceleration this profile aims for at time `t` at speed `v`, `to_stop` metres before
    /// the stop line.
    fn target(self, t: f64, v: f64, v0: f64, to_stop: f64) -> f64 {
        match self.kind {
            Kind::Keep | Kind::Stay => 0.0,
            Kind::Trend => {
                if t < 1.5 {
                    self.accel
                } else {
                    0.0
                }
            }
            Kind::SpeedUp => {
                if v < (v0 + 6.0).min(30.0) {
                    self.accel
                } else {
                    0.0
                }
            }
            Kind::SlowDown | Kind::Brake => self.accel,
            Kind::StopAtLine => {
                let room = (to_stop - 1.0).max(0.3);
                -(v * v / (2.0 * room)).min(6.0)
            }
            Kind::StartOff => {
                if t < self.delay {
                    0.0
                } else if v < 4.0 * self.accel + 4.0 {
                    self.accel
                } else {
                    0.0
                }
            }
        }
    }
}

/// A proposal: positions, headings and speeds at steps 1..=T.
#[derive(Debug, Clone)]
pub struct Track {
    pub points: Vec<DVec2>,
    pub headings: Vec<f64>,
    pub speeds: Vec<f64>,
}

/// Quintic smoothstep on [0, 1].
fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

/// The agent's lateral offset from the route's centerline `x` metres past its projection.
fn lateral(route: &Route, speed: f64, x: f64) -> f64 {
    let (delay, merge) = if route.lane_change != 0 {
        (
            (speed * 0.8).clamp(2.0, 15.0),
            (speed * 3.5).clamp(20.0, 60.0),
        )
    } else {
        (0.0, (speed * 3.0).clamp(15.0, 45.0))
    };
    let decay = route.offset * (1.0 - smoothstep((x - delay) / merge));
    // The heading against the centerline fades over a short bump: slope tan(error) at x = 0.
    let reach = (speed * 1.5).clamp(6.0, 20.0);
    let slope = libm::tan(route.heading_error.clamp(-0.5, 0.5));
    let bump = if x < reach {
        let r = 1.0 - x / reach;
        slope * x * r * r
    } else {
        0.0
    };
    decay + bump
}

/// Rolls `profile` out along `route` for `steps` steps from speed `v0` and acceleration `a0`.
pub fn roll(
    route: &Route,
    limits: &[f64],
    profile: Profile,
    v0: f64,
    a0: f64,
    steps: usize,
) -> Track {
    let a0 = a0.clamp(ACCEL_RANGE.0, ACCEL_RANGE.1);
    let stay = profile.kind == Kind::Stay;
    let stopping = profile.kind == Kind::StopAtLine;
    let (mut s, mut v) = (route.start, if stay { 0.0 } else { v0 });
    let mut a = if v0 < STANDING { 0.0 } else { a0 };
    let mut track = Track {
        points: Vec::with_capacity(steps),
        headings: Vec::with_capacity(steps),
        speeds: Vec::with_capacity(steps),
    };
    let mut last = DVec2::ZERO;
    for step in 0..steps {
        let t = step as f64 * DT;
        let to_stop = route.stop.map_or(f64::INFINITY, |line| line - s);
        let target = if stopping && v < 0.05 {
            0.0
        } else {
            profile.target(t, v, v0, to_stop)
        };
        a += (target - a).clamp(-JERK * DT, JERK * DT);
        let mut next = v + a * DT;
        let cap = Curve::sample(limits, s);
        if next > cap {
            next = cap.max(v - 4.0 * DT);
            a = (next - v) / DT;
        }
        if stay || (stopping && v < 0.05 && target == 0.0) {
            next = 0.0;
        }
        if next <= 0.0 {
            next = 0.0;
            a = 0.0;
        }
        s += 0.5 * (v + next) * DT;
        v = next;
        let p = route
            .curve
            .offset_position(s, lateral(route, v0, s - route.start));
        let d = p - last;
        let heading = if d.length() > 1e-3 {
            libm::atan2(d.y, d.x)
        } else {
            track
                .headings
                .last()
                .copied()
                .unwrap_or_else(|| route.curve.heading(s))
        };
        track.points.push(p);
        track.headings.push(heading);
        track.speeds.push(v);
        last = p;
    }
    track
}
