//! The kinematic backbone (`--backbone kinematic`): K = 6 kinematic hypotheses from the agent's
//! history, a D = 128 feature per hypothesis and a probability for each. It never looks at the
//! map, so it misses lane curvature, the moment a turn begins, stops at traffic controls and lane
//! changes. The state estimate is `state_estimate::estimate`.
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

use super::state_estimate::{
    Kinematics, estimate, history_features, push_history, push_shape, push_track, sample_steps,
};
use super::{FEATURES, MODES, Proposals};
use crate::data::common::DT;

/// One rolled-out hypothesis: positions, headings and speeds at steps 1..=T.
pub(super) struct Rollout {
    pub(super) points: Vec<[f64; 2]>,
    pub(super) headings: Vec<f64>,
    pub(super) speeds: Vec<f64>,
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

pub(super) fn hypotheses(k: &Kinematics, steps: usize) -> Vec<Rollout> {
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
pub(super) fn probabilities(k: &Kinematics) -> [f64; MODES] {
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
    let samples = sample_steps(future_steps, 16);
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
        push_shape(
            &mut f,
            end,
            turned,
            length,
            peak_yaw,
            final_speed,
            k.speed,
            horizon,
        );
        f.extend((0..MODES).map(|m| if m == mode { 1.0 } else { 0.0 }));
        f.push(prob[mode]);
        f.push(libm::log(prob[mode]) / 3.0);
        push_track(&mut f, &samples, |i| r.points[i], &r.headings, &r.speeds);
        push_history(&mut f, history);
        debug_assert_eq!(f.len(), FEATURES);
        embed.extend(f.iter().map(|v| v.clamp(-5.0, 5.0) as f32));
    }
    Proposals {
        traj,
        embed,
        prob: prob.iter().map(|&p| p as f32).collect(),
    }
}
