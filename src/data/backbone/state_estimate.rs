//! What the history says about the agent now, shared by both backbones: a least-squares
//! quadratic fit to the last second of valid history (10 Hz) gives the velocity and acceleration
//! now; from them speed, longitudinal and lateral acceleration and yaw rate (`a_lat / speed`);
//! and the 16 history features every proposal's embedding starts with.

use crate::data::common::DT;

/// What the history says about the agent now (agent frame, SI units).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    /// Speed now, m/s.
    pub speed: f64,
    /// Direction of motion (rad, 0 along the agent's heading).
    pub direction: f64,
    /// Acceleration along the direction of motion, m/s^2.
    pub accel_long: f64,
    /// Acceleration across the direction of motion (left positive), m/s^2.
    pub accel_lat: f64,
    /// Yaw rate `accel_lat / speed`, rad/s, clamped to [-1, 1]; 0 below 1 m/s.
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

/// Speed over the step ending at index `i` of the history (0 without two valid steps).
pub(super) fn speed_at(history: &[[f64; 2]], valid: &[bool], i: usize) -> f64 {
    if i == 0 || !valid[i] || !valid[i - 1] {
        return 0.0;
    }
    let (p, q) = (history[i - 1], history[i]);
    libm::hypot(q[0] - p[0], q[1] - p[1]) / DT
}

/// The 16 history features (the same for every mode).
pub(super) fn history_features(history: &[[f64; 2]], valid: &[bool], k: &Kinematics) -> [f64; 16] {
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
        crate::data::common::wrap_angle(k.direction - past)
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

/// `count` steps of a `steps`-long future evenly spaced, the last one included.
pub(super) fn sample_steps(steps: usize, count: usize) -> Vec<usize> {
    (0..count)
        .map(|j| ((j + 1) * steps).div_ceil(count).max(1) - 1)
        .collect()
}

/// Appends a proposal's positions (x / 50, y / 20), headings (sin, cos) and speeds (/ 10) at the
/// `samples` steps: 5 x `samples.len()` features.
pub(super) fn push_track(
    f: &mut Vec<f64>,
    samples: &[usize],
    point: impl Fn(usize) -> [f64; 2],
    headings: &[f64],
    speeds: &[f64],
) {
    for &i in samples {
        let p = point(i);
        f.push(p[0] / 50.0);
        f.push(p[1] / 20.0);
    }
    for &i in samples {
        f.push(libm::sin(headings[i]));
        f.push(libm::cos(headings[i]));
    }
    f.extend(samples.iter().map(|&i| speeds[i] / 10.0));
}

/// A proposal's shape as it ends, in both backbones' features: its end point (x / 50, y / 20), how
/// far it turned (/ 90 degrees), its length (/ 50 m), its mean curvature (turned / length x 10, 0
/// under 1 m), its peak yaw rate (/ 0.5 rad/s), its final speed (/ 10) and the mean acceleration
/// from the speed now (`speed_now`) to it over `horizon` seconds (/ 3): 8 features.
#[allow(clippy::too_many_arguments)]
pub(super) fn push_shape(
    f: &mut Vec<f64>,
    end: [f64; 2],
    turned: f64,
    length: f64,
    peak_yaw: f64,
    final_speed: f64,
    speed_now: f64,
    horizon: f64,
) {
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
        (final_speed - speed_now) / horizon / 3.0,
    ]);
}

/// Appends the history's last 2 s at 8 evenly spaced steps (x / 50, y / 10): 16 features.
pub(super) fn push_history(f: &mut Vec<f64>, history: &[[f64; 2]]) {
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
}
