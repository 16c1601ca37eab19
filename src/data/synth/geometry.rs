//! Plane geometry for the procedural maps, in f64 with `libm` trigonometry so that every platform
//! computes the same numbers: reference lines integrated from a curvature profile, parallel
//! offsets, cubic Bezier connectors, resampling at even spacing, and `Path`, a densely sampled
//! polyline with stations, headings and curvature that the driver follows.

use glam::DVec2;

use crate::data::common::wrap_angle;

/// Spacing of the dense samples every construction works on (metres).
pub const DENSE_STEP: f64 = 0.5;

/// Unit vector at angle `theta`.
pub fn direction(theta: f64) -> DVec2 {
    DVec2::new(libm::cos(theta), libm::sin(theta))
}

/// Angle of `v` (atan2).
pub fn angle_of(v: DVec2) -> f64 {
    libm::atan2(v.y, v.x)
}

/// `v` rotated by +90 degrees (the left normal of a direction).
pub fn left_normal(v: DVec2) -> DVec2 {
    DVec2::new(-v.y, v.x)
}

/// A rotation by a fixed angle, its sine and cosine computed once.
#[derive(Debug, Clone, Copy)]
pub struct Rotation {
    sin: f64,
    cos: f64,
}

impl Rotation {
    pub fn new(theta: f64) -> Self {
        Self {
            sin: libm::sin(theta),
            cos: libm::cos(theta),
        }
    }

    /// `v` rotated.
    pub fn apply(&self, v: DVec2) -> DVec2 {
        DVec2::new(
            self.cos * v.x - self.sin * v.y,
            self.sin * v.x + self.cos * v.y,
        )
    }
}

/// One stretch of a reference line: `length` metres over which the curvature goes linearly from
/// the previous stretch's end value to `curvature` (a clothoid-like transition when they differ).
#[derive(Debug, Clone, Copy)]
pub struct Stretch {
    pub length: f64,
    pub curvature: f64,
}

/// A road's reference line: dense points and their left normals, integrated from `start` at
/// `heading`.
#[derive(Debug, Clone)]
pub struct ReferenceLine {
    pub points: Vec<DVec2>,
    pub normals: Vec<DVec2>,
}

impl ReferenceLine {
    /// Integrates the curvature profile `stretches` (each ramps linearly to its curvature) in
    /// steps of `DENSE_STEP`.
    pub fn integrate(start: DVec2, heading: f64, stretches: &[Stretch]) -> Self {
        let mut points = vec![start];
        let mut headings = vec![heading];
        let (mut p, mut theta, mut kappa) = (start, heading, 0.0f64);
        for stretch in stretches {
            let steps = (stretch.length / DENSE_STEP).round().max(1.0) as usize;
            let ds = stretch.length / steps as f64;
            let k0 = kappa;
            for i in 0..steps {
                let k_mid = k0 + (stretch.curvature - k0) * (i as f64 + 0.5) / steps as f64;
                let mid = theta + 0.5 * k_mid * ds;
                p += direction(mid) * ds;
                theta += k_mid * ds;
                points.push(p);
                headings.push(theta);
            }
            kappa = stretch.curvature;
        }
        let normals = headings
            .iter()
            .map(|&h| left_normal(direction(h)))
            .collect();
        Self { points, normals }
    }

    /// The line shifted by `offset` metres to its left (negative: right).
    pub fn offset(&self, offset: f64) -> Vec<DVec2> {
        self.points
            .iter()
            .zip(&self.normals)
            .map(|(&p, &n)| p + n * offset)
            .collect()
    }
}

/// Cumulative arc length at every point.
pub fn stations(points: &[DVec2]) -> Vec<f64> {
    let mut s = Vec::with_capacity(points.len());
    let mut total = 0.0;
    for (i, p) in points.iter().enumerate() {
        if i > 0 {
            total += p.distance(points[i - 1]);
        }
        s.push(total);
    }
    s
}

pub fn polyline_length(points: &[DVec2]) -> f64 {
    points.windows(2).map(|w| w[0].distance(w[1])).sum()
}

