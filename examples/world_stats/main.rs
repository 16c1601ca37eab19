//! Real Argoverse 2 scenarios against the synthetic av2 world, statistic by statistic:
//! `cargo run --release --example world_stats -- [--av2 DIR ...] [--synth-scenes N --seed S]`
//! (defaults: `--av2 tests/data/av2`, 500 synthetic scenes of seed 3). `--av2` takes scenario
//! folders or dataset roots (every sub-folder holding a scenario).
//!
//! Prints one table, real vs synthetic, with n, the 10th / 50th / 90th percentiles (linear
//! between order statistics) and the mean of every statistic, then the raw per-scenario values of
//! the real scenarios (with two of them, their percentiles say little). What is measured:
//!
//! - Maps (lane segments that have a centerline point within 150 m of the agent at the present,
//!   the rule the scene batch uses for lane points). Real maps are read with `av2::load`, plus
//!   the JSON's `left_neighbor_id` / `right_neighbor_id`, which the library does not keep.
//!   Synthetic maps come from `synth::scene_map`, with the agent placed on them by the scene's
//!   `map_pose` (a quarter of the synthetic scenes' lane points end 30-150 m ahead, as real map
//!   archives do; the map statistics use the whole map).
//!   * point spacing along centerlines, lane segment length, by lane type;
//!   * lanes per road direction: for each non-intersection segment, the size of its group of
//!     same-direction neighbours (left/right links, both ways, same direction = chords pointing
//!     the same way); vehicle-only and all types for real; at the agent: the group of the nearest
//!     same-direction non-intersection vehicle segment;
//!   * lane width: real from the boundaries (left + right distance of each centerline point,
//!     median per segment); both from the spacing of same-direction neighbour centerlines
//!     (median distance of a segment's points to its right neighbour's centerline);
//!   * intersections: intersection segments joined when their centerlines come within `JOIN`
//!     (5 m: cross, touch, share an end, run side by side); per intersection its diameter
//!     (largest distance between two of its centerline points), segment count and distance
//!     (centroid to centroid) to the nearest other intersection; the one nearest the agent and
//!     the agent's distance to it; connectors (a segment extended through single intersection
//!     predecessors / successors, as `av2::turn_directions` does) with their length and
//!     absolute total turning.
//! - Scene lane points (what the refiner sees: `FocalScene::lanes`, `SynthScene::lanes`, the same
//!   points the scene batches hold): points and segments per scene, point spacing `|vector|`,
//!   share of intersection points, share of lane points by lane type (real), and how far the
//!   lane points reach ahead of and behind the agent (real map archives are cropped).
//! - The focal agent (history 50 steps + future 60 steps at 10 Hz, agent frame; real: the focal
//!   track from `load`, missing steps left out): speeds (0.5 s displacements), longitudinal
//!   acceleration (change of the 0.5 s velocity over 0.5 s, along it), raw per-step
//!   acceleration `|p[t+1] - 2 p[t] + p[t-1]| / dt^2` and that less its mean over the 11 steps
//!   around it (what smooth motion does not explain: measurement noise shows there), heading
//!   change over the future (motion direction over the last 0.5 s against that over the 0.5 s
//!   before the present) and path curvature (that change over the future path length), standing
//!   agents, and the angle between the frame's heading and the motion direction at the present.
//!   Synthetic: `SynthScene` history and future (every step valid).
//! - At the present: distance from the agent to the nearest lane-point step (point to point +
//!   vector) and the heading difference to it; the same for the nearest step pointing within
//!   90 degrees of the agent's heading; real also for vehicle lanes only (from the map).

mod map_stats;
mod map_view;
mod plane;
mod scene_stats;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::Parser;
use rayon::prelude::*;
use smartrefine::data::av2::{self};
use smartrefine::data::synth::map::MapKind;
use smartrefine::data::synth::{SynthConfig, generate_scenes, scene_map};

use crate::{map_stats::*, map_view::*, plane::*, scene_stats::*, table::*};

/// Real Argoverse 2 scenarios against the synthetic av2 world, statistic by statistic.
#[derive(Parser)]
struct Args {
    /// Scenario folders or dataset roots (every sub-folder holding a scenario).
    #[arg(long, num_args = 1.., default_value = "tests/data/av2")]
    av2: Vec<PathBuf>,
    /// Synthetic scenes to compare with.
    #[arg(long = "synth-scenes", default_value_t = 500)]
    scenes: usize,
    /// Seed of the synthetic scenes.
    #[arg(long, default_value_t = 3)]
    seed: u64,
}

