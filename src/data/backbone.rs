//! The built-in backbone: K = 6 kinematic hypotheses from the agent's history, a D = 128 feature
//! per hypothesis and a probability for each. It is a reasonable but deliberately imperfect
//! predictor: it never looks at the map, so it misses lane curvature, the moment a turn begins,
//! stops at traffic controls and lane changes; refinement has real errors to fix.
//!
//! State estimate: a least-squares quadratic fit to the last second of valid history (10 Hz)
//! gives the velocity and acceleration now; from them speed, longitudinal and lateral
//! acceleration and yaw rate (`a_lat / speed`).
//!
//! Hypotheses (mode order), each rolled out at 10 Hz from the current speed along the current
//! direction of motion:
//! 0. constant velocity; 1. accelerate at +1.5 m/s^2 (to 25 m/s at most); 2. brake at
//! -2.5 m/s^2 to a stop; 3. constant yaw rate at the estimated rate and the current speed;
//! 4. turn left and 5. turn right: speed eased (1.5 m/s^2) towards 4-7 m/s, turning on a 15 m
//! (left) or 10 m (right) radius, or wider where that would pass 3 m/s^2 of lateral acceleration,
//! until the heading has changed by 90 degrees, then straight.
//!
//! Probabilities: softmax of fixed heuristic logits (constant velocity favoured; turning and
//! acceleration hypotheses gain weight from the estimated yaw rate and acceleration).
//!
//! Features (each scaled to order one and clamped to +-5), per mode:
//! - 0..16 the history's kinematics (the same for every mode): speed / 10, longitudinal and
//!   lateral acceleration / 3, yaw rate / 0.5, direction of motion / 0.5, speed 0.5 s, 1 s and
//!   2 s ago / 10, mean, min and max speed of the history / 10, heading change over the last
//!   2 s, distance covered in the last 2 s / 40, a standing flag, the valid fraction of the
//!   history;
//! - 16..32 the proposal's shape: endpoint x / 50 and y / 20, final heading / (pi / 2), length
//!   / 50, mean curvature * 10, peak yaw rate / 0.5, final speed / 10, mean acceleration / 3,
//!   one-hot mode (6), probability, log-probability / 3;
//! - 32..64 the proposal at 16 evenly spaced steps (x / 50, y / 20); 64..96 its heading there
//!   (sin, cos); 96..112 its speed there / 10;
//! - 112..128 the history's last 2 s at 8 evenly spaced steps (x / 50, y / 10).

use crate::data::synth::DT;

/// Proposals per scene.
pub const MODES: usize = 6;
/// Width of the feature per proposal (the shipped weights' D).
pub const FEATURES: usize = 128;

/// The backbone's output for one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposals {
    /// `[K, T, 2]` agent frame.
    pub traj: Vec<f32>,
    /// `[K, D]`.
    pub embed: Vec<f32>,
    /// `[K]`, sums to 1.
    pub prob: Vec<f32>,
}

/// What the history says about the agent now (agent frame, SI units).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    pub speed: f64,
    /// Direction of motion (rad, 0 along the agent's heading).
    pub direction: f64,
    pub accel_long: f64,
    pub accel_lat: f64,
    pub yaw_rate: f64,
}

