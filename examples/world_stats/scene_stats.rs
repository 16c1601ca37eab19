//! The scene's lane points and the agent's motion (`SceneStats`, `AgentStats`).

use smartrefine::data::synth::wrap_angle;
use smartrefine::scene::LanePoints;

use crate::plane::*;

#[derive(Default)]
pub(crate) struct SceneStats {
    pub(crate) points: usize,
    pub(crate) junction_share: f64,
    pub(crate) spacing: Vec<f64>,
    /// Nearest step: distance, |heading difference| (deg); and among steps within 90 degrees.
    pub(crate) nearest: (f64, f64),
    pub(crate) nearest_same: Option<(f64, f64)>,
    /// Farthest lane point ahead of the agent (along its heading) and behind it (m).
    pub(crate) reach_ahead: f64,
    pub(crate) reach_behind: f64,
}

pub(crate) fn scene_stats(lanes: &LanePoints, agent: P, heading: f64) -> SceneStats {
    let mut st = SceneStats {
        points: lanes.len(),
        nearest: (f64::INFINITY, 0.0),
        ..SceneStats::default()
    };
    let mut junction = 0;
    let mut same = (f64::INFINITY, 0.0);
    for i in 0..lanes.len() {
        let p = [
            f64::from(lanes.positions[i][0]),
            f64::from(lanes.positions[i][1]),
        ];
        let v = [
            f64::from(lanes.vectors[i][0]),
            f64::from(lanes.vectors[i][1]),
        ];
        st.spacing.push(norm(v));
        let along = dot(sub(p, agent), [heading.cos(), heading.sin()]);
        st.reach_ahead = st.reach_ahead.max(along);
        st.reach_behind = st.reach_behind.max(-along);
        junction += usize::from(lanes.is_intersection[i] != 0);
        let d = point_seg(agent, p, [p[0] + v[0], p[1] + v[1]]);
        let dh = wrap_angle(angle(v) - heading).abs().to_degrees();
        if d < st.nearest.0 {
            st.nearest = (d, dh);
        }
        if dh < 90.0 && d < same.0 {
            same = (d, dh);
        }
    }
    st.junction_share = junction as f64 / lanes.len().max(1) as f64;
    st.nearest_same = same.0.is_finite().then_some(same);
    st
}

/// The focal agent over history (`h` steps, the last the present) and future, agent frame;
/// None where a step is missing.
#[derive(Default)]
pub(crate) struct AgentStats {
    pub(crate) speed_present: Option<f64>,
    pub(crate) speed_hist: Option<f64>,
    pub(crate) speed_future: Option<f64>,
    pub(crate) speed_end: Option<f64>,
    pub(crate) step_speeds_hist: Vec<f64>,
    pub(crate) step_speeds_future: Vec<f64>,
    pub(crate) accel_long: Vec<f64>,
    pub(crate) accel_raw: Vec<f64>,
    pub(crate) accel_residual: Vec<f64>,
    pub(crate) max_abs_accel: Option<f64>,
    pub(crate) net_future_accel: Option<f64>,
    pub(crate) heading_change: Option<f64>,
    pub(crate) curvature: Option<f64>,
    pub(crate) standing: Option<bool>,
    pub(crate) stops_in_future: Option<bool>,
    pub(crate) frame_vs_motion: Option<f64>,
}

