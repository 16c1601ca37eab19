//! Collected values per side (real, synthetic) and the printed table.

use std::collections::BTreeMap;

use crate::{map_stats::*, plane::*, scene_stats::*};

#[derive(Default)]
pub(crate) struct Side {
    pub(crate) values: BTreeMap<&'static str, Vec<f64>>,
}

impl Side {
    pub(crate) fn add(&mut self, key: &'static str, v: f64) {
        self.values.entry(key).or_default().push(v);
    }
    pub(crate) fn extend(&mut self, key: &'static str, v: &[f64]) {
        self.values.entry(key).or_default().extend_from_slice(v);
    }
    pub(crate) fn opt(&mut self, key: &'static str, v: Option<f64>) {
        if let Some(v) = v {
            self.add(key, v);
        }
        self.values.entry(key).or_default();
    }
}

/// Everything one scene contributes, real or synthetic.
pub(crate) fn collect(
    side: &mut Side,
    map: &MapStats,
    scene: &SceneStats,
    agent: &AgentStats,
    segments_in_scene: usize,
) {
    side.extend("spacing_map", &map.spacing);
    side.extend("spacing_map_bike", &map.spacing_bike);
    side.extend("spacing_scene", &scene.spacing);
    side.extend("seg_len", &map.seg_len);
    side.extend("seg_len_junction", &map.seg_len_junction);
    side.extend("seg_len_bike", &map.seg_len_bike);
    side.extend("group_vehicle", &map.group_vehicle);
    side.extend("group_all", &map.group_all);
    side.opt("group_at_agent", map.group_at_agent);
    side.extend("width_bounds", &map.width_bounds);
    side.extend("width_bounds_bike", &map.width_bounds_bike);
    side.extend("width_neighbour", &map.width_neighbour);
    side.add("junctions", map.junction_count as f64);
    side.extend("junction_diameter", &map.junction_diameter);
    side.extend("junction_segments", &map.junction_segments);
    side.extend("junction_spacing", &map.junction_spacing);
    side.opt(
        "nearest_junction_diameter",
        map.nearest_junction.map(|j| j.1),
    );
    side.opt(
        "nearest_junction_distance",
        map.nearest_junction.map(|j| j.0),
    );
    side.extend("connector_len", &map.connector_len);
    side.extend("connector_turn", &map.connector_turn);
    side.add("junction_share", scene.junction_share);
    side.add("points", scene.points as f64);
    side.add("segments", segments_in_scene as f64);
    side.add("reach_ahead", scene.reach_ahead);
    side.add("reach_behind", scene.reach_behind);
    side.add("nearest_dist", scene.nearest.0);
    side.add("nearest_dh", scene.nearest.1);
    side.opt("nearest_same_dist", scene.nearest_same.map(|n| n.0));
    side.opt("nearest_same_dh", scene.nearest_same.map(|n| n.1));
    side.opt("speed_present", agent.speed_present);
    side.opt("speed_hist", agent.speed_hist);
    side.opt("speed_future", agent.speed_future);
    side.opt("speed_end", agent.speed_end);
    side.extend("step_speed_hist", &agent.step_speeds_hist);
    side.extend("step_speed_future", &agent.step_speeds_future);
    side.extend("accel_long", &agent.accel_long);
    side.extend(
        "accel_long_abs",
        &agent.accel_long.iter().map(|a| a.abs()).collect::<Vec<_>>(),
    );
    side.opt("max_abs_accel", agent.max_abs_accel);
    side.opt("net_future_accel", agent.net_future_accel);
    side.extend("accel_raw", &agent.accel_raw);
    side.extend("accel_residual", &agent.accel_residual);
    side.opt("heading_change", agent.heading_change);
    side.opt("curvature", agent.curvature);
    side.opt(
        "standing",
        agent.standing.map(|s| if s { 1.0 } else { 0.0 }),
    );
    side.opt(
        "stops_future",
        agent.stops_in_future.map(|s| if s { 1.0 } else { 0.0 }),
    );
    side.opt("frame_vs_motion", agent.frame_vs_motion);
}

pub(crate) struct Row {
    pub(crate) label: &'static str,
    pub(crate) key: &'static str,
    /// Print the mean (a share when the values are 0/1).
    pub(crate) mean: bool,
}

pub(crate) const fn row(label: &'static str, key: &'static str, mean: bool) -> Row {
    Row { label, key, mean }
}

