//! Where the agent can drive on the lane graph: the lanes it may be on now (`start_lanes`), and
//! every route from there through successors, and through a lane change onto a neighbour where
//! the map allows one, long enough for the horizon (`routes`). Each route carries its prior
//! probability: the start lane's fit (distance, heading and the history against the lane and the
//! lanes before it), an even split over successors weighted by turn (straight on is likelier
//! than a turn), and a small share for lane changes.

use glam::DVec2;

use super::curve::Curve;
use crate::data::common::{Turn, wrap_angle};
use crate::data::lane_graph::{GraphLane, LaneGraph};

/// Lanes farther than this from the agent are not start lanes (metres).
const START_DISTANCE: f64 = 3.5;
/// Lanes whose heading differs more than this from the agent's are not start lanes (rad).
const START_HEADING: f64 = 1.0;
/// Start lanes kept, best first, and how much worse (in cost) than the best they may be.
const MAX_STARTS: usize = 4;
const START_COST_MARGIN: f64 = 3.0;
/// Routes kept per start lane, most likely first.
const MAX_ROUTES_PER_START: usize = 12;
/// Share of a start's probability that goes to changing into each neighbour.
const LANE_CHANGE_SHARE: f64 = 0.1;
/// Lane changes are proposed from this speed on (m/s).
const LANE_CHANGE_SPEED: f64 = 3.0;

/// A lane the agent may be on now.
#[derive(Debug, Clone)]
pub struct Start {
    pub lane: usize,
    /// Distance from the agent to the lane (m) and the start's cost (distance, heading
    /// difference, history fit).
    pub distance: f64,
    pub cost: f64,
}

/// One way through the lane graph.
#[derive(Debug, Clone)]
pub struct Route {
    pub curve: Curve,
    /// Station of the agent's projection on the curve.
    pub start: f64,
    /// The agent's signed offset from the curve there (left positive) and heading relative to it.
    pub offset: f64,
    pub heading_error: f64,
    /// +1 a change to the left neighbour, -1 to the right, 0 none.
    pub lane_change: i8,
    /// The first turn the route takes (at an intersection connector).
    pub turn: Turn,
    /// Station where the route first enters an intersection, after the start.
    pub intersection: Option<f64>,
    /// Station of the first place ahead where the route may have to stop.
    pub stop: Option<f64>,
    pub prior: f64,
    /// The start's cost (0 for the best start).
    pub start_cost: f64,
}

/// Nearest point of a polyline to `p`: (distance, heading there, metres before its start,
/// metres past its end).
fn nearest(points: &[DVec2], p: DVec2) -> (f64, f64, f64, f64) {
    let mut best = (f64::INFINITY, 0.0, 0.0, 0.0);
    let last = points.len() - 2;
    for (i, w) in points.windows(2).enumerate() {
        let ab = w[1] - w[0];
        let len2 = ab.length_squared().max(1e-12);
        let raw = (p - w[0]).dot(ab) / len2;
        let u = raw.clamp(0.0, 1.0);
        let d = p.distance(w[0] + ab * u);
        if d < best.0 {
            let len = len2.sqrt();
            let before = if i == 0 { (-raw * len).max(0.0) } else { 0.0 };
            let after = if i == last {
                ((raw - 1.0) * len).max(0.0)
            } else {
                0.0
            };
            best = (d, libm::atan2(ab.y, ab.x), before, after);
        }
    }
    best
}

/// Distance from `p` to the nearest of `lanes`' centerlines.
fn distance_to_lanes(graph: &LaneGraph, lanes: &[usize], p: DVec2) -> f64 {
    lanes
        .iter()
        .map(|&l| nearest(&graph.lanes[l].points, p).0)
        .fold(f64::INFINITY, f64::min)
}

/// The lane and the lanes up to two steps before it.
fn with_predecessors(graph: &LaneGraph, lane: usize) -> Vec<usize> {
    let mut out = vec![lane];
    for &p in &graph.lanes[lane].predecessors {
        out.push(p);
        out.extend(graph.lanes[p].predecessors.iter().copied());
    }
    out
}

/// The lanes the agent may be on, best first: near the agent, heading its way, and fitting the
/// last two seconds of `history` (agent frame, every other step of the valid ones).
pub fn start_lanes(graph: &LaneGraph, direction: f64, history: &[DVec2]) -> Vec<Start> {
    let mut starts: Vec<Start> = Vec::new();
    for (id, lane) in graph.lanes.iter().enumerate() {
        if lane.points.len() < 2 {
            continue;
        }
        let (distance, heading, before, after) = nearest(&lane.points, DVec2::ZERO);
        let error = wrap_angle(heading - direction);
        if distance > START_DISTANCE || error.abs() > START_HEADING {
            continue;
        }
        // Off either end onto a lane that continues: that lane is the start, not this one.
        if (before > 1.0 && !lane.predecessors.is_empty())
            || (after > 1.0 && !lane.successors.is_empty())
        {
            continue;
        }
        let context = with_predecessors(graph, id);
        let fit = if history.is_empty() {
            0.0
        } else {
            history
                .iter()
                .map(|&p| distance_to_lanes(graph, &context, p).min(4.0).powi(2))
                .sum::<f64>()
                / history.len() as f64
        };
        let cost = distance * distance / (2.0 * 1.2 * 1.2)
            + error * error / (2.0 * 0.25 * 0.25)
            + fit / (2.0 * 0.6 * 0.6)
            + (before + after) * 0.5;
        starts.push(Start {
            lane: id,
            distance,
            cost,
        });
    }
    starts.sort_by(|a, b| a.cost.total_cmp(&b.cost).then(a.lane.cmp(&b.lane)));
    if let Some(best) = starts.first().map(|s| s.cost) {
        starts.retain(|s| s.cost <= best + START_COST_MARGIN);
    }
    starts.truncate(MAX_STARTS);
    starts
}

