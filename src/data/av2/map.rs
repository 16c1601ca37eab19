//! Reading an Argoverse 2 scenario map (`log_map_archive_<id>.json`): lane segments with their
//! centerlines, boundaries, intersection flags and connectivity, drivable-area outlines and
//! pedestrian crossings, in the world (city) frame; and the turn direction the engine derives for
//! each lane segment (the maps carry none).
//!
//! Centerlines: the `centerline` the map stores. A segment without one gets the midpoints of its
//! two boundaries, each resampled by arc length to the larger of their point counts (how the av2
//! API builds centerlines, which the stored ones match to within a centimetre).
//!
//! Turn direction (`turn_directions`): a segment outside an intersection goes straight (0). A
//! segment inside one is part of a connector: the segment, extended backwards through its
//! predecessors and forwards through its successors for as long as there is exactly one, it lies
//! in the map and in the intersection too. The connector's turning is the sum of the signed
//! heading changes between consecutive steps of its centerline (counter-clockwise positive), so a
//! U-turn counts as about +180 degrees, not as a wrapped angle. More than +45 degrees is a left
//! turn (1), less than -45 degrees a right turn (2), anything between straight (0). Every segment
//! of one connector gets the same label.

use std::collections::HashMap;
use std::path::Path;

use serde::Deserialize;

use super::error::Av2Error;

/// Connectors turning more than this (degrees) are turns.
pub const TURN_THRESHOLD_DEGREES: f64 = 45.0;

/// One lane segment, world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LaneSegment {
    /// The lane segment's id in the map.
    pub id: i64,
    /// VEHICLE, BIKE or BUS.
    pub lane_type: String,
    /// Whether the segment lies inside an intersection.
    pub is_intersection: bool,
    /// In driving order, at least two points.
    pub centerline: Vec<[f64; 2]>,
    /// The left lane boundary, world frame, metres.
    pub left_boundary: Vec<[f64; 2]>,
    /// The right lane boundary, world frame, metres.
    pub right_boundary: Vec<[f64; 2]>,
    /// Ids; some name segments outside this map.
    pub predecessors: Vec<i64>,
    /// Ids of the segments that follow this one; some name segments outside this map.
    pub successors: Vec<i64>,
    /// The segments beside it (either direction), and the painted marks between.
    pub left_neighbor: Option<i64>,
    /// Id of the segment on the right, if any.
    pub right_neighbor: Option<i64>,
    /// Painted mark type of the left boundary (`left_lane_mark_type`, e.g. NONE).
    pub left_mark: String,
    /// Painted mark type of the right boundary (`right_lane_mark_type`, e.g. NONE).
    pub right_mark: String,
}

/// A scenario's map, world frame; lane segments sorted by id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Av2Map {
    /// The lane segments, sorted by id.
    pub lanes: Vec<LaneSegment>,
    /// Closed outlines.
    pub drivable_areas: Vec<Vec<[f64; 2]>>,
    /// Polygons: edge 1 in order, then edge 2 backwards.
    pub crossings: Vec<Vec<[f64; 2]>>,
}

#[derive(Deserialize)]
struct MapFile {
    lane_segments: HashMap<String, LaneFile>,
    #[serde(default)]
    drivable_areas: HashMap<String, AreaFile>,
    #[serde(default)]
    pedestrian_crossings: HashMap<String, CrossingFile>,
}

#[derive(Deserialize)]
struct LaneFile {
    id: i64,
    #[serde(default)]
    lane_type: String,
    is_intersection: bool,
    #[serde(default)]
    centerline: Option<Vec<PointFile>>,
    left_lane_boundary: Vec<PointFile>,
    right_lane_boundary: Vec<PointFile>,
    #[serde(default)]
    predecessors: Vec<i64>,
    #[serde(default)]
    successors: Vec<i64>,
    #[serde(default)]
    left_neighbor_id: Option<i64>,
    #[serde(default)]
    right_neighbor_id: Option<i64>,
    #[serde(default)]
    left_lane_mark_type: String,
    #[serde(default)]
    right_lane_mark_type: String,
}

#[derive(Deserialize)]
struct AreaFile {
    area_boundary: Vec<PointFile>,
}

#[derive(Deserialize)]
struct CrossingFile {
    edge1: Vec<PointFile>,
    edge2: Vec<PointFile>,
}

/// A map point; the height `z` is not used.
#[derive(Deserialize, Clone, Copy)]
struct PointFile {
    x: f64,
    y: f64,
}

