//! The lane graph the map-aware backbone drives on: every lane segment near the agent as a
//! centerline in the agent frame, with the segments that follow it, precede it, and the
//! neighbours beside it that a vehicle may change into. Synthetic maps (`synth::from_synth_map`) and
//! Argoverse 2 maps (`crate::data::av2::lane_graph`) are both turned into this form, so the
//! backbone sees one kind of map whatever the source.

use glam::DVec2;

use super::common::Turn;

/// One lane segment, agent frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphLane {
    /// Centerline in driving order, at least two points.
    pub points: Vec<DVec2>,
    /// Indices into `LaneGraph::lanes`.
    pub successors: Vec<usize>,
    /// Indices into `LaneGraph::lanes` of the segments this one follows.
    pub predecessors: Vec<usize>,
    /// A same-direction neighbour a vehicle may change into, on the left.
    pub left: Option<usize>,
    /// The same on the right.
    pub right: Option<usize>,
    /// Whether the segment lies inside an intersection.
    pub is_intersection: bool,
    /// Which way the segment turns.
    pub turn: Turn,
    /// A vehicle may have to stop where this segment ends (a traffic control, or an
    /// intersection entry where the map does not say).
    pub stop_at_end: bool,
}

/// The lanes of one scene, agent frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LaneGraph {
    /// The segments; the links in each are indices into this list.
    pub lanes: Vec<GraphLane>,
}

/// Segments with no point within this distance of the agent are left out (metres); no
/// proposal travels farther within the longest horizon.
pub const GRAPH_RADIUS: f64 = 220.0;

impl LaneGraph {
    /// The graph of `lanes` (in any order, with indices into that slice) keeping the segments
    /// that `keep` accepts; links to dropped segments are dropped.
    pub fn from_parts(lanes: Vec<GraphLane>, keep: &[bool]) -> Self {
        let mut index = vec![usize::MAX; lanes.len()];
        let mut next = 0;
        for (i, &k) in keep.iter().enumerate() {
            if k {
                index[i] = next;
                next += 1;
            }
        }
        let remap = |ids: &[usize]| -> Vec<usize> {
            ids.iter()
                .filter_map(|&j| index.get(j).copied().filter(|&n| n != usize::MAX))
                .collect()
        };
        let one = |id: Option<usize>| {
            id.and_then(|j| index.get(j).copied())
                .filter(|&n| n != usize::MAX)
        };
        let kept = lanes
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(l, _)| GraphLane {
                points: l.points.clone(),
                successors: remap(&l.successors),
                predecessors: remap(&l.predecessors),
                left: one(l.left),
                right: one(l.right),
                is_intersection: l.is_intersection,
                turn: l.turn,
                stop_at_end: l.stop_at_end,
            })
            .collect();
        Self { lanes: kept }
    }

    /// Whether any point of `points` lies within `GRAPH_RADIUS` of the origin.
    pub fn near(points: &[DVec2]) -> bool {
        points
            .iter()
            .any(|p| p.length_squared() <= GRAPH_RADIUS * GRAPH_RADIUS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lane(points: &[(f64, f64)], successors: Vec<usize>) -> GraphLane {
        GraphLane {
            points: points.iter().map(|&(x, y)| DVec2::new(x, y)).collect(),
            successors,
            predecessors: Vec::new(),
            left: Some(2),
            right: None,
            is_intersection: false,
            turn: Turn::None,
            stop_at_end: false,
        }
    }

    #[test]
    fn dropped_segments_leave_no_dangling_links() {
        let lanes = vec![
            lane(&[(0.0, 0.0), (10.0, 0.0)], vec![1, 2]),
            lane(&[(10.0, 0.0), (20.0, 0.0)], vec![]),
            lane(&[(900.0, 0.0), (910.0, 0.0)], vec![]),
        ];
        let g = LaneGraph::from_parts(lanes, &[true, true, false]);
        assert_eq!(g.lanes.len(), 2);
        assert_eq!(g.lanes[0].successors, vec![1]);
        assert_eq!(g.lanes[0].left, None);
    }
}
