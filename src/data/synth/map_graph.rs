//! The lane graph of a synthetic map (`LaneGraph`, the form every backbone reads) as seen from
//! one agent: the map's lanes moved into that agent's frame, with the stop lines the map's
//! traffic controls (or its intersection entries) give.

use glam::DVec2;

use super::map::Map;
use crate::data::lane_graph::{GraphLane, LaneGraph};

/// The graph of a synthetic map seen from an agent at `position` with `heading` (map frame),
/// without the map's points more than `crop` metres ahead of the agent when given. Stop lines:
/// the ends of controlled approaches when the map marks its `controls`; otherwise, as on
/// Argoverse 2 maps, the end of every segment that leads into an intersection.
pub fn from_synth_map(
    map: &Map,
    position: DVec2,
    heading: f64,
    crop: Option<f64>,
    controls: bool,
) -> LaneGraph {
    let (s, c) = (libm::sin(-heading), libm::cos(-heading));
    let to_agent = |p: DVec2| {
        let d = p - position;
        DVec2::new(c * d.x - s * d.y, s * d.x + c * d.y)
    };
    let lanes: Vec<GraphLane> = map
        .lanes
        .iter()
        .map(|l| GraphLane {
            points: l
                .points
                .iter()
                .map(|&p| to_agent(p))
                .filter(|p| crop.is_none_or(|ahead| p.x <= ahead))
                .collect(),
            successors: l.successors.clone(),
            predecessors: l.predecessors.clone(),
            left: l.left,
            right: l.right,
            is_intersection: l.is_intersection,
            turn: l.turn,
            stop_at_end: !l.is_intersection
                && if controls {
                    l.traffic_control
                } else {
                    l.successors.iter().any(|&n| map.lanes[n].is_intersection)
                },
        })
        .collect();
    let keep: Vec<bool> = lanes
        .iter()
        .map(|l| l.points.len() >= 2 && LaneGraph::near(&l.points))
        .collect();
    LaneGraph::from_parts(lanes, &keep)
}
