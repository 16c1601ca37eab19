//! A route's centerline as a smooth curve: lane centerlines joined, corner-cut (two rounds of
//! Chaikin's scheme, which removes the kinks at map points and segment joints), resampled every
//! 0.5 m, with unwrapped headings and curvature. Positions beyond the last point continue
//! straight along the last heading, so a proposal longer than the route stays defined.

use glam::DVec2;

/// Spacing of the resampled curve (metres).
pub const STEP: f64 = 0.5;

#[derive(Debug, Clone)]
pub struct Curve {
    points: Vec<DVec2>,
    /// Unwrapped heading of each point (rad).
    headings: Vec<f64>,
    /// Signed curvature at each point (1/m, left positive), averaged over about 3 m.
    curvature: Vec<f64>,
}

/// Chaikin corner cutting, the end points kept.
fn chaikin(points: &[DVec2]) -> Vec<DVec2> {
    if points.len() < 3 {
        return points.to_vec();
    }
    let mut out = Vec::with_capacity(2 * points.len());
    out.push(points[0]);
    for w in points.windows(2) {
        out.push(w[0].lerp(w[1], 0.25));
        out.push(w[0].lerp(w[1], 0.75));
    }
    out.push(points[points.len() - 1]);
    out
}

/// Points every `step` metres along the polyline, the first and last kept.
fn resample(points: &[DVec2], step: f64) -> Vec<DVec2> {
    let mut out = vec![points[0]];
    let mut carry = 0.0;
    for w in points.windows(2) {
        let length = w[0].distance(w[1]);
        if length <= 0.0 {
            continue;
        }
        let mut at = step - carry;
        while at < length {
            out.push(w[0].lerp(w[1], at / length));
            at += step;
        }
        carry = length - (at - step);
    }
    let last = points[points.len() - 1];
    if out[out.len() - 1].distance(last) > 0.05 * step {
        out.push(last);
    }
    out
}

