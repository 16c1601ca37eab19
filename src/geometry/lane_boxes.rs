//! The GPU path's retrieval index over one scene's lane points: an order-keeping hierarchy of
//! axis-aligned boxes over the points in their stored order. Chunks of `BOX_CHUNK` consecutive
//! points each get their bounding box, super-chunks of `BOX_CHUNK` consecutive chunks theirs. A
//! query walks super-chunks, then the chunks of those whose box may hold a hit, then the points
//! of those chunks, always in ascending index order, and tests each point with the linear scan's
//! own test: the hits come out in the linear scan's order without sorting, and the sums over
//! them are unchanged to the bit. A box is skipped only when no point in it can pass the test
//! (`box_may_hold` says why). The kernels (`shaders/attend_io.wgsl`, `walk_advance`) walk it the
//! same way; `LaneBoxes::neighbours_into` is their CPU twin.
//!
//! The boxes are tight where consecutive points are close, as lane polylines stored lane by lane
//! are; for points in no such order a chunk's box spans the map, nothing is skipped and a query
//! costs the linear scan plus the boxes (about 3% more records read), still exact.

/// Points per chunk, and chunks per super-chunk.
pub const BOX_CHUNK: usize = 32;
/// Absolute part of the margin by which a box is grown beyond the radius, metres.
pub const BOX_MARGIN: f32 = 1e-3;
/// Relative part of that margin (2^-10 of the radius).
pub const BOX_SLACK: f32 = 1.0 / 1024.0;

/// An axis-aligned box: the smallest and largest coordinates of its points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneBox {
    pub min: [f32; 2],
    pub max: [f32; 2],
}

impl LaneBox {
    /// The empty box (holds nothing; every query skips it).
    const EMPTY: LaneBox = LaneBox {
        min: [f32::INFINITY; 2],
        max: [f32::NEG_INFINITY; 2],
    };

    /// The box of `points` (NaN coordinates left out: such a point is never retrieved).
    fn of(points: impl IntoIterator<Item = [f32; 2]>) -> Self {
        let mut b = Self::EMPTY;
        for p in points {
            b.min = [b.min[0].min(p[0]), b.min[1].min(p[1])];
            b.max = [b.max[0].max(p[0]), b.max[1].max(p[1])];
        }
        b
    }

    /// The box of every point of `boxes` (an empty one adds nothing).
    fn union(boxes: &[LaneBox]) -> Self {
        let mut u = Self::EMPTY;
        for b in boxes {
            for d in 0..2 {
                u.min[d] = u.min[d].min(b.min[d]);
                u.max[d] = u.max[d].max(b.max[d]);
            }
        }
        u
    }
}

/// Whether a point of `b` may be strictly closer than `radius` to `centre` by the retrieval's
/// f32 test `sqrt(dx * dx + dy * dy) < radius` (each square rounded on its own). `false` means
/// no point of `b` passes that test; the kernels apply this very formula (`box_may_hold` in
/// attend_io.wgsl).
///
/// Why it is safe: per axis the gap `g = max(min - c, c - max, 0)` is formed by the same f32
/// subtraction the point test forms, and rounding is monotone, so every point's `|dx|` is at
/// least `g_x` as rounded, its rounded square at least `g_x^2` as rounded, and its sum of squares
/// `S` at least the box's `G`. The box is skipped when `G >= reach^2` (rounded), `reach = radius
/// (1 + 2^-10) + 1e-3`; then `sqrt(S) >= reach (1 - 2^-23)`, and a square root that is off by
/// even 2^-12 (Vulkan allows a few ulp, 2^-21) still gives more than `radius`: the point fails the
/// strict test. A NaN anywhere makes the comparison false: the box is skipped, and rightly, as a
/// NaN centre or radius retrieves nothing and NaN points are left out of the boxes. An infinite
/// radius gives `reach^2 = inf`; only boxes whose `G` overflows are skipped, and their points'
/// `S` overflows too (`inf < inf` fails).
pub fn box_may_hold(b: &LaneBox, centre: [f32; 2], radius: f32) -> bool {
    let gap = |d: usize| (b.min[d] - centre[d]).max(centre[d] - b.max[d]).max(0.0);
    let (gx, gy) = (gap(0), gap(1));
    let reach = radius + radius * BOX_SLACK + BOX_MARGIN;
    gx * gx + gy * gy < reach * reach
}

/// Records visited by one query: boxes tested and lane points tested.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WalkCost {
    pub boxes: u64,
    pub points: u64,
}

/// The box hierarchy of one scene's lane points.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LaneBoxes {
    /// Box of points `BOX_CHUNK c .. BOX_CHUNK (c + 1)` (the last one shorter).
    pub chunks: Vec<LaneBox>,
    /// Box of chunks `BOX_CHUNK s .. BOX_CHUNK (s + 1)`.
    pub supers: Vec<LaneBox>,
}