pub(crate) const ROWS: &[(&str, &[Row])] = &[
    (
        "1. lane-point spacing (m)",
        &[
            row("map centerline steps, vehicle lanes", "spacing_map", true),
            row("map centerline steps, bike lanes", "spacing_map_bike", true),
            row(
                "scene lane points |vector| (all the refiner sees)",
                "spacing_scene",
                true,
            ),
        ],
    ),
    (
        "2. lane segment length (m)",
        &[
            row("vehicle, outside intersections", "seg_len", true),
            row(
                "vehicle, intersection (connector pieces)",
                "seg_len_junction",
                true,
            ),
            row("bike", "seg_len_bike", true),
        ],
    ),
    (
        "3. lanes per road direction",
        &[
            row(
                "per vehicle segment, vehicle neighbours",
                "group_vehicle",
                true,
            ),
            row("per segment, neighbours of any type", "group_all", true),
            row(
                "at the agent (nearest same-dir. vehicle lane)",
                "group_at_agent",
                true,
            ),
        ],
    ),
    (
        "4. lane width (m)",
        &[
            row("vehicle, boundary to boundary", "width_bounds", true),
            row("bike, boundary to boundary", "width_bounds_bike", true),
            row(
                "vehicle, same-dir. neighbour centerline spacing",
                "width_neighbour",
                true,
            ),
        ],
    ),
    (
        "5. intersections (vehicle lanes)",
        &[
            row("intersections per scene", "junctions", true),
            row(
                "diameter, every intersection (m)",
                "junction_diameter",
                true,
            ),
            row("segments per intersection", "junction_segments", true),
            row(
                "centroid to the nearest other intersection (m)",
                "junction_spacing",
                true,
            ),
            row(
                "diameter, the one nearest the agent (m)",
                "nearest_junction_diameter",
                true,
            ),
            row(
                "agent's distance to it (m)",
                "nearest_junction_distance",
                true,
            ),
            row("connector length (m)", "connector_len", true),
            row("connector |total turning| (deg)", "connector_turn", true),
        ],
    ),
    (
        "6./7. scene lane points (150 m)",
        &[
            row("share of intersection points", "junction_share", true),
            row("lane points per scene", "points", true),
            row("lane segments per scene", "segments", true),
            row(
                "farthest lane point ahead of the agent (m)",
                "reach_ahead",
                true,
            ),
            row(
                "farthest lane point behind the agent (m)",
                "reach_behind",
                true,
            ),
        ],
    ),
    (
        "8. focal agent",
        &[
            row("speed at present, last 0.5 s (m/s)", "speed_present", true),
            row("mean speed, history (m/s)", "speed_hist", true),
            row("mean speed, future (m/s)", "speed_future", true),
            row("speed at the end, last 0.5 s (m/s)", "speed_end", true),
            row("per-step speed, history (m/s)", "step_speed_hist", true),
            row("per-step speed, future (m/s)", "step_speed_future", true),
            row(
                "longitudinal accel., 0.5 s windows (m/s^2)",
                "accel_long",
                true,
            ),
            row("  |longitudinal accel.| (m/s^2)", "accel_long_abs", true),
            row(
                "  max |longitudinal accel.| per scene",
                "max_abs_accel",
                true,
            ),
            row(
                "  (end speed - present speed) / 5.75 s",
                "net_future_accel",
                true,
            ),
            row("raw |p[t+1]-2p[t]+p[t-1]|/dt^2 (m/s^2)", "accel_raw", true),
            row(
                "  the same less its 1.1 s mean (m/s^2)",
                "accel_residual",
                true,
            ),
            row(
                "|heading change| over the future (deg)",
                "heading_change",
                true,
            ),
            row(
                "mean |curvature| of the future path (1/m)",
                "curvature",
                true,
            ),
            row("standing at present (share, < 0.5 m/s)", "standing", true),
            row("stands at some future step (share)", "stops_future", true),
            row(
                "|frame heading - motion dir.| now (deg)",
                "frame_vs_motion",
                true,
            ),
        ],
    ),
    (
        "9. agent vs lanes at the present",
        &[
            row("distance to nearest lane step (m)", "nearest_dist", true),
            row("  its |heading difference| (deg)", "nearest_dh", true),
            row(
                "distance to nearest step within 90 deg (m)",
                "nearest_same_dist",
                true,
            ),
            row("  its |heading difference| (deg)", "nearest_same_dh", true),
            row(
                "real: nearest vehicle-lane step (m)",
                "nearest_vehicle_dist",
                true,
            ),
            row(
                "  its |heading difference| (deg)",
                "nearest_vehicle_dh",
                true,
            ),
        ],
    ),
];

pub(crate) fn cell(v: &[f64], mean: bool) -> String {
    if v.is_empty() {
        return format!("{:>5} | {:>8} {:>8} {:>8} | {:>8}", 0, "-", "-", "-", "-");
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.iter().sum::<f64>() / s.len() as f64;
    let fmt = |x: f64| {
        if x.abs() >= 100.0 {
            format!("{x:8.1}")
        } else if x.abs() >= 0.1 || x == 0.0 {
            format!("{x:8.3}")
        } else {
            format!("{x:8.4}")
        }
    };
    format!(
        "{:>5} | {} {} {} | {}",
        s.len(),
        fmt(percentile(&s, 0.1)),
        fmt(percentile(&s, 0.5)),
        fmt(percentile(&s, 0.9)),
        if mean { fmt(m) } else { format!("{:>8}", "") }
    )
}

pub(crate) fn print_table(real: &Side, synth: &Side) {
    let empty = Vec::new();
    println!(
        "| {:<50} | {:>5} | {:>8} {:>8} {:>8} | {:>8} || {:>5} | {:>8} {:>8} {:>8} | {:>8} |",
        "statistic", "n", "p10", "p50", "p90", "mean", "n", "p10", "p50", "p90", "mean"
    );
    println!(
        "| {:<50} | {:^42} || {:^42} |",
        "", "real AV2", "synthetic av2"
    );
    for (title, rows) in ROWS {
        println!("| **{title}** |");
        for r in *rows {
            let a = real.values.get(r.key).unwrap_or(&empty);
            let b = synth.values.get(r.key).unwrap_or(&empty);
            println!(
                "| {:<50} | {} || {} |",
                r.label,
                cell(a, r.mean),
                cell(b, r.mean)
            );
        }
    }
}