fn length(points: &[DVec2]) -> f64 {
    points.windows(2).map(|w| w[0].distance(w[1])).sum()
}

fn turn_weight(turn: Turn) -> f64 {
    match turn {
        Turn::None => 1.0,
        Turn::Left | Turn::Right => 0.6,
    }
}

/// Lane sequences from `first` covering `need` metres beyond `covered`, with their probability.
fn sequences(graph: &LaneGraph, first: usize, covered: f64, need: f64) -> Vec<(Vec<usize>, f64)> {
    let mut out = Vec::new();
    let mut stack = vec![(vec![first], covered, 1.0)];
    while let Some((lanes, covered, prob)) = stack.pop() {
        let last = &graph.lanes[lanes[lanes.len() - 1]];
        let next: Vec<usize> = last
            .successors
            .iter()
            .copied()
            .filter(|s| !lanes.contains(s))
            .collect();
        if covered >= need || next.is_empty() || out.len() + stack.len() > 64 {
            out.push((lanes, prob));
            continue;
        }
        let total: f64 = next.iter().map(|&s| turn_weight(graph.lanes[s].turn)).sum();
        for &s in next.iter().rev() {
            let mut l = lanes.clone();
            l.push(s);
            let share = turn_weight(graph.lanes[s].turn) / total;
            stack.push((l, covered + length(&graph.lanes[s].points), prob * share));
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    out.truncate(MAX_ROUTES_PER_START);
    out
}

/// The curve of a lane sequence and the facts a route carries about it.
fn route_of(
    graph: &LaneGraph,
    lanes: &[usize],
    direction: f64,
    lane_change: i8,
    prior: f64,
    start_cost: f64,
) -> Option<Route> {
    let mut points: Vec<DVec2> = Vec::new();
    let mut ends = Vec::with_capacity(lanes.len());
    for &l in lanes {
        points.extend_from_slice(&graph.lanes[l].points);
        ends.push(length(&points));
    }
    let curve = Curve::new(&points)?;
    let first_len = ends[0];
    let raw = first_len - nearest_station_from_end(&graph.lanes[lanes[0]], DVec2::ZERO);
    let (start, offset) = curve.project(DVec2::ZERO, raw - 6.0, raw + 6.0);
    let heading_error = wrap_angle(direction - curve.heading(start));
    let lane_at = |i: usize| -> &GraphLane { &graph.lanes[lanes[i]] };
    let mut turn = Turn::None;
    let mut intersection = None;
    let mut stop = None;
    for i in 0..lanes.len() {
        let begin = if i == 0 { 0.0 } else { ends[i - 1] };
        if lane_at(i).is_intersection && intersection.is_none() && begin + 0.5 > start {
            intersection = Some(begin.max(start));
        }
        if turn == Turn::None && lane_at(i).turn != Turn::None && ends[i] > start {
            turn = lane_at(i).turn;
        }
        if stop.is_none() && lane_at(i).stop_at_end && ends[i] > start + 0.5 {
            stop = Some(ends[i]);
        }
    }
    Some(Route {
        curve,
        start,
        offset,
        heading_error,
        lane_change,
        turn,
        intersection,
        stop,
        prior,
        start_cost,
    })
}

/// Metres from the agent's projection onto `lane` to the lane's end.
fn nearest_station_from_end(lane: &GraphLane, p: DVec2) -> f64 {
    let mut best = (f64::INFINITY, 0.0);
    let mut along = 0.0;
    let total = length(&lane.points);
    for w in lane.points.windows(2) {
        let ab = w[1] - w[0];
        let len = ab.length();
        let u = ((p - w[0]).dot(ab) / (len * len).max(1e-12)).clamp(0.0, 1.0);
        let d = p.distance(w[0] + ab * u);
        if d < best.0 {
            best = (d, along + u * len);
        }
        along += len;
    }
    total - best.1
}

/// Every route from the start lanes covering `need` metres ahead, with priors summing to 1.
pub fn routes(
    graph: &LaneGraph,
    starts: &[Start],
    direction: f64,
    speed: f64,
    need: f64,
) -> Vec<Route> {
    let Some(best) = starts.first().map(|s| s.cost) else {
        return Vec::new();
    };
    let weights: Vec<f64> = starts.iter().map(|s| libm::exp(-(s.cost - best))).collect();
    let total: f64 = weights.iter().sum();
    let mut out = Vec::new();
    for (s, w) in starts.iter().zip(&weights) {
        let weight = w / total;
        let lane = &graph.lanes[s.lane];
        let mut options: Vec<(usize, i8)> = vec![(s.lane, 0)];
        if speed >= LANE_CHANGE_SPEED {
            options.extend(lane.left.map(|l| (l, 1)));
            options.extend(lane.right.map(|r| (r, -1)));
        }
        let changes = (options.len() - 1) as f64;
        for (first, change) in options {
            let share = if change == 0 {
                1.0 - LANE_CHANGE_SHARE * changes
            } else {
                LANE_CHANGE_SHARE
            };
            let ahead = nearest_station_from_end(&graph.lanes[first], DVec2::ZERO);
            for (lanes, prob) in sequences(graph, first, ahead, need) {
                let prior = weight * share * prob;
                out.extend(route_of(
                    graph,
                    &lanes,
                    direction,
                    change,
                    prior,
                    s.cost - best,
                ));
            }
        }
    }
    out
}
