//! An Argoverse 2 map as the lanes backbone's lane graph, in a focal agent's frame.
//!
//! - Which segments: those a road user of the focal agent's type drives on - vehicle and bus
//!   lanes, bike lanes too for cyclists, none for pedestrians (who then get the kinematic
//!   hypotheses) - with a centerline point within `GRAPH_RADIUS` of the agent.
//! - Links: the map's successors and predecessors that are in the graph.
//! - Lane changes: the map's left / right neighbour when it runs the same way (mean headings
//!   within 45 degrees) and the mark between the two is dashed (`DASHED_*`, `DOUBLE_DASH_*`,
//!   `DASH_SOLID_*` seen from the dashed side).
//! - Turns: `turn_directions`. Stops: AV2 maps carry no traffic controls, so a segment that
//!   leads into an intersection may end at a stop.

use glam::DVec2;

use super::map::{Av2Map, LaneSegment, turn_directions};
use crate::data::common::{Turn, wrap_angle};
use crate::data::lane_graph::{GraphLane, LaneGraph};

/// Whether the lane points of `lane_type` go into the scene of a focal agent of `object_type`:
/// the lanes it drives on, and for pedestrians (who drive on none) the vehicle lanes.
pub(super) fn shown_to(object_type: &str, lane_type: &str) -> bool {
    drives_on(object_type, lane_type)
        || (object_type == "pedestrian" && matches!(lane_type, "VEHICLE" | "BUS"))
}

/// Whether a road user of `object_type` drives on lanes of `lane_type`.
fn drives_on(object_type: &str, lane_type: &str) -> bool {
    match (object_type, lane_type) {
        ("pedestrian", _) => false,
        (_, "VEHICLE" | "BUS") => true,
        ("cyclist", "BIKE") => true,
        _ => false,
    }
}

/// Whether the mark on the side of the lane it belongs to may be crossed from that lane.
fn crossable(mark: &str) -> bool {
    mark.starts_with("DASHED") || mark.starts_with("DOUBLE_DASH") || mark.starts_with("DASH_SOLID")
}

/// Mean heading of a centerline (the direction from its first to its last point).
fn heading(points: &[[f64; 2]]) -> f64 {
    let (a, b) = (points[0], points[points.len() - 1]);
    (b[1] - a[1]).atan2(b[0] - a[0])
}

/// The lane graph of `map` for a focal agent of `object_type`; `to_agent` maps a world point
/// into the agent frame.
pub fn lane_graph(
    map: &Av2Map,
    object_type: &str,
    to_agent: impl Fn([f64; 2]) -> [f64; 2],
) -> LaneGraph {
    let by_id = map.lane_indices();
    let turns = turn_directions(map);
    let usable = |l: &LaneSegment| drives_on(object_type, &l.lane_type);
    let ids = |list: &[i64]| -> Vec<usize> {
        list.iter()
            .filter_map(|id| by_id.get(id).copied())
            .filter(|&j| usable(&map.lanes[j]))
            .collect()
    };
    let neighbour = |lane: &LaneSegment, id: Option<i64>, mark: &str| -> Option<usize> {
        let j = by_id.get(&id?).copied()?;
        let other = &map.lanes[j];
        let same_way = wrap_angle(heading(&other.centerline) - heading(&lane.centerline)).abs()
            < 45f64.to_radians();
        (usable(other) && same_way && crossable(mark)).then_some(j)
    };
    let lanes: Vec<GraphLane> = map
        .lanes
        .iter()
        .zip(&turns)
        .map(|(l, &turn)| GraphLane {
            points: l
                .centerline
                .iter()
                .map(|&p| {
                    let q = to_agent(p);
                    DVec2::new(q[0], q[1])
                })
                .collect(),
            successors: ids(&l.successors),
            predecessors: ids(&l.predecessors),
            left: neighbour(l, l.left_neighbor, &l.left_mark),
            right: neighbour(l, l.right_neighbor, &l.right_mark),
            is_intersection: l.is_intersection,
            turn: match turn {
                1 => Turn::Left,
                2 => Turn::Right,
                _ => Turn::None,
            },
            stop_at_end: !l.is_intersection
                && l.successors
                    .iter()
                    .any(|id| by_id.get(id).is_some_and(|&j| map.lanes[j].is_intersection)),
        })
        .collect();
    let keep: Vec<bool> = map
        .lanes
        .iter()
        .zip(&lanes)
        .map(|(l, g)| usable(l) && LaneGraph::near(&g.points))
        .collect();
    LaneGraph::from_parts(lanes, &keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_and_lane_types() {
        assert!(crossable("DASHED_WHITE") && crossable("DOUBLE_DASH_YELLOW"));
        assert!(
            !crossable("SOLID_WHITE") && !crossable("NONE") && !crossable("DOUBLE_SOLID_YELLOW")
        );
        assert!(drives_on("vehicle", "BUS") && !drives_on("vehicle", "BIKE"));
        assert!(drives_on("cyclist", "BIKE") && drives_on("cyclist", "VEHICLE"));
        assert!(!drives_on("pedestrian", "VEHICLE"));
        assert!(shown_to("pedestrian", "VEHICLE") && !shown_to("vehicle", "BIKE"));
    }
}