fn xy(points: &[PointFile]) -> Vec<[f64; 2]> {
    points.iter().map(|p| [p.x, p.y]).collect()
}

/// Reads the map at `path`.
pub fn read_map(path: &Path) -> Result<Av2Map, Av2Error> {
    let label = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Av2Error::Io {
        path: label.clone(),
        reason: e.to_string(),
    })?;
    let bad = |reason: String| Av2Error::Map {
        path: label.clone(),
        reason,
    };
    let file: MapFile = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let mut lanes = Vec::with_capacity(file.lane_segments.len());
    for (key, lane) in file.lane_segments {
        let left = xy(&lane.left_lane_boundary);
        let right = xy(&lane.right_lane_boundary);
        let centerline = match &lane.centerline {
            Some(c) if c.len() >= 2 => xy(c),
            _ => midline(&left, &right).ok_or_else(|| {
                bad(format!(
                    "lane segment {key} has no centerline and boundaries of fewer than 2 points"
                ))
            })?,
        };
        let all = centerline.iter().chain(&left).chain(&right);
        if all.flatten().any(|v| !v.is_finite()) {
            return Err(bad(format!("lane segment {key} has a non-finite point")));
        }
        lanes.push(LaneSegment {
            id: lane.id,
            lane_type: lane.lane_type,
            is_intersection: lane.is_intersection,
            centerline,
            left_boundary: left,
            right_boundary: right,
            predecessors: lane.predecessors,
            successors: lane.successors,
            left_neighbor: lane.left_neighbor_id,
            right_neighbor: lane.right_neighbor_id,
            left_mark: lane.left_lane_mark_type,
            right_mark: lane.right_lane_mark_type,
        });
    }
    lanes.sort_by_key(|l| l.id);
    if let Some(w) = lanes.windows(2).find(|w| w[0].id == w[1].id) {
        return Err(bad(format!("two lane segments have id {}", w[0].id)));
    }
    let mut drivable_areas: Vec<(String, Vec<[f64; 2]>)> = file
        .drivable_areas
        .into_iter()
        .map(|(key, a)| (key, xy(&a.area_boundary)))
        .collect();
    drivable_areas.sort_by(|a, b| a.0.cmp(&b.0));
    let mut crossings: Vec<(String, Vec<[f64; 2]>)> = file
        .pedestrian_crossings
        .into_iter()
        .map(|(key, c)| {
            let mut polygon = xy(&c.edge1);
            polygon.extend(xy(&c.edge2).iter().rev());
            (key, polygon)
        })
        .collect();
    crossings.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(Av2Map {
        lanes,
        drivable_areas: drivable_areas.into_iter().map(|a| a.1).collect(),
        crossings: crossings.into_iter().map(|c| c.1).collect(),
    })
}

/// Midpoints of the two boundaries resampled to the same number of points by arc length.
fn midline(left: &[[f64; 2]], right: &[[f64; 2]]) -> Option<Vec<[f64; 2]>> {
    if left.len() < 2 || right.len() < 2 {
        return None;
    }
    let n = left.len().max(right.len());
    let (l, r) = (resample(left, n), resample(right, n));
    Some(
        l.iter()
            .zip(&r)
            .map(|(a, b)| [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0])
            .collect(),
    )
}

/// `n` points evenly spaced by arc length along `line` (at least 2 points, n >= 2).
fn resample(line: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    let mut stations = vec![0.0];
    for w in line.windows(2) {
        let step = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        stations.push(stations[stations.len() - 1] + step);
    }
    let total = stations[stations.len() - 1];
    let mut segment = 0;
    (0..n)
        .map(|i| {
            let target = total * i as f64 / (n - 1) as f64;
            while segment + 2 < line.len() && stations[segment + 1] < target {
                segment += 1;
            }
            let span = stations[segment + 1] - stations[segment];
            let f = if span > 0.0 {
                ((target - stations[segment]) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (a, b) = (line[segment], line[segment + 1]);
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
        })
        .collect()
}

/// Signed heading changes summed along a polyline (radians, counter-clockwise positive);
/// zero-length steps are skipped.
pub fn total_turning(points: &[[f64; 2]]) -> f64 {
    let directions: Vec<f64> = points
        .windows(2)
        .filter(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) > 1e-6)
        .map(|w| (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]))
        .collect();
    directions
        .windows(2)
        .map(|d| crate::data::common::wrap_angle(d[1] - d[0]))
        .sum()
}