/// Velocity and acceleration at the last step from a quadratic least-squares fit to the valid
/// steps of the last second (a line with two points; zero with fewer).
pub fn estimate(history: &[[f64; 2]], valid: &[bool]) -> Kinematics {
    let h = history.len();
    let window: Vec<(f64, [f64; 2])> = (h.saturating_sub(11)..h)
        .filter(|&i| valid[i])
        .map(|i| ((i as f64 - (h - 1) as f64) * DT, history[i]))
        .collect();
    let (v, a) = match window.len() {
        0 | 1 => ([0.0; 2], [0.0; 2]),
        2 => {
            let (t0, p0) = window[0];
            let (t1, p1) = window[1];
            let span = (t1 - t0).max(DT);
            ([(p1[0] - p0[0]) / span, (p1[1] - p0[1]) / span], [0.0; 2])
        }
        _ => quadratic_fit(&window),
    };
    let speed = libm::hypot(v[0], v[1]);
    let direction = if speed > 0.5 {
        libm::atan2(v[1], v[0])
    } else {
        0.0
    };
    let (c, s) = (libm::cos(direction), libm::sin(direction));
    let accel_long = a[0] * c + a[1] * s;
    let accel_lat = -a[0] * s + a[1] * c;
    let yaw_rate = if speed > 1.0 {
        (accel_lat / speed).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    Kinematics {
        speed,
        direction,
        accel_long,
        accel_lat,
        yaw_rate,
    }
}

/// Fits p(t) = c0 + c1 t + c2 t^2 / 2 per axis; returns (c1, c2) at t = 0.
fn quadratic_fit(points: &[(f64, [f64; 2])]) -> ([f64; 2], [f64; 2]) {
    // Normal equations with basis (1, t, t^2 / 2).
    let mut m = [[0.0f64; 3]; 3];
    let mut rhs = [[0.0f64; 3]; 2];
    for &(t, p) in points {
        let basis = [1.0, t, 0.5 * t * t];
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] += basis[r] * basis[c];
            }
            for axis in 0..2 {
                rhs[axis][r] += basis[r] * p[axis];
            }
        }
    }
    let solve = |b: [f64; 3]| -> [f64; 3] {
        let det = |a: [[f64; 3]; 3]| {
            a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
                - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
                + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
        };
        let d = det(m);
        if d.abs() < 1e-12 {
            return [0.0; 3];
        }
        let mut out = [0.0; 3];
        for (col, slot) in out.iter_mut().enumerate() {
            let mut a = m;
            for row in 0..3 {
                a[row][col] = b[row];
            }
            *slot = det(a) / d;
        }
        out
    };
    let (x, y) = (solve(rhs[0]), solve(rhs[1]));
    ([x[1], y[1]], [x[2], y[2]])
}

/// One rolled-out hypothesis: positions, headings and speeds at steps 1..=T.
struct Rollout {
    points: Vec<[f64; 2]>,
    headings: Vec<f64>,
    speeds: Vec<f64>,
}

/// Integrates from the origin at `speed` along `heading`; `control(speed, turned)` gives the
/// acceleration and yaw rate of each step from the speed and the heading change so far.
fn rollout(
    steps: usize,
    speed: f64,
    heading: f64,
    control: impl Fn(f64, f64) -> (f64, f64),
) -> Rollout {
    let (mut x, mut y, mut v, mut theta) = (0.0f64, 0.0f64, speed, heading);
    let mut out = Rollout {
        points: Vec::with_capacity(steps),
        headings: Vec::with_capacity(steps),
        speeds: Vec::with_capacity(steps),
    };
    for _ in 0..steps {
        let (accel, yaw) = control(v, theta - heading);
        let v_next = (v + accel * DT).max(0.0);
        let theta_next = theta + yaw * DT;
        let (v_mid, theta_mid) = (0.5 * (v + v_next), 0.5 * (theta + theta_next));
        x += v_mid * DT * libm::cos(theta_mid);
        y += v_mid * DT * libm::sin(theta_mid);
        v = v_next;
        theta = theta_next;
        out.points.push([x, y]);
        out.headings.push(theta);
        out.speeds.push(v);
    }
    out
}

/// Acceleration that eases `v` towards `target` at `rate`.
fn ease(v: f64, target: f64, rate: f64) -> f64 {
    ((target - v) / DT).clamp(-rate, rate)
}