impl Curve {
    /// The curve through `points` (at least two distinct ones, repeated joint points allowed).
    pub fn new(points: &[DVec2]) -> Option<Self> {
        let mut clean: Vec<DVec2> = Vec::with_capacity(points.len());
        for &p in points {
            if clean.last().is_none_or(|q: &DVec2| q.distance(p) > 1e-3) {
                clean.push(p);
            }
        }
        if clean.len() < 2 {
            return None;
        }
        let points = resample(&chaikin(&chaikin(&clean)), STEP);
        let n = points.len();
        let mut headings: Vec<f64> = (0..n)
            .map(|i| {
                let (a, b) = if i + 1 < n { (i, i + 1) } else { (i - 1, i) };
                let d = points[b] - points[a];
                libm::atan2(d.y, d.x)
            })
            .collect();
        for i in 1..n {
            headings[i] =
                headings[i - 1] + crate::data::common::wrap_angle(headings[i] - headings[i - 1]);
        }
        let window = 3usize;
        let curvature = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(window), (i + window).min(n - 1));
                if b > a {
                    (headings[b] - headings[a]) / (STEP * (b - a) as f64)
                } else {
                    0.0
                }
            })
            .collect();
        Some(Self {
            points,
            headings,
            curvature,
        })
    }

    /// Length of the sampled part (metres).
    pub fn length(&self) -> f64 {
        STEP * (self.points.len() - 1) as f64
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Curvature of sample `i`.
    pub fn curvature(&self, i: usize) -> f64 {
        self.curvature[i.min(self.curvature.len() - 1)]
    }

    fn locate(&self, s: f64) -> (usize, f64) {
        let x = (s / STEP).clamp(0.0, (self.points.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.points.len() - 2);
        (i, x - i as f64)
    }

    /// Heading at station `s` (the last heading beyond the end).
    pub fn heading(&self, s: f64) -> f64 {
        let (i, u) = self.locate(s);
        self.headings[i] + (self.headings[i + 1] - self.headings[i]) * u
    }

    /// Position at station `s`, continued straight beyond either end.
    pub fn position(&self, s: f64) -> DVec2 {
        let n = self.points.len();
        if s > self.length() {
            let h = self.headings[n - 1];
            return self.points[n - 1]
                + DVec2::new(libm::cos(h), libm::sin(h)) * (s - self.length());
        }
        if s < 0.0 {
            let h = self.headings[0];
            return self.points[0] + DVec2::new(libm::cos(h), libm::sin(h)) * s;
        }
        let (i, u) = self.locate(s);
        self.points[i].lerp(self.points[i + 1], u)
    }

    /// Position at station `s` moved `offset` metres to the left of the curve.
    pub fn offset_position(&self, s: f64, offset: f64) -> DVec2 {
        let h = self.heading(s);
        self.position(s) + DVec2::new(-libm::sin(h), libm::cos(h)) * offset
    }

    /// The station of the curve point nearest to `p` among stations `lo..hi`, and the signed
    /// lateral offset of `p` (left positive).
    pub fn project(&self, p: DVec2, lo: f64, hi: f64) -> (f64, f64) {
        let first = (lo / STEP).floor().max(0.0) as usize;
        let last = ((hi / STEP).ceil() as usize).min(self.points.len() - 1);
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for i in first..last.max(first + 1).min(self.points.len() - 1) {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let ab = b - a;
            let u = ((p - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
            let q = a + ab * u;
            let d = p.distance_squared(q);
            if d < best.0 {
                let side = ab.perp_dot(p - a).signum();
                best = (d, (i as f64 + u) * STEP, side * d.sqrt());
            }
        }
        (best.1, best.2)
    }

    /// Highest speed at each sample from which every curve ahead can still be taken at lateral
    /// acceleration `a_lat`, braking at `brake` (m/s^2).
    pub fn speed_limits(&self, a_lat: f64, brake: f64) -> Vec<f64> {
        let n = self.points.len();
        let mut v: Vec<f64> = (0..n)
            .map(|i| (a_lat / self.curvature[i].abs().max(1e-4)).sqrt())
            .collect();
        for i in (0..n - 1).rev() {
            v[i] = v[i].min((v[i + 1] * v[i + 1] + 2.0 * brake * STEP).sqrt());
        }
        v
    }

    /// The value of the per-sample `table` at station `s` (the last one beyond the end).
    pub fn sample(table: &[f64], s: f64) -> f64 {
        let i = (s / STEP).round().max(0.0) as usize;
        table[i.min(table.len() - 1)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_keeps_stations_and_continues_past_the_end() {
        let c = Curve::new(&[DVec2::ZERO, DVec2::new(10.0, 0.0), DVec2::new(20.0, 0.0)]).unwrap();
        assert!((c.length() - 20.0).abs() < 1e-9);
        assert!((c.position(7.25) - DVec2::new(7.25, 0.0)).length() < 1e-9);
        assert!((c.position(25.0) - DVec2::new(25.0, 0.0)).length() < 1e-9);
        let (s, d) = c.project(DVec2::new(12.0, 1.5), 0.0, 20.0);
        assert!((s - 12.0).abs() < 1e-9 && (d - 1.5).abs() < 1e-9);
        assert!((c.offset_position(5.0, -2.0) - DVec2::new(5.0, -2.0)).length() < 1e-9);
    }

    #[test]
    fn corner_is_cut_and_curvature_is_left_positive() {
        let c = Curve::new(&[DVec2::ZERO, DVec2::new(10.0, 0.0), DVec2::new(10.0, 10.0)]).unwrap();
        let mid = c.project(DVec2::new(10.0, 0.0), 0.0, c.length()).0;
        let i = (mid / STEP) as usize;
        assert!(c.curvature(i) > 0.05, "{}", c.curvature(i));
        let limits = c.speed_limits(3.0, 2.0);
        assert!(limits[0] > limits[i]);
        assert!(Curve::new(&[DVec2::ZERO, DVec2::ZERO]).is_none());
    }
}