impl Av2Map {
    /// Each lane segment's index in `lanes`, by its id.
    pub fn lane_indices(&self) -> HashMap<i64, usize> {
        self.lanes
            .iter()
            .enumerate()
            .map(|(i, l)| (l.id, i))
            .collect()
    }
}

/// `lane_turn_direction` for every lane of `map` (0 none, 1 left, 2 right), by the rule in
/// this file's header.
pub fn turn_directions(map: &Av2Map) -> Vec<u8> {
    let by_id = map.lane_indices();
    // The single in-map intersection neighbour in one direction, if there is exactly one.
    let next = |ids: &[i64]| -> Option<usize> {
        match ids {
            [one] => by_id
                .get(one)
                .copied()
                .filter(|&j| map.lanes[j].is_intersection),
            _ => None,
        }
    };
    let threshold = TURN_THRESHOLD_DEGREES.to_radians();
    (0..map.lanes.len())
        .map(|i| {
            if !map.lanes[i].is_intersection {
                return 0;
            }
            let mut chain = vec![i];
            let mut at = i;
            while let Some(j) = next(&map.lanes[at].predecessors) {
                if chain.contains(&j) {
                    break;
                }
                chain.insert(0, j);
                at = j;
            }
            at = i;
            while let Some(j) = next(&map.lanes[at].successors) {
                if chain.contains(&j) {
                    break;
                }
                chain.push(j);
                at = j;
            }
            let points: Vec<[f64; 2]> = chain
                .iter()
                .flat_map(|&j| map.lanes[j].centerline.iter().copied())
                .collect();
            let turning = total_turning(&points);
            if turning > threshold {
                1
            } else if turning < -threshold {
                2
            } else {
                0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lane(
        id: i64,
        junction: bool,
        centerline: Vec<[f64; 2]>,
        pred: &[i64],
        succ: &[i64],
    ) -> LaneSegment {
        LaneSegment {
            id,
            lane_type: "VEHICLE".into(),
            is_intersection: junction,
            centerline,
            left_boundary: Vec::new(),
            right_boundary: Vec::new(),
            predecessors: pred.to_vec(),
            successors: succ.to_vec(),
            left_neighbor: None,
            right_neighbor: None,
            left_mark: "NONE".into(),
            right_mark: "NONE".into(),
        }
    }

    /// A quarter circle of radius 10 from `from` to `to` degrees, counter-clockwise when
    /// `to > from`.
    fn arc(from: f64, to: f64) -> Vec<[f64; 2]> {
        (0..=9)
            .map(|i| {
                let a = (from + (to - from) * i as f64 / 9.0).to_radians();
                [10.0 * a.cos(), 10.0 * a.sin()]
            })
            .collect()
    }

    #[test]
    fn connectors_are_labelled_by_their_total_turning() {
        let map = Av2Map {
            lanes: vec![
                // Approach (not in the intersection): always straight.
                lane(1, false, arc(-90.0, 0.0), &[], &[2, 4, 6]),
                // Left turn (counter-clockwise arc), split into two segments.
                lane(2, true, arc(-90.0, -45.0), &[1], &[3]),
                lane(3, true, arc(-45.0, 0.0), &[2], &[]),
                // Right turn.
                lane(4, true, arc(0.0, -90.0), &[1], &[]),
                // Straight through, a slight bend.
                lane(
                    6,
                    true,
                    vec![[0.0, 0.0], [10.0, 1.0], [20.0, 3.0]],
                    &[1],
                    &[],
                ),
                // A U-turn: 180 degrees counter-clockwise.
                lane(7, true, arc(-90.0, 90.0), &[], &[]),
            ],
            ..Av2Map::default()
        };
        assert_eq!(turn_directions(&map), vec![0, 1, 1, 2, 0, 1]);
        // Each half of the split left turn turns only 45 degrees on its own.
        assert!((total_turning(&arc(-90.0, -45.0)).to_degrees() - 40.0).abs() < 1.0);
    }

    #[test]
    fn midline_of_parallel_boundaries() {
        let left = vec![[0.0, 2.0], [10.0, 2.0]];
        let right = vec![[0.0, -2.0], [4.0, -2.0], [10.0, -2.0]];
        let mid = midline(&left, &right).unwrap();
        assert_eq!(mid, vec![[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]]);
    }
}