fn hypotheses(k: &Kinematics, steps: usize) -> Vec<Rollout> {
    let (v0, dir) = (k.speed, k.direction);
    let quarter = std::f64::consts::FRAC_PI_2;
    let turn = move |radius: f64, sign: f64| {
        move |v: f64, turned: f64| {
            let target = v0.clamp(4.0, 7.0);
            // The turn's radius, widened so that lateral acceleration stays under 3 m/s^2.
            let yaw = if turned.abs() < quarter {
                sign * (v / radius).min(3.0 / v.max(0.1))
            } else {
                0.0
            };
            (ease(v, target, 1.5), yaw)
        }
    };
    vec![
        rollout(steps, v0, dir, |_, _| (0.0, 0.0)),
        rollout(steps, v0, dir, |v, _| (ease(v, 25.0, 1.5), 0.0)),
        rollout(steps, v0, dir, |v, _| (ease(v, 0.0, 2.5), 0.0)),
        rollout(steps, v0, dir, |_, _| (0.0, k.yaw_rate)),
        rollout(steps, v0, dir, turn(15.0, 1.0)),
        rollout(steps, v0, dir, turn(10.0, -1.0)),
    ]
}

/// Heuristic mode probabilities.
fn probabilities(k: &Kinematics) -> [f64; MODES] {
    let standing = if k.speed < 0.5 { 1.0 } else { 0.0 };
    let slow = if k.speed < 8.0 { 1.0 } else { 0.0 };
    let logits = [
        1.0,
        0.3 + 0.5 * k.accel_long.max(0.0) + 0.6 * standing,
        0.3 + 0.5 * (-k.accel_long).max(0.0),
        0.5 + 2.0 * k.yaw_rate.abs(),
        0.2 + 1.5 * k.yaw_rate.max(0.0) + 0.3 * slow,
        0.2 + 1.5 * (-k.yaw_rate).max(0.0) + 0.3 * slow,
    ];
    let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let exp = logits.map(|l| libm::exp(l - max));
    let total: f64 = exp.iter().sum();
    exp.map(|e| e / total)
}

/// Speed over the step ending at index `i` of the history (0 without two valid steps).
fn speed_at(history: &[[f64; 2]], valid: &[bool], i: usize) -> f64 {
    if i == 0 || !valid[i] || !valid[i - 1] {
        return 0.0;
    }
    let (p, q) = (history[i - 1], history[i]);
    libm::hypot(q[0] - p[0], q[1] - p[1]) / DT
}

/// The 16 history features (the same for every mode).
fn history_features(history: &[[f64; 2]], valid: &[bool], k: &Kinematics) -> [f64; 16] {
    let h = history.len();
    let back = |seconds: f64| h.saturating_sub(1 + (seconds / DT).round() as usize);
    let speeds: Vec<f64> = (1..h)
        .filter(|&i| valid[i] && valid[i - 1])
        .map(|i| speed_at(history, valid, i))
        .collect();
    let mean = speeds.iter().sum::<f64>() / speeds.len().max(1) as f64;
    let min = speeds.iter().copied().fold(f64::INFINITY, f64::min);
    let max = speeds.iter().copied().fold(0.0, f64::max);
    let two = back(2.0);
    let (p, q) = (history[two], history[h - 1]);
    let past = if valid[two] && (two + 1 < h) && valid[two + 1] {
        let n = history[two + 1];
        libm::atan2(n[1] - p[1], n[0] - p[0])
    } else {
        0.0
    };
    let turned = if libm::hypot(q[0] - p[0], q[1] - p[1]) > 1.0 {
        super::synth::wrap_angle(k.direction - past)
    } else {
        0.0
    };
    let covered: f64 = (two + 1..h)
        .filter(|&i| valid[i] && valid[i - 1])
        .map(|i| speed_at(history, valid, i) * DT)
        .sum();
    [
        k.speed / 10.0,
        k.accel_long / 3.0,
        k.accel_lat / 3.0,
        k.yaw_rate / 0.5,
        k.direction / 0.5,
        speed_at(history, valid, back(0.5)) / 10.0,
        speed_at(history, valid, back(1.0)) / 10.0,
        speed_at(history, valid, two) / 10.0,
        mean / 10.0,
        if min.is_finite() { min / 10.0 } else { 0.0 },
        max / 10.0,
        turned,
        covered / 40.0,
        if k.speed < 0.5 { 1.0 } else { 0.0 },
        valid.iter().filter(|&&v| v).count() as f64 / h.max(1) as f64,
        0.0,
    ]
}