fn main() {
    let args = Args::parse();
    let dirs: Vec<PathBuf> = args
        .av2
        .iter()
        .flat_map(|d| av2::scenario_dirs(Path::new(d)).expect("AV2 folder"))
        .collect();

    // Real scenarios.
    let mut real = Side::default();
    let mut raw: Vec<(String, Vec<(&'static str, f64)>)> = Vec::new();
    let mut type_points = [0usize; 4];
    let mut type_segments = [0usize; 4];
    for dir in &dirs {
        let sc = match av2::load(dir) {
            Ok(sc) => sc,
            Err(e) => {
                eprintln!("skipped {}: {e}", dir.display());
                continue;
            }
        };
        let view = real_view(&sc);
        let agent = sc.scene.identity.world_offset;
        let heading = f64::from(sc.scene.heading);
        let ms = map_stats(&view, agent, heading);
        let ss = scene_stats(&sc.scene.lanes, [0.0, 0.0], heading);
        let mut track: Vec<Option<P>> = sc
            .scene
            .history
            .iter()
            .zip(&sc.scene.history_valid)
            .map(|(&p, &v)| v.then_some(p))
            .collect();
        match &sc.scene.future {
            Some(f) => track.extend(
                f.iter()
                    .zip(&sc.scene.future_valid)
                    .map(|(&p, &v)| v.then_some(p)),
            ),
            None => track.extend(std::iter::repeat_n(None, av2::FUTURE_STEPS)),
        }
        let ag = agent_stats(&track, av2::PRESENT);
        collect(&mut real, &ms, &ss, &ag, sc.scene.lane_segments);
        real.opt("nearest_vehicle_dist", ms.nearest_vehicle.map(|n| n.0));
        real.opt("nearest_vehicle_dh", ms.nearest_vehicle.map(|n| n.1));
        for t in 0..4 {
            type_points[t] += ms.points_by_type[t];
            type_segments[t] += ms.segments_by_type[t];
        }
        // The scene holds only the lane types its focal agent drives on (the map, every type).
        let o = |v: Option<f64>| v.unwrap_or(f64::NAN);
        let total_points = sc.scene.lanes.len() as f64;
        raw.push((
            format!(
                "{} ({}, {}, track {}, at world ({:.2}, {:.2}) heading {:.4} rad)",
                sc.scene.identity.scenario_id,
                sc.scene.identity.city,
                sc.scene.object_type,
                sc.scene.identity.track_id,
                agent[0],
                agent[1],
                heading
            ),
            vec![
                ("speed at present (m/s)", o(ag.speed_present)),
                ("mean speed history (m/s)", o(ag.speed_hist)),
                ("mean speed future (m/s)", o(ag.speed_future)),
                ("speed at the end (m/s)", o(ag.speed_end)),
                ("max |long. accel.| (m/s^2)", o(ag.max_abs_accel)),
                (
                    "(end - present speed)/5.75 s (m/s^2)",
                    o(ag.net_future_accel),
                ),
                (
                    "median raw |d2p|/dt^2 (m/s^2)",
                    median(ag.accel_raw.clone()),
                ),
                (
                    "  less its 1.1 s mean (m/s^2)",
                    median(ag.accel_residual.clone()),
                ),
                ("|heading change| future (deg)", o(ag.heading_change)),
                ("mean |curvature| future (1/m)", o(ag.curvature)),
                ("|frame heading - motion| now (deg)", o(ag.frame_vs_motion)),
                (
                    "valid history steps",
                    sc.scene.history_valid.iter().filter(|&&v| v).count() as f64,
                ),
                (
                    "valid future steps",
                    sc.scene.future_valid.iter().filter(|&&v| v).count() as f64,
                ),
                ("dist. nearest lane step (m)", ss.nearest.0),
                ("  |heading diff| (deg)", ss.nearest.1),
                (
                    "dist. nearest vehicle step (m)",
                    o(ms.nearest_vehicle.map(|n| n.0)),
                ),
                ("  |heading diff| (deg)", o(ms.nearest_vehicle.map(|n| n.1))),
                ("lanes in agent's direction", o(ms.group_at_agent)),
                (
                    "nearest intersection diameter (m)",
                    o(ms.nearest_junction.map(|j| j.1)),
                ),
                (
                    "agent's distance to it (m)",
                    o(ms.nearest_junction.map(|j| j.0)),
                ),
                ("intersections (vehicle)", ms.junction_count as f64),
                ("lane points", total_points),
                ("lane segments", sc.scene.lane_segments as f64),
                ("farthest lane point ahead (m)", ss.reach_ahead),
                ("farthest lane point behind (m)", ss.reach_behind),
                ("share intersection points (all)", ss.junction_share),
                (
                    "share intersection points (vehicle)",
                    ms.vehicle_junction_points as f64 / ms.vehicle_points.max(1) as f64,
                ),
                (
                    "share bike points",
                    ms.points_by_type[1] as f64 / total_points,
                ),
                (
                    "median vehicle lane width, bounds (m)",
                    median(ms.width_bounds.clone()),
                ),
            ],
        ));
        raw.last_mut().unwrap().0.push_str(&format!(
            "; points vehicle/bike/bus/other {}/{}/{}/{}",
            ms.points_by_type[0], ms.points_by_type[1], ms.points_by_type[2], ms.points_by_type[3]
        ));
    }

    // Synthetic scenes.
    let config = SynthConfig::AV2;
    let scenes = generate_scenes(config, args.scenes, args.seed);
    let per_scene: Vec<(MapStats, SceneStats, AgentStats, usize, MapKind)> = scenes
        .par_iter()
        .enumerate()
        .map(|(i, scene)| {
            let map = scene_map(args.seed, i as u64);
            let (agent, heading) = scene.map_pose;
            let view = synth_view(&map);
            let ms = map_stats(&view, agent, heading);
            let segments = ms.segments;
            let ss = scene_stats(&scene.lanes, scene.origin, scene.heading);
            let track: Vec<Option<P>> = scene
                .history
                .iter()
                .chain(&scene.future)
                .map(|&p| Some(p))
                .collect();
            let ag = agent_stats(&track, scene.history.len() - 1);
            (ms, ss, ag, segments, scene.kind)
        })
        .collect();
    let mut synth = Side::default();
    let mut kinds: BTreeMap<&str, usize> = BTreeMap::new();
    for (ms, ss, ag, segments, kind) in &per_scene {
        collect(&mut synth, ms, ss, ag, *segments);
        *kinds.entry(kind.name()).or_default() += 1;
    }

    println!(
        "world_stats: real AV2 {} scenario(s) from {} vs synthetic av2, {} scenes of seed {} \
",
        raw.len(),
        args.av2
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" "),
        scenes.len(),
        args.seed
    );
    println!(
        "synthetic map kinds: {}",
        kinds
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let total_points: usize = type_points.iter().sum();
    let total_segments: usize = type_segments.iter().sum();
    println!(
        "real lane types (scenes pooled): lane points VEHICLE {:.3} BIKE {:.3} BUS {:.3} other {:.3} \
         of {total_points}; segments VEHICLE {:.3} BIKE {:.3} BUS {:.3} other {:.3} of \
         {total_segments} (synthetic: vehicle lanes only)",
        type_points[0] as f64 / total_points.max(1) as f64,
        type_points[1] as f64 / total_points.max(1) as f64,
        type_points[2] as f64 / total_points.max(1) as f64,
        type_points[3] as f64 / total_points.max(1) as f64,
        type_segments[0] as f64 / total_segments.max(1) as f64,
        type_segments[1] as f64 / total_segments.max(1) as f64,
        type_segments[2] as f64 / total_segments.max(1) as f64,
        type_segments[3] as f64 / total_segments.max(1) as f64,
    );
    println!(
        "Maps: segments with a centerline point within {RADIUS} m of the agent; agent \
         statistics per scene unless 'per-step'. Real percentiles rest on {} scenario(s).\n",
        raw.len()
    );
    print_table(&real, &synth);

    println!("\nReal scenarios, raw values:");
    for (name, values) in &raw {
        println!("- {name}");
        for (k, v) in values {
            if v.is_nan() {
                continue;
            }
            println!("    {k:<42} {v:10.4}");
        }
    }
}
