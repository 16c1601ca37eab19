//! One view of a map, real (read from the map JSON) or synthetic, and its lane structure:
//! same-direction groups, connectors, intersections.

use std::collections::{BTreeMap, HashMap};

use serde_json::Value;
use smartrefine::data::av2::Av2Scenario;
use smartrefine::data::synth::map::Map;

use crate::plane::*;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum LaneType {
    Vehicle,
    Bike,
    Bus,
    Other,
}

impl LaneType {
    pub(crate) fn of(name: &str) -> Self {
        match name {
            "VEHICLE" => Self::Vehicle,
            "BIKE" => Self::Bike,
            "BUS" => Self::Bus,
            _ => Self::Other,
        }
    }
}

pub(crate) struct Seg {
    pub(crate) lane_type: LaneType,
    pub(crate) is_intersection: bool,
    pub(crate) centerline: Vec<P>,
    /// Real maps only.
    pub(crate) boundaries: Option<(Vec<P>, Vec<P>)>,
    pub(crate) left: Option<usize>,
    pub(crate) right: Option<usize>,
    pub(crate) preds: Vec<usize>,
    pub(crate) succs: Vec<usize>,
}

impl Seg {
    pub(crate) fn chord(&self) -> P {
        sub(
            self.centerline[self.centerline.len() - 1],
            self.centerline[0],
        )
    }
}

pub(crate) struct MapView {
    pub(crate) segs: Vec<Seg>,
}

pub(crate) fn real_view(sc: &Av2Scenario) -> MapView {
    let text = std::fs::read_to_string(&sc.files.map).expect("map file");
    let json: Value = serde_json::from_str(&text).expect("map JSON");
    let mut neighbours: HashMap<i64, (Option<i64>, Option<i64>)> = HashMap::new();
    if let Some(lanes) = json["lane_segments"].as_object() {
        for lane in lanes.values() {
            let id = lane["id"].as_i64().expect("lane id");
            neighbours.insert(
                id,
                (
                    lane["left_neighbor_id"].as_i64(),
                    lane["right_neighbor_id"].as_i64(),
                ),
            );
        }
    }
    let index: HashMap<i64, usize> = sc
        .map
        .lanes
        .iter()
        .enumerate()
        .map(|(i, l)| (l.id, i))
        .collect();
    let look = |id: Option<i64>| id.and_then(|i| index.get(&i).copied());
    let segs = sc
        .map
        .lanes
        .iter()
        .map(|l| {
            let (left, right) = neighbours.get(&l.id).copied().unwrap_or((None, None));
            Seg {
                lane_type: LaneType::of(&l.lane_type),
                is_intersection: l.is_intersection,
                centerline: l.centerline.clone(),
                boundaries: Some((l.left_boundary.clone(), l.right_boundary.clone())),
                left: look(left),
                right: look(right),
                preds: l
                    .predecessors
                    .iter()
                    .filter_map(|&p| look(Some(p)))
                    .collect(),
                succs: l.successors.iter().filter_map(|&p| look(Some(p))).collect(),
            }
        })
        .collect();
    MapView { segs }
}

pub(crate) fn synth_view(map: &Map) -> MapView {
    let segs = map
        .lanes
        .iter()
        .map(|l| Seg {
            lane_type: LaneType::Vehicle,
            is_intersection: l.is_intersection,
            centerline: l.points.iter().map(|p| [p.x, p.y]).collect(),
            boundaries: None,
            left: l.left,
            right: l.right,
            preds: l.predecessors.clone(),
            succs: l.successors.clone(),
        })
        .collect();
    MapView { segs }
}

/// Segments with a centerline step starting within `RADIUS` of `agent`.
pub(crate) fn near(view: &MapView, agent: P) -> Vec<bool> {
    view.segs
        .iter()
        .map(|s| {
            s.centerline[..s.centerline.len() - 1]
                .iter()
                .any(|&p| dist(p, agent) <= RADIUS)
        })
        .collect()
}

/// Size of the same-direction neighbour group of segment `i` (left/right links both ways),
/// keeping only segments `keep` accepts.
pub(crate) fn group_size(view: &MapView, i: usize, keep: &dyn Fn(&Seg) -> bool) -> usize {
    let n = view.segs.len();
    let mut adj = vec![Vec::new(); n];
    for (a, s) in view.segs.iter().enumerate() {
        for b in [s.left, s.right].into_iter().flatten() {
            adj[a].push(b);
            adj[b].push(a);
        }
    }
    let dir = view.segs[i].chord();
    let mut seen = vec![false; n];
    seen[i] = true;
    let mut stack = vec![i];
    let mut count = 0;
    while let Some(a) = stack.pop() {
        count += 1;
        for &b in &adj[a] {
            let s = &view.segs[b];
            if !seen[b] && keep(s) && dot(s.chord(), dir) > 0.0 {
                seen[b] = true;
                stack.push(b);
            }
        }
    }
    count
}

/// Connectors: each intersection segment extended through single in-map intersection
/// predecessors and successors; distinct chains.
pub(crate) fn connectors(view: &MapView, members: &[usize]) -> Vec<Vec<usize>> {
    let single = |ids: &[usize]| match ids {
        [one] if view.segs[*one].is_intersection => Some(*one),
        _ => None,
    };
    let mut out: Vec<Vec<usize>> = Vec::new();
    for &i in members {
        let mut chain = vec![i];
        let mut at = i;
        while let Some(j) = single(&view.segs[at].preds) {
            if chain.contains(&j) {
                break;
            }
            chain.insert(0, j);
            at = j;
        }
        at = i;
        while let Some(j) = single(&view.segs[at].succs) {
            if chain.contains(&j) {
                break;
            }
            chain.push(j);
            at = j;
        }
        if !out.contains(&chain) {
            out.push(chain);
        }
    }
    out
}

pub(crate) fn chain_line(view: &MapView, chain: &[usize]) -> Vec<P> {
    let mut pts: Vec<P> = Vec::new();
    for &j in chain {
        let c = &view.segs[j].centerline;
        let skip = usize::from(pts.last().is_some_and(|&l| dist(l, c[0]) < 1e-6));
        pts.extend_from_slice(&c[skip..]);
    }
    pts
}

/// Intersections among the segments `members`: groups within `JOIN` of each other.
pub(crate) fn intersections(view: &MapView, members: &[usize]) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..members.len()).collect();
    pub(crate) fn find(parent: &mut [usize], i: usize) -> usize {
        let mut r = i;
        while parent[r] != r {
            r = parent[r];
        }
        parent[i] = r;
        r
    }
    for a in 0..members.len() {
        for b in a + 1..members.len() {
            let (ca, cb) = (
                &view.segs[members[a]].centerline,
                &view.segs[members[b]].centerline,
            );
            if polyline_polyline(ca, cb) < JOIN {
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                parent[ra] = rb;
            }
        }
    }
    let mut groups: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for a in 0..members.len() {
        let r = find(&mut parent, a);
        groups.entry(r).or_default().push(members[a]);
    }
    groups.into_values().collect()
}

pub(crate) fn diameter(points: &[P]) -> f64 {
    let mut best: f64 = 0.0;
    for (i, &a) in points.iter().enumerate() {
        for &b in &points[i + 1..] {
            best = best.max(dist(a, b));
        }
    }
    best
}
