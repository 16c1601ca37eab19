//! The map statistics around the agent (`MapStats`).

use smartrefine::data::av2::{self};
use smartrefine::data::synth::wrap_angle;

use crate::{map_view::*, plane::*};

/// Map statistics of one scene (agent position and heading in the map's frame).
#[derive(Default)]
pub(crate) struct MapStats {
    pub(crate) spacing: Vec<f64>,
    pub(crate) spacing_bike: Vec<f64>,
    pub(crate) seg_len: Vec<f64>,
    pub(crate) seg_len_bike: Vec<f64>,
    pub(crate) seg_len_junction: Vec<f64>,
    pub(crate) segments: usize,
    pub(crate) segments_by_type: [usize; 4],
    pub(crate) group_vehicle: Vec<f64>,
    pub(crate) group_all: Vec<f64>,
    pub(crate) group_at_agent: Option<f64>,
    pub(crate) width_bounds: Vec<f64>,
    pub(crate) width_bounds_bike: Vec<f64>,
    pub(crate) width_neighbour: Vec<f64>,
    pub(crate) junction_diameter: Vec<f64>,
    pub(crate) junction_segments: Vec<f64>,
    /// Centroid of each intersection to the nearest other one's (m).
    pub(crate) junction_spacing: Vec<f64>,
    pub(crate) junction_count: usize,
    pub(crate) nearest_junction: Option<(f64, f64)>,
    pub(crate) connector_len: Vec<f64>,
    pub(crate) connector_turn: Vec<f64>,
    /// Real maps: vehicle-lane points of the scene (scene rule), intersection ones, and the
    /// nearest vehicle step (distance, |heading difference| deg).
    pub(crate) vehicle_points: usize,
    pub(crate) vehicle_junction_points: usize,
    pub(crate) nearest_vehicle: Option<(f64, f64)>,
    pub(crate) points_by_type: [usize; 4],
}

pub(crate) fn type_index(t: LaneType) -> usize {
    t as usize
}

pub(crate) fn map_stats(view: &MapView, agent: P, heading: f64) -> MapStats {
    let mut st = MapStats::default();
    let near = near(view, agent);
    let vehicle = |s: &Seg| s.lane_type == LaneType::Vehicle;
    let any = |_: &Seg| true;
    let mut best_vehicle = (f64::INFINITY, 0.0);
    for (i, s) in view.segs.iter().enumerate() {
        if !near[i] {
            continue;
        }
        st.segments += 1;
        st.segments_by_type[type_index(s.lane_type)] += 1;
        let steps: Vec<f64> = s.centerline.windows(2).map(|w| dist(w[0], w[1])).collect();
        let len = length(&s.centerline);
        for w in s.centerline.windows(2) {
            if dist(w[0], agent) <= RADIUS {
                st.points_by_type[type_index(s.lane_type)] += 1;
                if vehicle(s) {
                    st.vehicle_points += 1;
                    st.vehicle_junction_points += usize::from(s.is_intersection);
                    let v = sub(w[1], w[0]);
                    let d = point_seg(agent, w[0], w[1]);
                    if d < best_vehicle.0 {
                        best_vehicle = (d, wrap_angle(angle(v) - heading).abs().to_degrees());
                    }
                }
            }
        }
        match s.lane_type {
            LaneType::Bike => {
                st.spacing_bike.extend(&steps);
                st.seg_len_bike.push(len);
            }
            LaneType::Vehicle => {
                st.spacing.extend(&steps);
                if s.is_intersection {
                    st.seg_len_junction.push(len);
                } else {
                    st.seg_len.push(len);
                }
            }
            _ => {}
        }
        if !s.is_intersection {
            if vehicle(s) {
                st.group_vehicle.push(group_size(view, i, &vehicle) as f64);
            }
            st.group_all.push(group_size(view, i, &any) as f64);
        }
        if let Some((left, right)) = &s.boundaries {
            let w = median(
                s.centerline
                    .iter()
                    .map(|&p| point_polyline(p, left) + point_polyline(p, right))
                    .collect(),
            );
            match s.lane_type {
                LaneType::Vehicle if !s.is_intersection => st.width_bounds.push(w),
                LaneType::Bike if !s.is_intersection => st.width_bounds_bike.push(w),
                _ => {}
            }
        }
        // Neighbour spacing: to a same-direction vehicle neighbour on the right (or, where the
        // link is only stored the other way, on the left), each pair once.
        if vehicle(s) && !s.is_intersection {
            for (b, is_right) in [(s.right, true), (s.left, false)] {
                let Some(b) = b else { continue };
                let o = &view.segs[b];
                if !vehicle(o) || o.is_intersection || dot(o.chord(), s.chord()) <= 0.0 {
                    continue;
                }
                // Count the pair once: from the left member, or from whichever holds the link
                // when only one of them does.
                let reverse = if is_right { o.left } else { o.right };
                if !is_right && reverse == Some(i) {
                    continue;
                }
                st.width_neighbour.push(median(
                    s.centerline
                        .iter()
                        .map(|&p| point_polyline(p, &o.centerline))
                        .collect(),
                ));
            }
        }
    }
    st.nearest_vehicle = best_vehicle.0.is_finite().then_some(best_vehicle);

    // The lane group at the agent: nearest same-direction non-intersection vehicle segment.
    let h = [heading.cos(), heading.sin()];
    let at_agent = (0..view.segs.len())
        .filter(|&i| {
            let s = &view.segs[i];
            near[i] && vehicle(s) && !s.is_intersection && dot(s.chord(), h) > 0.0
        })
        .map(|i| (point_polyline(agent, &view.segs[i].centerline), i))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    st.group_at_agent = at_agent.map(|(_, i)| group_size(view, i, &vehicle) as f64);

    // Intersections of vehicle lanes.
    let members: Vec<usize> = (0..view.segs.len())
        .filter(|&i| near[i] && view.segs[i].is_intersection && vehicle(&view.segs[i]))
        .collect();
    let groups = intersections(view, &members);
    st.junction_count = groups.len();
    let mut nearest = (f64::INFINITY, 0.0);
    let mut centroids: Vec<P> = Vec::new();
    for g in &groups {
        let pts: Vec<P> = g
            .iter()
            .flat_map(|&i| view.segs[i].centerline.iter().copied())
            .collect();
        let d = diameter(&pts);
        let c = pts
            .iter()
            .fold([0.0, 0.0], |s, p| [s[0] + p[0], s[1] + p[1]]);
        centroids.push([c[0] / pts.len() as f64, c[1] / pts.len() as f64]);
        st.junction_diameter.push(d);
        st.junction_segments.push(g.len() as f64);
        let to = g
            .iter()
            .map(|&i| point_polyline(agent, &view.segs[i].centerline))
            .fold(f64::INFINITY, f64::min);
        if to < nearest.0 {
            nearest = (to, d);
        }
    }
    st.nearest_junction = nearest.0.is_finite().then_some(nearest);
    for (i, &a) in centroids.iter().enumerate() {
        let other = centroids
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(_, &b)| dist(a, b))
            .fold(f64::INFINITY, f64::min);
        if other.is_finite() {
            st.junction_spacing.push(other);
        }
    }
    for chain in connectors(view, &members) {
        let line = chain_line(view, &chain);
        st.connector_len.push(length(&line));
        st.connector_turn
            .push(av2::map::total_turning(&line).abs().to_degrees());
    }
    st
}
