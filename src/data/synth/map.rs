//! Procedural HD maps: straight and curved roads with one to three lanes per direction (one in
//! half of the roads), lanes 2.9-4.2 m wide, and four-way and T intersections of 4-8 m corner
//! radius whose approach lanes continue through connector lanes that turn left, go straight or
//! turn right. Lanes are cut into segments of 10-40 m (as map lane segments are) whose
//! centerlines carry points 1.8-2 m apart; consecutive segments share their joint point. The
//! sizes follow what the Argoverse 2 maps measure (README, "Synthetic scenes").
//!
//! Right-hand traffic. Lane index 0 of a direction is the one next to the road's centre line, so a
//! lane's left neighbour has the index below it. A connector's turn direction follows from its
//! geometry: the heading change from its start to its end is left (> 45 degrees), right
//! (< -45 degrees) or straight.

use glam::DVec2;

use super::geometry::{ReferenceLine, Stretch, angle_of, bezier, direction, resample};
use crate::data::common::Turn;
use crate::data::common::wrap_angle;
use crate::rng::StableRng;

/// What kind of place the map is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapKind {
    /// A straight road.
    StraightRoad,
    /// A curved road.
    CurvedRoad,
    /// A four-way intersection.
    FourWay,
    /// A T intersection.
    TJunction,
}

impl MapKind {
    /// The kind in words, for captions (e.g. "four-way intersection").
    pub fn name(self) -> &'static str {
        match self {
            Self::StraightRoad => "straight road",
            Self::CurvedRoad => "curved road",
            Self::FourWay => "four-way intersection",
            Self::TJunction => "T intersection",
        }
    }
}

/// One lane segment.
#[derive(Debug, Clone)]
pub struct Lane {
    /// Centerline in driving order; a successor starts at this lane's last point.
    pub points: Vec<DVec2>,
    /// The same centerline sampled densely (about 0.5 m), which vehicles follow.
    pub dense: Vec<DVec2>,
    /// Indices into `Map::lanes` of the segments that follow this one.
    pub successors: Vec<usize>,
    /// Indices into `Map::lanes` of the segments this one follows.
    pub predecessors: Vec<usize>,
    /// Neighbouring segment in the same direction, to the left.
    pub left: Option<usize>,
    /// Neighbouring segment in the same direction, to the right.
    pub right: Option<usize>,
    /// Whether the segment is a connector inside an intersection.
    pub is_intersection: bool,
    /// Which way the segment turns (straight outside intersections).
    pub turn: Turn,
    /// The segment ends a controlled approach or is a connector out of one.
    pub traffic_control: bool,
}

/// Where a lane goes after an intersection: the connector and the outgoing lane's segments.
#[derive(Debug, Clone)]
pub struct Exit {
    /// Which way the connector turns.
    pub turn: Turn,
    /// The connector segment through the intersection (index into `Map::lanes`).
    pub connector: usize,
    /// The outgoing lane's segments in driving order (indices into `Map::lanes`).
    pub outgoing: Vec<usize>,
}

/// A whole lane a vehicle can start on: its segments in driving order, its neighbours (indices
/// into `Map::chains`) and, at an intersection approach, the stop line and the exits.
#[derive(Debug, Clone)]
pub struct Chain {
    /// The lane's segments in driving order (indices into `Map::lanes`).
    pub segments: Vec<usize>,
    /// The neighbouring whole lane in the same direction on the left.
    pub left: Option<usize>,
    /// The neighbouring whole lane in the same direction on the right.
    pub right: Option<usize>,
    /// The lane ends at an intersection (and continues through `exits`).
    pub approach: bool,
    /// The approach ends at a traffic control (stop sign or signal).
    pub controlled: bool,
    /// Where the lane can go through the intersection (empty unless `approach`).
    pub exits: Vec<Exit>,
}

/// A procedural map, map frame (metres).
#[derive(Debug, Clone)]
pub struct Map {
    /// What kind of place the map is.
    pub kind: MapKind,
    /// Every lane segment; the links in `Lane`, `Exit` and `Chain` index this list.
    pub lanes: Vec<Lane>,
    /// Every whole lane: on a road both directions, at an intersection the approaches and the
    /// outgoing lanes.
    pub chains: Vec<Chain>,
    /// The speed limit drivers aim for (m/s).
    pub speed_limit: f64,
}