/// Proposals, features and probabilities for a history `[H, 2]` (agent frame, 10 Hz, last step
/// now) of which `valid` marks the observed steps (all when None), for `future_steps` steps.
pub fn propose(history: &[[f64; 2]], valid: Option<&[bool]>, future_steps: usize) -> Proposals {
    if future_steps == 0 {
        return Proposals {
            traj: Vec::new(),
            embed: vec![0.0; MODES * FEATURES],
            prob: vec![1.0 / MODES as f32; MODES],
        };
    }
    let all = vec![true; history.len()];
    let valid = match valid {
        Some(v) if v.len() == history.len() => v,
        _ => &all,
    };
    let k = if history.is_empty() {
        Kinematics::default()
    } else {
        estimate(history, valid)
    };
    let rollouts = hypotheses(&k, future_steps);
    let prob = probabilities(&k);
    let shared = if history.is_empty() {
        [0.0; 16]
    } else {
        history_features(history, valid, &k)
    };
    let samples: Vec<usize> = (0..16)
        .map(|j| ((j + 1) * future_steps).div_ceil(16).max(1) - 1)
        .collect();
    let mut traj = Vec::with_capacity(MODES * future_steps * 2);
    let mut embed = Vec::with_capacity(MODES * FEATURES);
    for (mode, r) in rollouts.iter().enumerate() {
        traj.extend(r.points.iter().flat_map(|p| [p[0] as f32, p[1] as f32]));
        let mut f = Vec::with_capacity(FEATURES);
        f.extend_from_slice(&shared);
        let end = r.points[future_steps - 1];
        let length: f64 = std::iter::once([0.0, 0.0])
            .chain(r.points.iter().copied())
            .collect::<Vec<_>>()
            .windows(2)
            .map(|w| libm::hypot(w[1][0] - w[0][0], w[1][1] - w[0][1]))
            .sum();
        let turned = r.headings[future_steps - 1] - k.direction;
        let peak_yaw = r
            .headings
            .windows(2)
            .map(|w| ((w[1] - w[0]) / DT).abs())
            .fold(0.0, f64::max);
        let final_speed = r.speeds[future_steps - 1];
        let horizon = future_steps as f64 * DT;
        f.extend_from_slice(&[
            end[0] / 50.0,
            end[1] / 20.0,
            turned / std::f64::consts::FRAC_PI_2,
            length / 50.0,
            if length > 1.0 {
                turned / length * 10.0
            } else {
                0.0
            },
            peak_yaw / 0.5,
            final_speed / 10.0,
            (final_speed - k.speed) / horizon / 3.0,
        ]);
        f.extend((0..MODES).map(|m| if m == mode { 1.0 } else { 0.0 }));
        f.push(prob[mode]);
        f.push(libm::log(prob[mode]) / 3.0);
        for &i in &samples {
            f.push(r.points[i][0] / 50.0);
            f.push(r.points[i][1] / 20.0);
        }
        for &i in &samples {
            f.push(libm::sin(r.headings[i]));
            f.push(libm::cos(r.headings[i]));
        }
        f.extend(samples.iter().map(|&i| r.speeds[i] / 10.0));
        let h = history.len();
        for j in 0..8 {
            let back = (20 - j * 20 / 8).min(h.saturating_sub(1));
            let p = history
                .get(h.wrapping_sub(1 + back))
                .copied()
                .unwrap_or([0.0; 2]);
            f.push(p[0] / 50.0);
            f.push(p[1] / 10.0);
        }
        debug_assert_eq!(f.len(), FEATURES);
        embed.extend(f.iter().map(|v| v.clamp(-5.0, 5.0) as f32));
    }
    Proposals {
        traj,
        embed,
        prob: prob.iter().map(|&p| p as f32).collect(),
    }
}