impl LaneBoxes {
    /// The hierarchy of `positions` (one scene's points, in their stored order).
    pub fn new(positions: &[[f32; 2]]) -> Self {
        let chunks: Vec<LaneBox> = positions
            .chunks(BOX_CHUNK)
            .map(|c| LaneBox::of(c.iter().copied()))
            .collect();
        let supers = chunks.chunks(BOX_CHUNK).map(LaneBox::union).collect();
        Self { chunks, supers }
    }

    /// Chunk boxes of a scene of `points` lane points.
    pub fn chunk_count(points: usize) -> usize {
        points.div_ceil(BOX_CHUNK)
    }

    /// Super-chunk boxes of a scene of `points` lane points.
    pub fn super_count(points: usize) -> usize {
        Self::chunk_count(points).div_ceil(BOX_CHUNK)
    }

    /// Box records of a scene of `points` lane points (chunks, then super-chunks).
    pub fn records(points: usize) -> usize {
        Self::chunk_count(points) + Self::super_count(points)
    }

    /// Writes `first + j` for every point j of `positions` (the points the hierarchy was built
    /// from) strictly closer than `radius` to `centre` into `out` (cleared first), ascending:
    /// exactly what `geometry::neighbours_into` writes. Walks as the kernels walk, testing
    /// `window` boxes at a time (8 in attend_neighbours.wgsl, 32 in attend.wgsl; at most 32),
    /// and returns the records it visited.
    pub fn neighbours_into(
        &self,
        positions: &[[f32; 2]],
        centre: [f32; 2],
        radius: f32,
        first: usize,
        window: usize,
        out: &mut Vec<u32>,
    ) -> WalkCost {
        out.clear();
        let window = window.clamp(1, 32);
        let mut cost = WalkCost::default();
        let live = |boxes: &[LaneBox], from: usize, cost: &mut WalkCost| -> u32 {
            let to = (from + window).min(boxes.len());
            cost.boxes += (to - from) as u64;
            (from..to)
                .filter(|&i| box_may_hold(&boxes[i], centre, radius))
                .fold(0u32, |m, i| m | 1 << (i - from))
        };
        let n = positions.len().min(self.chunks.len() * BOX_CHUNK);
        let mut sup = 0;
        while sup < self.supers.len() {
            let mut sup_mask = live(&self.supers, sup, &mut cost);
            while sup_mask != 0 {
                let s = sup + sup_mask.trailing_zeros() as usize;
                sup_mask &= sup_mask - 1;
                let chunk_end = ((s + 1) * BOX_CHUNK).min(self.chunks.len());
                let mut chunk = s * BOX_CHUNK;
                while chunk < chunk_end {
                    let mut mask = live(&self.chunks[..chunk_end], chunk, &mut cost);
                    while mask != 0 {
                        // A run of consecutive live chunks is one run of points.
                        let lo = mask.trailing_zeros();
                        let run = (!(mask >> lo)).trailing_zeros();
                        let (begin, end) = (
                            (chunk + lo as usize) * BOX_CHUNK,
                            ((chunk + (lo + run) as usize) * BOX_CHUNK).min(n),
                        );
                        mask = if lo + run >= 32 {
                            0
                        } else {
                            mask & (u32::MAX << (lo + run))
                        };
                        cost.points += (end - begin) as u64;
                        for (j, p) in positions[begin..end].iter().enumerate() {
                            if super::distance(*p, centre) < radius {
                                out.push((first + begin + j) as u32);
                            }
                        }
                    }
                    chunk += window;
                }
            }
            sup += window;
        }
        cost
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::StableRng;

    fn scan(positions: &[[f32; 2]], centre: [f32; 2], radius: f32) -> Vec<u32> {
        let mut out = Vec::new();
        super::super::neighbours_into(positions, centre, radius, 7, &mut out);
        out
    }

    /// Every query through the hierarchy, at both kernels' windows, against the linear scan.
    fn check(positions: &[[f32; 2]], queries: &[([f32; 2], f32)]) -> WalkCost {
        let boxes = LaneBoxes::new(positions);
        assert_eq!(
            boxes.chunks.len() + boxes.supers.len(),
            LaneBoxes::records(positions.len())
        );
        let mut got = Vec::new();
        let mut total = WalkCost::default();
        for &(centre, radius) in queries {
            let want = scan(positions, centre, radius);
            for window in [8, 32] {
                let cost = boxes.neighbours_into(positions, centre, radius, 7, window, &mut got);
                assert_eq!(got, want, "{centre:?} r {radius} window {window}");
                assert!(cost.points <= positions.len() as u64);
                if window == 32 {
                    total.boxes += cost.boxes;
                    total.points += cost.points;
                }
            }
        }
        total
    }

    /// `n` points along random polylines of 1 m steps inside `[-span, span]^2`, lane by lane.
    fn polylines(rng: &mut StableRng, n: usize, span: f64) -> Vec<[f32; 2]> {
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let mut p = [rng.uniform(-span, span), rng.uniform(-span, span)];
            let angle = rng.uniform(-3.2, 3.2);
            for _ in 0..(n - out.len()).min(40) {
                out.push([p[0] as f32, p[1] as f32]);
                p = [p[0] + angle.cos(), p[1] + angle.sin()];
            }
        }
        out
    }