/// The dense centerlines of a chain's segments concatenated into one polyline.
pub fn chain_points(lanes: &[Lane], segments: &[usize]) -> Vec<DVec2> {
    let mut out: Vec<DVec2> = Vec::new();
    for &id in segments {
        let pts = &lanes[id].dense;
        let skip = usize::from(!out.is_empty());
        out.extend_from_slice(&pts[skip..]);
    }
    out
}

struct Builder<'r> {
    rng: &'r mut StableRng,
    lanes: Vec<Lane>,
    chains: Vec<Chain>,
    spacing: f64,
    width: f64,
}

impl Builder<'_> {
    /// A lane along the dense polyline `dense`, its points resampled at the map's spacing.
    fn lane(&mut self, dense: Vec<DVec2>) -> usize {
        self.lanes.push(Lane {
            points: resample(&dense, self.spacing),
            dense,
            successors: Vec::new(),
            predecessors: Vec::new(),
            left: None,
            right: None,
            is_intersection: false,
            turn: Turn::None,
            traffic_control: false,
        });
        self.lanes.len() - 1
    }

    fn link(&mut self, from: usize, to: usize) {
        self.lanes[from].successors.push(to);
        self.lanes[to].predecessors.push(from);
    }

    /// Indices of the reference line's dense points where segments break, every 15-30 m.
    fn breaks(&mut self, line: &ReferenceLine) -> Vec<usize> {
        let last = line.points.len() - 1;
        let mut out = vec![0];
        let mut at = 0usize;
        loop {
            let step = (self.rng.uniform(10.0, 40.0) / super::geometry::DENSE_STEP) as usize;
            if at + step + step / 2 >= last {
                out.push(last);
                return out;
            }
            at += step;
            out.push(at);
        }
    }

    /// One direction of a road: `count` lanes offset from `line` (to its right when `forward`,
    /// driving along it; to its left, driving against it). Returns the chains' indices, lane 0
    /// first.
    fn direction(
        &mut self,
        line: &ReferenceLine,
        breaks: &[usize],
        count: usize,
        forward: bool,
    ) -> Vec<usize> {
        let mut chain_ids = Vec::with_capacity(count);
        for i in 0..count {
            let offset = (i as f64 + 0.5) * self.width;
            let mut dense = line.offset(if forward { -offset } else { offset });
            let mut cuts = breaks.to_vec();
            if !forward {
                dense.reverse();
                let last = dense.len() - 1;
                cuts = cuts.iter().rev().map(|&b| last - b).collect();
            }
            let mut segments = Vec::with_capacity(cuts.len() - 1);
            for w in cuts.windows(2) {
                let id = self.lane(dense[w[0]..=w[1]].to_vec());
                if let Some(&prev) = segments.last() {
                    self.link(prev, id);
                }
                segments.push(id);
            }
            self.chains.push(Chain {
                segments,
                left: None,
                right: None,
                approach: false,
                controlled: false,
                exits: Vec::new(),
            });
            chain_ids.push(self.chains.len() - 1);
        }
        // Neighbours: lane i's left is lane i - 1 (towards the centre line).
        for i in 1..count {
            let (l, r) = (chain_ids[i - 1], chain_ids[i]);
            self.chains[r].left = Some(l);
            self.chains[l].right = Some(r);
            let pairs: Vec<(usize, usize)> = self.chains[l]
                .segments
                .iter()
                .copied()
                .zip(self.chains[r].segments.iter().copied())
                .collect();
            for (a, b) in pairs {
                self.lanes[b].left = Some(a);
                self.lanes[a].right = Some(b);
            }
        }
        chain_ids
    }

    /// A curvature profile of `length` metres: straight, or arcs of radius 60-400 m left and right
    /// joined by transitions, starting with `straight_start` metres of straight line.
    fn profile(&mut self, length: f64, curved: bool, straight_start: f64) -> Vec<Stretch> {
        let mut out = vec![Stretch {
            length: straight_start,
            curvature: 0.0,
        }];
        let mut total = straight_start;
        while total < length {
            let piece = self.rng.uniform(40.0, 110.0).min(length - total).max(1.0);
            let curvature = if curved && self.rng.chance(0.75) {
                let radius = self.rng.uniform(60.0, 400.0);
                if self.rng.chance(0.5) {
                    1.0 / radius
                } else {
                    -1.0 / radius
                }
            } else {
                0.0
            };
            out.push(Stretch {
                length: piece,
                curvature,
            });
            total += piece;
        }
        out
    }
}