pub(crate) fn agent_stats(track: &[Option<P>], present: usize) -> AgentStats {
    let mut st = AgentStats::default();
    let n = track.len();
    let disp = |a: usize, b: usize| match (track[a], track[b]) {
        (Some(p), Some(q)) => Some(sub(q, p)),
        _ => None,
    };
    // Mean speed over a range of steps: valid consecutive pairs only.
    let mean_speed = |from: usize, to: usize| {
        let (mut d, mut t) = (0.0, 0.0);
        for k in from..to {
            if let Some(v) = disp(k, k + 1) {
                d += norm(v);
                t += DT;
            }
        }
        (t > 0.0).then(|| d / t)
    };
    for k in 0..n - 1 {
        if let Some(v) = disp(k, k + 1) {
            if k < present {
                st.step_speeds_hist.push(norm(v) / DT);
            } else {
                st.step_speeds_future.push(norm(v) / DT);
            }
        }
        if k >= 1
            && let (Some(a), Some(b), Some(c)) = (track[k - 1], track[k], track[k + 1])
        {
            st.accel_raw
                .push(norm([c[0] - 2.0 * b[0] + a[0], c[1] - 2.0 * b[1] + a[1]]) / (DT * DT));
        }
    }
    // Second differences less their mean over the 11 around them: what a smooth motion
    // does not explain (measurement noise, jerky control).
    let d2 = |k: usize| match (track[k - 1], track[k], track[k + 1]) {
        (Some(a), Some(b), Some(c)) => Some([c[0] - 2.0 * b[0] + a[0], c[1] - 2.0 * b[1] + a[1]]),
        _ => None,
    };
    for k in 6..n.saturating_sub(6) {
        let window: Option<Vec<P>> = (k - 5..=k + 5).map(d2).collect();
        if let Some(w) = window {
            let m = w.iter().fold([0.0, 0.0], |s, v| [s[0] + v[0], s[1] + v[1]]);
            let m = [m[0] / w.len() as f64, m[1] / w.len() as f64];
            st.accel_residual.push(norm(sub(w[5], m)) / (DT * DT));
        }
    }
    st.speed_present = disp(present - 5, present).map(|v| norm(v) / 0.5);
    st.speed_hist = mean_speed(0, present);
    st.speed_future = mean_speed(present, n - 1);
    st.speed_end = disp(n - 6, n - 1).map(|v| norm(v) / 0.5);
    st.net_future_accel = st
        .speed_present
        .zip(st.speed_end)
        .map(|(a, b)| (b - a) / ((n - 1 - present) as f64 * DT - 0.25));
    // 0.5 s velocities v_k = (p[k+5] - p[k]) / 0.5; acceleration over 0.5 s along them.
    let vel = |k: usize| disp(k, k + 5).map(|v| [v[0] / 0.5, v[1] / 0.5]);
    let mut max_abs: Option<f64> = None;
    for k in 0..n.saturating_sub(10) {
        if let (Some(a), Some(b)) = (vel(k), vel(k + 5)) {
            let mean = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
            if norm(mean) < 1.0 {
                continue;
            }
            let u = [mean[0] / norm(mean), mean[1] / norm(mean)];
            let acc = dot(sub(b, a), u) / 0.5;
            st.accel_long.push(acc);
            max_abs = Some(max_abs.unwrap_or(0.0).max(acc.abs()));
        }
    }
    st.max_abs_accel = max_abs;
    let now = disp(present - 5, present);
    let end = disp(n - 6, n - 1);
    st.standing = st.speed_present.map(|v| v < STANDING);
    let future_speeds: Vec<f64> = (present..n - 5).filter_map(|k| vel(k).map(norm)).collect();
    st.stops_in_future =
        (!future_speeds.is_empty()).then(|| future_speeds.iter().any(|&v| v < STANDING));
    if let Some(v) = now.filter(|v| norm(*v) > 0.5) {
        // The agent frame's x axis is the heading the frame was built with.
        st.frame_vs_motion = Some(angle(v).abs().to_degrees());
        if let Some(e) = end.filter(|e| norm(*e) > 0.5) {
            let change = wrap_angle(angle(e) - angle(v)).abs();
            st.heading_change = Some(change.to_degrees());
            let path: f64 = (present..n - 1)
                .filter_map(|k| disp(k, k + 1))
                .map(norm)
                .sum();
            if path > 5.0 {
                st.curvature = Some(change / path);
            }
        }
    }
    st
}