/// The polyline resampled at `n + 1` points evenly spaced along its length, keeping both ends
/// (one sweep: the stations wanted only grow).
pub fn resample_count(points: &[DVec2], n: usize) -> Vec<DVec2> {
    let s = stations(points);
    let last = points.len() - 1;
    let total = s[last];
    let n = n.max(1);
    let mut out = Vec::with_capacity(n + 1);
    let mut j = 1.min(last);
    for i in 0..=n {
        if i == n || last == 0 {
            out.push(points[last]);
            continue;
        }
        let at = total * i as f64 / n as f64;
        while j < last && s[j] <= at {
            j += 1;
        }
        let span = s[j] - s[j - 1];
        let u = if span > 0.0 {
            (at - s[j - 1]) / span
        } else {
            0.0
        };
        out.push(points[j - 1].lerp(points[j], u.clamp(0.0, 1.0)));
    }
    out
}

/// The polyline resampled at the widest even spacing that does not exceed `spacing`.
pub fn resample(points: &[DVec2], spacing: f64) -> Vec<DVec2> {
    let n = (polyline_length(points) / spacing).ceil().max(1.0) as usize;
    resample_count(points, n)
}

/// Dense samples of the cubic Bezier from `p0` (leaving along unit `t0`) to `p3` (arriving along
/// unit `t3`) with handles of length `handle`.
pub fn bezier(p0: DVec2, t0: DVec2, p3: DVec2, t3: DVec2, handle: f64) -> Vec<DVec2> {
    let (p1, p2) = (p0 + t0 * handle, p3 - t3 * handle);
    let samples = ((p0.distance(p3) * 1.6) / DENSE_STEP).ceil().max(8.0) as usize;
    (0..=samples)
        .map(|i| {
            let u = i as f64 / samples as f64;
            let v = 1.0 - u;
            p0 * (v * v * v) + p1 * (3.0 * v * v * u) + p2 * (3.0 * v * u * u) + p3 * (u * u * u)
        })
        .collect()
}

/// A densely and evenly sampled polyline with its stations, headings and curvature.
#[derive(Debug, Clone)]
pub struct Path {
    pub points: Vec<DVec2>,
    pub step: f64,
    pub headings: Vec<f64>,
    /// Signed curvature (1/m, left positive), smoothed over a few metres.
    pub curvature: Vec<f64>,
}