/// Lanes in one direction of a road: mostly one, as on the Argoverse 2 maps.
fn lane_count(rng: &mut StableRng) -> usize {
    rng.weighted(&[(1, 0.5), (2, 0.35), (3, 0.15)])
}

/// Draws a map of the given kind.
pub fn build(kind: MapKind, rng: &mut StableRng) -> Map {
    let mut b = Builder {
        spacing: rng.uniform(1.8, 2.0),
        width: rng.uniform(2.9, 4.2),
        lanes: Vec::new(),
        chains: Vec::new(),
        rng,
    };
    let speed_limit = match kind {
        MapKind::StraightRoad => b.rng.uniform(11.0, 25.0),
        MapKind::CurvedRoad => b.rng.uniform(10.0, 20.0),
        MapKind::FourWay | MapKind::TJunction => b.rng.uniform(6.0, 14.0),
    };
    match kind {
        MapKind::StraightRoad | MapKind::CurvedRoad => {
            let curved = kind == MapKind::CurvedRoad;
            let profile = b.profile(480.0, curved, if curved { 20.0 } else { 480.0 });
            let line = ReferenceLine::integrate(DVec2::ZERO, 0.0, &profile);
            let breaks = b.breaks(&line);
            let (forward, backward) = (lane_count(b.rng), lane_count(b.rng));
            b.direction(&line, &breaks, forward, true);
            b.direction(&line, &breaks, backward, false);
        }
        MapKind::FourWay | MapKind::TJunction => intersection(&mut b, kind),
    }
    Map {
        kind,
        speed_limit,
        lanes: b.lanes,
        chains: b.chains,
    }
}

/// One arm of an intersection: its outward angle and its incoming and outgoing chains.
struct Arm {
    angle: f64,
    incoming: Vec<usize>,
    outgoing: Vec<usize>,
}

fn intersection(b: &mut Builder, kind: MapKind) {
    let quarter = std::f64::consts::FRAC_PI_2;
    let missing = if kind == MapKind::TJunction {
        Some(b.rng.below(4))
    } else {
        None
    };
    // Roads A (arms 0, 2) and B (arms 1, 3), each with its own lane count per direction.
    let lanes_of_road = [lane_count(b.rng), lane_count(b.rng)];
    let angles: Vec<f64> = (0..4)
        .map(|a| a as f64 * quarter + b.rng.uniform(-0.2, 0.2))
        .collect();
    let min_gap = (0..4)
        .map(|a| wrap_angle(angles[(a + 1) % 4] - angles[a]).abs())
        .fold(f64::INFINITY, f64::min);
    let corner = b.rng.uniform(4.0, 8.0);
    let controlled_approach: [bool; 2] = match b.rng.weighted(&[(0, 0.45), (1, 0.35), (2, 0.2)]) {
        0 => [true, true],
        1 => [false, true],
        _ => [false, false],
    };
    let mut arms = Vec::new();
    for (a, &angle) in angles.iter().enumerate() {
        if Some(a) == missing {
            continue;
        }
        let road = a % 2;
        let cross = lanes_of_road[1 - road] as f64 * b.width;
        let radius = cross / libm::sin(min_gap) + corner;
        let start = direction(angle) * radius;
        let (curved, straight) = (b.rng.chance(0.4), b.rng.uniform(30.0, 60.0));
        let profile = b.profile(230.0, curved, straight);
        let line = ReferenceLine::integrate(start, angle, &profile);
        let breaks = b.breaks(&line);
        let count = lanes_of_road[road];
        let outgoing = b.direction(&line, &breaks, count, true);
        let incoming = b.direction(&line, &breaks, count, false);
        // In a T, the stem is the minor road whatever its index.
        let minor = match missing {
            Some(m) => a == (m + 2) % 4,
            None => road == 1,
        };
        let controlled = controlled_approach[usize::from(minor)];
        for &c in &incoming {
            b.chains[c].approach = true;
            b.chains[c].controlled = controlled;
        }
        arms.push(Arm {
            angle,
            incoming,
            outgoing,
        });
    }
    for from in 0..arms.len() {
        let turns: Vec<(usize, Turn)> = (0..arms.len())
            .filter(|&to| to != from)
            .map(|to| (to, turn_between(&arms[from], &arms[to])))
            .collect();
        let has_straight = turns.iter().any(|&(_, t)| t == Turn::None);
        for (to, turn) in turns {
            connect(b, &arms[from], &arms[to], turn, has_straight);
        }
    }
}

