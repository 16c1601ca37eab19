//! A spatial index over one scene's lane points, so that radius retrieval costs what it finds
//! rather than what the map holds. Points are sorted by the cell of a uniform grid (cells as wide
//! as the largest retrieval radius) in row-major cell order; a query visits the rows of cells
//! that the box around its circle covers, each a contiguous run of the sorted points found by
//! binary search, keeps the points that pass the very test the linear scan applies
//! (`distance < radius`, f32) and returns them in ascending point order: exactly the set and the
//! order `neighbours_into` returns, for any radius (a larger one visits more cells).

use super::distance;

/// The lane points of one scene sorted by grid cell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LaneIndex {
    /// Grid origin (the smallest coordinates of the scene's points) and cell width.
    min: [f32; 2],
    cell: f32,
    /// Cells per grid row.
    columns: u64,
    /// Cell key (`row * columns + column`) of every point, ascending.
    keys: Vec<u64>,
    /// The point (index into the scene's positions) of each key, ascending within a cell.
    points: Vec<u32>,
}

impl LaneIndex {
    /// The index of `positions` (one scene's points, finite) with cells `cell` metres wide
    /// (positive; the largest radius the model retrieves with).
    pub fn new(positions: &[[f32; 2]], cell: f32) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            1.0
        };
        let mut min = [f32::INFINITY; 2];
        let mut max = [f32::NEG_INFINITY; 2];
        for p in positions {
            for d in 0..2 {
                min[d] = min[d].min(p[d]);
                max[d] = max[d].max(p[d]);
            }
        }
        if positions.is_empty() {
            min = [0.0; 2];
            max = [0.0; 2];
        }
        let mut index = Self {
            min,
            cell,
            columns: 1,
            keys: Vec::new(),
            points: Vec::new(),
        };
        index.columns = index.column_of(max[0]) + 1;
        let mut order: Vec<(u64, u32)> = positions
            .iter()
            .enumerate()
            .map(|(j, p)| {
                (
                    index.key(index.row_of(p[1]), index.column_of(p[0])),
                    j as u32,
                )
            })
            .collect();
        order.sort_unstable();
        index.keys = order.iter().map(|&(key, _)| key).collect();
        index.points = order.iter().map(|&(_, j)| j).collect();
        index
    }

    /// The grid column of an x coordinate, clamped into the grid (monotone in `x`).
    fn column_of(&self, x: f32) -> u64 {
        cell_of(x, self.min[0], self.cell)
    }

    fn row_of(&self, y: f32) -> u64 {
        cell_of(y, self.min[1], self.cell)
    }

    fn key(&self, row: u64, column: u64) -> u64 {
        row.saturating_mul(self.columns).saturating_add(column)
    }

    /// Writes `first + j` for every point j of `positions` (the points the index was built
    /// from) strictly closer than `radius` to `centre`, ascending, into `out` (cleared first).
    pub fn neighbours_into(
        &self,
        positions: &[[f32; 2]],
        centre: [f32; 2],
        radius: f32,
        first: usize,
        out: &mut Vec<u32>,
    ) {
        out.clear();
        if self.points.is_empty() || !(radius > 0.0) {
            return;
        }
        if !(centre[0].is_finite() && centre[1].is_finite() && radius.is_finite()) {
            // No box to bound: the linear scan's answer (nothing is closer than NaN).
            super::neighbours_into(positions, centre, radius, first, out);
            return;
        }
        // The box around the circle, widened so that rounding never drops a point the exact
        // test keeps (the test below decides; the box only has to hold every such point).
        let reach = radius * (1.0 + 1e-3) + 1e-3;
        // Columns clamped into the grid: a key past the last column would reach the next row.
        let last = self.columns - 1;
        let (c0, c1) = (
            self.column_of(centre[0] - reach).min(last),
            self.column_of(centre[0] + reach).min(last),
        );
        let (r0, r1) = (
            self.row_of(centre[1] - reach),
            self.row_of(centre[1] + reach),
        );
        for row in r0..=r1 {
            let (lo, hi) = (self.key(row, c0), self.key(row, c1));
            let start = self.keys.partition_point(|&k| k < lo);
            let end = self.keys.partition_point(|&k| k <= hi);
            for &j in &self.points[start..end] {
                if distance(positions[j as usize], centre) < radius {
                    out.push((first + j as usize) as u32);
                }
            }
        }
        out.sort_unstable();
    }

    /// Bytes the index holds.
    pub fn bytes(&self) -> usize {
        self.keys.len() * 8 + self.points.len() * 4
    }
}

/// `floor((v - min) / cell)`, clamped to at least 0 (and below 2^31, far past any map).
fn cell_of(v: f32, min: f32, cell: f32) -> u64 {
    let c = ((v - min) / cell).floor();
    if c > 0.0 { (c as u64).min(1 << 31) } else { 0 }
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

    fn check(positions: &[[f32; 2]], cell: f32, queries: &[([f32; 2], f32)]) {
        let index = LaneIndex::new(positions, cell);
        let mut got = Vec::new();
        for &(centre, radius) in queries {
            index.neighbours_into(positions, centre, radius, 7, &mut got);
            assert_eq!(
                got,
                scan(positions, centre, radius),
                "{centre:?} r {radius}"
            );
        }
    }

    #[test]
    fn random_scenes_give_the_linear_scan() {
        let mut rng = StableRng::new(11, 0);
        for scene in 0..40 {
            let n = [0, 1, 5, 200, 2_000][scene % 5];
            let span = [1.0, 30.0, 300.0][scene % 3];
            let positions: Vec<[f32; 2]> = (0..n)
                .map(|_| {
                    [
                        rng.uniform(-span, span) as f32,
                        rng.uniform(-span, span) as f32,
                    ]
                })
                .collect();
            let queries: Vec<([f32; 2], f32)> = (0..200)
                .map(|_| {
                    let wide = span * 1.2;
                    let c = [
                        rng.uniform(-wide, wide) as f32,
                        rng.uniform(-wide, wide) as f32,
                    ];
                    (c, rng.uniform(0.5, 12.0) as f32)
                })
                .collect();
            check(&positions, 10.0, &queries);
        }
    }

    #[test]
    fn edge_cases_give_the_linear_scan() {
        // Points exactly at the radius (excluded by the strict test) and on cell borders.
        let grid: Vec<[f32; 2]> = (0..21)
            .flat_map(|i| (0..21).map(move |j| [i as f32 * 5.0, j as f32 * 5.0]))
            .collect();
        let at_radius = [
            ([50.0, 50.0], 10.0),
            ([50.0, 50.0], 5.0),
            ([0.0, 0.0], 10.0),
        ];
        check(&grid, 10.0, &at_radius);
        // Every point in one cell; empty cells around them.
        let one_cell = vec![[3.0, 3.0], [3.5, 3.2], [3.1, 3.9], [3.0, 3.0]];
        check(
            &one_cell,
            10.0,
            &[([3.0, 3.0], 0.6), ([100.0, 100.0], 5.0), ([3.2, 3.2], 2.0)],
        );
        // A radius larger than the map, and larger than a cell.
        check(&grid, 10.0, &[([50.0, 50.0], 500.0), ([-40.0, 7.0], 80.0)]);
        // Far from the map; degenerate radii.
        check(
            &grid,
            10.0,
            &[
                ([1e6, -1e6], 10.0),
                ([50.0, 50.0], 0.0),
                ([50.0, 50.0], -1.0),
            ],
        );
        check(&[], 10.0, &[([0.0, 0.0], 10.0)]);
    }
}