    #[test]
    fn random_scenes_give_the_linear_scan() {
        let mut rng = StableRng::new(12, 0);
        for scene in 0..30 {
            let n = [0, 1, 31, 32, 33, 1_024, 1_025, 3_000][scene % 8];
            let span = [1.0, 30.0, 300.0][scene % 3];
            let positions = if scene % 2 == 0 {
                polylines(&mut rng, n, span)
            } else {
                // Not in lane order: every box spans the map.
                (0..n)
                    .map(|_| {
                        [
                            rng.uniform(-span, span) as f32,
                            rng.uniform(-span, span) as f32,
                        ]
                    })
                    .collect()
            };
            let queries: Vec<([f32; 2], f32)> = (0..100)
                .map(|i| {
                    // Half the queries centred on a point, at exactly its distance to another.
                    if i % 2 == 0 && positions.len() > 1 {
                        let a = positions[rng.below(positions.len())];
                        let b = positions[rng.below(positions.len())];
                        (a, super::super::distance(a, b))
                    } else {
                        let wide = span * 1.2;
                        let c = [
                            rng.uniform(-wide, wide) as f32,
                            rng.uniform(-wide, wide) as f32,
                        ];
                        (c, rng.uniform(0.5, 12.0) as f32)
                    }
                })
                .collect();
            check(&positions, &queries);
        }
    }

    #[test]
    fn edge_cases_give_the_linear_scan() {
        // Points exactly at the radius (excluded by the strict test), on a grid.
        let grid: Vec<[f32; 2]> = (0..41)
            .flat_map(|i| (0..41).map(move |j| [i as f32 * 5.0, j as f32 * 5.0]))
            .collect();
        check(
            &grid,
            &[
                ([50.0, 50.0], 10.0),
                ([50.0, 50.0], 5.0),
                ([0.0, 0.0], 10.0),
                ([200.0, 200.0], 5.0),
            ],
        );
        // Every point in one chunk; far away; degenerate and huge radii.
        let one_chunk = vec![[3.0, 3.0], [3.5, 3.2], [3.1, 3.9], [3.0, 3.0]];
        check(
            &one_chunk,
            &[
                ([3.0, 3.0], 0.6),
                ([100.0, 100.0], 5.0),
                ([3.2, 3.2], 2.0),
                ([3.0, 3.0], 0.0),
                ([3.0, 3.0], -1.0),
            ],
        );
        // A radius larger than the map, an infinite one, NaN centre and radius.
        check(
            &grid,
            &[
                ([50.0, 50.0], 500.0),
                ([-40.0, 7.0], 80.0),
                ([1e6, -1e6], 10.0),
                ([50.0, 50.0], f32::INFINITY),
                ([f32::NAN, 0.0], 10.0),
                ([0.0, 0.0], f32::NAN),
            ],
        );
        // Far from the origin (rounding of the differences), and a NaN point among others.
        let far: Vec<[f32; 2]> = (0..100)
            .map(|i| [4_000.0 + i as f32 * 0.37, -3_000.0 + i as f32 * 0.11])
            .collect();
        check(&far, &[(far[40], 0.37 * 5.0), ([4_010.0, -2_996.0], 3.3)]);
        let mut with_nan = far.clone();
        with_nan[3] = [f32::NAN, 1.0];
        check(&with_nan, &[(far[3], 4.0), (far[0], 1.0)]);
        check(&[], &[([0.0, 0.0], 10.0)]);
    }

    #[test]
    fn lane_ordered_points_cost_what_is_found_not_the_map() {
        // 1,000 against 100,000 points, the same queries near the first 1,000.
        let mut rng = StableRng::new(5, 0);
        let near = polylines(&mut rng, 1_000, 100.0);
        let mut large = near.clone();
        large.extend(
            polylines(&mut rng, 99_000, 3_000.0)
                .iter()
                .map(|p| [p[0] + 10_000.0, p[1]]),
        );
        let queries: Vec<([f32; 2], f32)> = (0..50)
            .map(|i| (near[i * 20], rng.uniform(2.0, 10.0) as f32))
            .collect();
        let (small, big) = (check(&near, &queries), check(&large, &queries));
        let records = |c: WalkCost| c.boxes + c.points;
        assert!(
            records(big) < 2 * records(small),
            "{small:?} against {big:?}"
        );
    }
}