/// The turn from approaching along `from` to leaving along `to`, by the heading change.
fn turn_between(from: &Arm, to: &Arm) -> Turn {
    let change = wrap_angle(to.angle - (from.angle + std::f64::consts::PI));
    if change > std::f64::consts::FRAC_PI_4 {
        Turn::Left
    } else if change < -std::f64::consts::FRAC_PI_4 {
        Turn::Right
    } else {
        Turn::None
    }
}

/// Connector lanes from the approach lanes of `from` to the outgoing lanes of `to`. Every lane
/// goes straight; the innermost lane also turns left and the outermost right. An arm without a
/// straight exit (the stem of a T) splits its lanes: the inner half turns left, the outer half
/// right (a single lane does both).
fn connect(b: &mut Builder, from: &Arm, to: &Arm, turn: Turn, has_straight: bool) {
    let (n_in, n_out) = (from.incoming.len(), to.outgoing.len());
    let lanes: Vec<usize> = match (turn, has_straight) {
        (Turn::None, _) => (0..n_in).collect(),
        (Turn::Left, true) => vec![0],
        (Turn::Right, true) => vec![n_in - 1],
        (Turn::Left, false) => (0..n_in.div_ceil(2)).collect(),
        (Turn::Right, false) => (n_in / 2..n_in).collect(),
    };
    for i in lanes {
        // Inner lanes to inner lanes, outer to outer.
        let j = match turn {
            Turn::Right => (n_out + i).saturating_sub(n_in).min(n_out - 1),
            _ => i.min(n_out - 1),
        };
        let chain_in = from.incoming[i];
        let chain_out = to.outgoing[j];
        let Some(&last) = b.chains[chain_in].segments.last() else {
            continue;
        };
        let first = b.chains[chain_out].segments[0];
        let in_pts = &b.lanes[last].points;
        let p0 = in_pts[in_pts.len() - 1];
        let t0 = (p0 - in_pts[in_pts.len() - 2]).normalize();
        let out_pts = &b.lanes[first].points;
        let p3 = out_pts[0];
        let t3 = (out_pts[1] - p3).normalize();
        // Handles of a circular arc's Bezier approximation for the heading change.
        let delta = wrap_angle(angle_of(t3) - angle_of(t0)).abs();
        let chord = p0.distance(p3);
        let handle = if delta < 1e-3 {
            chord / 3.0
        } else {
            chord * (2.0 / 3.0) * libm::tan(delta / 4.0) / libm::sin(delta / 2.0)
        };
        let controlled = b.chains[chain_in].controlled;
        let id = b.lane(bezier(p0, t0, p3, t3, handle));
        b.lanes[id].is_intersection = true;
        b.lanes[id].turn = turn;
        b.lanes[id].traffic_control = controlled;
        b.lanes[last].traffic_control = controlled;
        b.link(last, id);
        b.link(id, first);
        let outgoing = b.chains[chain_out].segments.clone();
        b.chains[chain_in].exits.push(Exit {
            turn,
            connector: id,
            outgoing,
        });
    }
}
