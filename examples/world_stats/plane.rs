//! Plane geometry on f64 points, distances to segments and polylines, medians and percentiles.

pub(crate) const RADIUS: f64 = 150.0;
pub(crate) const DT: f64 = 0.1;
/// Below this speed (m/s) an agent stands.
pub(crate) const STANDING: f64 = 0.5;
/// Intersection segments closer than this (m) belong to the same intersection. The real maps
/// give the same intersections for any value from 1 to 8 m; synthetic T junctions need 4 m or
/// more (a stem's right-turn connector runs apart from the others).
pub(crate) const JOIN: f64 = 5.0;

pub(crate) type P = [f64; 2];

pub(crate) fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1]]
}
pub(crate) fn norm(a: P) -> f64 {
    a[0].hypot(a[1])
}
pub(crate) fn dist(a: P, b: P) -> f64 {
    norm(sub(a, b))
}
pub(crate) fn dot(a: P, b: P) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
pub(crate) fn cross(a: P, b: P) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
pub(crate) fn angle(a: P) -> f64 {
    a[1].atan2(a[0])
}

pub(crate) fn point_seg(p: P, a: P, b: P) -> f64 {
    let ab = sub(b, a);
    let l2 = dot(ab, ab);
    let t = if l2 > 0.0 {
        (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, [a[0] + t * ab[0], a[1] + t * ab[1]])
}

pub(crate) fn seg_seg(a: P, b: P, c: P, d: P) -> f64 {
    let (r, s) = (sub(b, a), sub(d, c));
    let den = cross(r, s);
    if den.abs() > 1e-12 {
        let t = cross(sub(c, a), s) / den;
        let u = cross(sub(c, a), r) / den;
        if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
            return 0.0;
        }
    }
    point_seg(a, c, d)
        .min(point_seg(b, c, d))
        .min(point_seg(c, a, b))
        .min(point_seg(d, a, b))
}

pub(crate) fn point_polyline(p: P, line: &[P]) -> f64 {
    if line.len() == 1 {
        return dist(p, line[0]);
    }
    line.windows(2)
        .map(|w| point_seg(p, w[0], w[1]))
        .fold(f64::INFINITY, f64::min)
}

pub(crate) fn polyline_polyline(a: &[P], b: &[P]) -> f64 {
    let mut best = f64::INFINITY;
    for u in a.windows(2) {
        for v in b.windows(2) {
            best = best.min(seg_seg(u[0], u[1], v[0], v[1]));
        }
    }
    best
}

pub(crate) fn length(line: &[P]) -> f64 {
    line.windows(2).map(|w| dist(w[0], w[1])).sum()
}

pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    percentile(&v, 0.5)
}

/// Linear interpolation between order statistics of sorted `v`.
pub(crate) fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let x = q * (v.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    if i + 1 < v.len() {
        v[i] + f * (v[i + 1] - v[i])
    } else {
        v[i]
    }
}