impl Path {
    /// A path through `points` (which may repeat a joint point), resampled at `DENSE_STEP`.
    pub fn new(points: &[DVec2]) -> Self {
        let mut clean: Vec<DVec2> = Vec::with_capacity(points.len());
        for &p in points {
            if clean.last().is_none_or(|q: &DVec2| q.distance(p) > 1e-6) {
                clean.push(p);
            }
        }
        let points = resample(&clean, DENSE_STEP);
        let n = points.len();
        let step = polyline_length(&points) / (n - 1).max(1) as f64;
        let mut headings: Vec<f64> = (0..n)
            .map(|i| {
                let (a, b) = if i + 1 < n { (i, i + 1) } else { (i - 1, i) };
                angle_of(points[b] - points[a])
            })
            .collect();
        // Unwrap so that differences are turning angles.
        for i in 1..n {
            headings[i] = headings[i - 1] + wrap_angle(headings[i] - headings[i - 1]);
        }
        let raw: Vec<f64> = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                if b > a {
                    (headings[b] - headings[a]) / (step * (b - a) as f64)
                } else {
                    0.0
                }
            })
            .collect();
        let window = (2.0 / step).round() as usize;
        let curvature = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(window), (i + window).min(n - 1));
                raw[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
            })
            .collect();
        Self {
            points,
            step,
            headings,
            curvature,
        }
    }

    pub fn length(&self) -> f64 {
        self.step * (self.points.len() - 1) as f64
    }

    fn locate(&self, s: f64) -> (usize, f64) {
        let x = (s / self.step).clamp(0.0, (self.points.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.points.len().saturating_sub(2));
        (i, x - i as f64)
    }

    /// Position at station `s` (clamped to the path).
    pub fn position(&self, s: f64) -> DVec2 {
        if self.points.len() == 1 {
            return self.points[0];
        }
        let (i, u) = self.locate(s);
        self.points[i].lerp(self.points[i + 1], u)
    }

    /// Heading at station `s`.
    pub fn heading(&self, s: f64) -> f64 {
        if self.points.len() == 1 {
            return self.headings[0];
        }
        let (i, u) = self.locate(s);
        self.headings[i] + (self.headings[i + 1] - self.headings[i]) * u
    }

    /// Curvature at station `s`.
    pub fn curvature_at(&self, s: f64) -> f64 {
        self.curvature[self.locate(s).0]
    }

    /// Station of the point of the path nearest to `p`, searched within `window` metres of
    /// station `hint`.
    pub fn project(&self, p: DVec2, hint: f64, window: f64) -> f64 {
        let lo = ((hint - window) / self.step).floor().max(0.0) as usize;
        let hi = (((hint + window) / self.step).ceil() as usize).min(self.points.len() - 1);
        let mut best = (f64::INFINITY, hint);
        for i in lo..hi {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let ab = b - a;
            let u = ((p - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
            let d = p.distance(a + ab * u);
            if d < best.0 {
                best = (d, (i as f64 + u) * self.step);
            }
        }
        best.1
    }

    /// A path that follows `self` up to station `start`, moves over `length` metres onto the
    /// parallel path `target` (a smooth quintic blend of the lateral gap), then follows `target`.
    pub fn lane_change(&self, target: &Path, start: f64, length: f64) -> Path {
        let mut points = Vec::new();
        let end = start + length;
        let mut hint = target.project(self.position(start), start, 30.0);
        let mut s = 0.0;
        while s <= end.min(self.length()) {
            let p = self.position(s);
            if s < start {
                points.push(p);
            } else {
                hint = target.project(p, hint, 5.0);
                let u = (s - start) / length;
                let blend = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
                points.push(p.lerp(target.position(hint), blend));
            }
            s += DENSE_STEP;
        }
        let mut t = hint + DENSE_STEP;
        while t <= target.length() {
            points.push(target.position(t));
            t += DENSE_STEP;
        }
        Path::new(&points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_integrates_to_a_circle() {
        let r = 50.0;
        let line = ReferenceLine::integrate(
            DVec2::ZERO,
            0.0,
            &[
                Stretch {
                    length: 0.5,
                    curvature: 1.0 / r,
                },
                Stretch {
                    length: 200.0,
                    curvature: 1.0 / r,
                },
            ],
        );
        // After the 0.5 m ramp, every point lies on one circle of radius r.
        let centre = line.points[1] + line.normals[1] * r;
        for p in &line.points[1..] {
            assert!(
                (p.distance(centre) - r).abs() < 1e-3,
                "{}",
                p.distance(centre)
            );
        }
        let (a, b) = (line.normals[1], line.normals[line.normals.len() - 1]);
        let turned = wrap_angle(angle_of(b) - angle_of(a));
        assert!((turned - wrap_angle(200.0 / r)).abs() < 1e-9, "{turned}");
        let path = Path::new(&line.points);
        let mid = path.curvature_at(path.length() / 2.0);
        assert!((mid - 1.0 / r).abs() < 1e-3, "{mid}");
    }

    #[test]
    fn resampling_keeps_ends_and_spacing() {
        let pts = [DVec2::ZERO, DVec2::new(10.0, 0.0), DVec2::new(10.0, 7.0)];
        let out = resample(&pts, 1.5);
        assert_eq!(out[0], pts[0]);
        assert!((out[out.len() - 1] - pts[2]).length() < 1e-9);
        for w in out.windows(2) {
            let d = w[0].distance(w[1]);
            assert!(d > 1.3 && d <= 1.5 + 1e-9, "{d}");
        }
    }

    #[test]
    fn lane_change_ends_on_the_target() {
        let a = Path::new(&[DVec2::ZERO, DVec2::new(100.0, 0.0)]);
        let b = Path::new(&[DVec2::new(0.0, 3.5), DVec2::new(100.0, 3.5)]);
        let c = a.lane_change(&b, 20.0, 40.0);
        assert!(c.position(10.0).y.abs() < 1e-9);
        assert!((c.position(70.0).y - 3.5).abs() < 1e-6);
        assert!((c.length() - 100.0).abs() < 1.0);
    }
}
