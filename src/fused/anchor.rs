//! Encoding and attention for the anchors of one segment block (the CPU twin of
//! `cpu::encoder::{edge_embedding, attend}`), over tiles of neighbours stored feature-major
//! (`tile.rs`). The neighbours of all the block's anchors (one per mode) are packed back to back,
//! so only the last tile is padded and a tile may hold the neighbours of several anchors: every
//! per-neighbour layer is per slot, the per-anchor constants are filled per slot, and an anchor's
//! scores, softmax and sums run over the tiles it touches with the other anchors' slots masked.
//!
//! Pass 1 builds each tile's embeddings `n_j` and per-head scores; the softmax then runs over all
//! scores of an anchor; pass 2 sums `alpha_j n_j` per head. Exact rewrites halve the work:
//! - keys are never formed: `q_h . (K_h n + b_h) = (K_h^T q_h) . n + q_h . b_h`, and the last
//!   term is the same for every neighbour of a head, so it cancels in the softmax;
//! - values are applied after the sum: `sum_j a_j (V_h n_j + c_h) = V_h (sum_j a_j n_j) + c_h`,
//!   the weights summing to one;
//! - the origin-minus-anchor MLP and both second-layer biases are per-anchor constants, and the
//!   categorical embeddings enter the stacked second-layer product as a one-hot input.

use super::interact::InteractScratch;
use super::kernels::{W, head_values};
use super::simd::Simd;
use super::tile::{
    Column, TILE, columns, columns_mut, exp, layer_norm, layer_norm_stats, normed, product_all,
};
use super::weights::{CATEGORIES, FusedBlock, category};
use crate::geometry::Anchor;
use crate::model::{LAYER_NORM_EPS, LayerNorm};
use crate::scene::LanePoints;

/// Rows of the stacked per-neighbour input: two 64-wide hidden layers and the one-hot categories.
pub const EDGE_INPUTS: usize = 2 * W + CATEGORIES;

/// Per-thread buffers reused across anchors.
pub struct Scratch {
    /// `[tiles][EDGE_INPUTS][TILE]` input of the stacked second layer.
    features: Vec<f32>,
    /// `[tiles][64][TILE]` pre-aggregation activations.
    z: Vec<f32>,
    /// `[tiles][64][TILE]` embeddings of every neighbour of the anchor.
    embeddings: Vec<f32>,
    /// `[tiles][heads][TILE]` scores, then softmax numerators.
    scores: Vec<f32>,
    /// `[heads][64]` weighted embedding sums and `[heads]` softmax denominators.
    sums: Vec<f32>,
    totals: Vec<f32>,
    /// Lane-point indices retrieved for the current anchor.
    pub neighbours: Vec<u32>,
    /// The packed neighbours of every anchor of the block, and the anchor each belongs to.
    packed: Vec<u32>,
    owners: Vec<u32>,
    /// Per anchor: its packed range, position and rotation (sin, cos).
    anchors: Vec<PackedAnchor>,
    /// `[anchors][64]` per-anchor constants of the second layer, `[anchors][heads][64]` folded
    /// queries.
    bases: Vec<f32>,
    qks: Vec<f32>,
    /// The joint model's interaction buffers.
    pub interact: InteractScratch,
}

impl Scratch {
    pub fn new() -> Self {
        Self {
            features: Vec::new(),
            z: Vec::new(),
            embeddings: Vec::new(),
            scores: Vec::new(),
            sums: Vec::new(),
            totals: Vec::new(),
            neighbours: Vec::new(),
            packed: Vec::new(),
            owners: Vec::new(),
            anchors: Vec::new(),
            bases: Vec::new(),
            qks: Vec::new(),
            interact: InteractScratch::default(),
        }
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Self::new()
    }
}

#[inline(always)]
fn rotate(v: [f32; 2], sin: f32, cos: f32) -> [f32; 2] {
    [cos * v[0] + sin * v[1], -sin * v[0] + cos * v[1]]
}

/// The per-head query folded onto the keys: `qk[h][c] = sum_{d in h} q[d] K[d][c] / sqrt(dh)`.
#[inline(always)]
pub fn fold_query(block: &FusedBlock, q: &[f32], heads: usize, qk: &mut [f32]) {
    let dh = W / heads;
    let inv = 1.0 / (dh as f32).sqrt();
    qk.fill(0.0);
    for h in 0..heads {
        let row = &mut qk[h * W..(h + 1) * W];
        for d in h * dh..(h + 1) * dh {
            let kd = &block.key.weight[d * W..(d + 1) * W];
            let qd = q[d] * inv;
            for c in 0..W {
                row[c] += qd * kd[c];
            }
        }
    }
}

/// First layer of an edge MLP (2 -> 64) for a tile, then LayerNorm and ReLU, into `out`, without
/// storing the layer's output: the variance from the centred form (`EdgeFirst`), then the normed
/// values recomputed from the gamma-scaled one.
#[inline(always)]
fn edge_hidden<S: Simd>(block: &FusedBlock, which: usize, fx: S::V, fy: S::V, out: &mut [f32]) {
    let f = &block.edge_first[which];
    let (u, v, d) = (&f.u[..W], &f.v[..W], &f.d[..W]);
    let (ug, vg, dg, beta) = (&f.ug[..W], &f.vg[..W], &f.dg[..W], &f.beta[..W]);
    // Four partial sums: one chain of dependent multiply-adds would wait on their latency.
    let mut part = [S::splat(0.0); 4];
    for c in 0..W {
        let centred = S::mul_add(
            S::splat(v[c]),
            fy,
            S::mul_add(S::splat(u[c]), fx, S::splat(d[c])),
        );
        part[c % 4] = S::mul_add(centred, centred, part[c % 4]);
    }
    let var = S::add(S::add(part[0], part[1]), S::add(part[2], part[3]));
    let var = S::mul(var, S::splat(1.0 / W as f32));
    let inv = S::div(
        S::splat(1.0),
        S::sqrt(S::add(var, S::splat(LAYER_NORM_EPS))),
    );
    let zero = S::splat(0.0);
    for (c, col) in columns_mut(out).iter_mut().take(W).enumerate() {
        let scaled = S::mul_add(
            S::splat(vg[c]),
            fy,
            S::mul_add(S::splat(ug[c]), fx, S::splat(dg[c])),
        );
        S::store(
            S::max(S::mul_add(scaled, inv, S::splat(beta[c])), zero),
            col,
        );
    }
}

/// One anchor of a block's packed attention.
#[derive(Debug, Clone, Copy)]
struct PackedAnchor {
    /// Its neighbours' range in the packed list.
    start: usize,
    end: usize,
    position: [f32; 2],
    /// `(sin, cos)` of its heading.
    rotation: (f32, f32),
}

impl PackedAnchor {
    /// The tiles its neighbours occupy.
    fn tiles(&self) -> std::ops::Range<usize> {
        if self.start == self.end {
            return 0..0;
        }
        self.start / TILE..(self.end - 1) / TILE + 1
    }
}

impl Scratch {
    /// Starts a block's packed attention: no anchors yet.
    pub fn begin_block(&mut self) {
        self.packed.clear();
        self.owners.clear();
        self.anchors.clear();
        self.bases.clear();
        self.qks.clear();
    }

    /// Adds an anchor whose neighbours `self.neighbours` holds, with its query `q` (one row of
    /// `lin_q`): packs the neighbours, folds the query onto the keys and evaluates the
    /// anchor's constant of the second layer (the origin MLP and both biases).
    #[inline(always)]
    pub fn push_anchor<const FMA: bool>(
        &mut self,
        block: &FusedBlock,
        heads: usize,
        anchor: Anchor,
        origin: [f32; 2],
        q: &[f32],
    ) {
        let owner = self.anchors.len() as u32;
        let start = self.packed.len();
        self.packed.extend_from_slice(&self.neighbours);
        self.owners.resize(self.packed.len(), owner);
        let rotation = anchor.heading.sin_cos();
        let a = anchor.position;
        self.anchors.push(PackedAnchor {
            start,
            end: self.packed.len(),
            position: a,
            rotation,
        });
        let mut base = [0.0f32; W];
        let ao = rotate([origin[0] - a[0], origin[1] - a[1]], rotation.0, rotation.1);
        block.origin_mlp.apply::<FMA>(&ao, &mut base);
        for (b, e) in base.iter_mut().zip(&block.edge_bias) {
            *b += e;
        }
        self.bases.extend_from_slice(&base);
        let first = self.qks.len();
        self.qks.resize(first + heads * W, 0.0);
        fold_query(block, q, heads, &mut self.qks[first..]);
    }
}

/// The inputs of one tile: the two first layers (with their norms) and the one-hot categories,
/// into `features` `[EDGE_INPUTS][TILE]`; slot `r` holds neighbour `tile[r]` of anchor
/// `owners[r]`, in that anchor's frame.
#[inline(always)]
fn tile_inputs<S: Simd>(
    block: &FusedBlock,
    tile: &[u32],
    owners: &[u32],
    anchors: &[PackedAnchor],
    lanes: &LanePoints,
    features: &mut [f32],
) {
    let (mut vx, mut vy, mut px, mut py) = (
        [0.0f32; TILE],
        [0.0f32; TILE],
        [0.0f32; TILE],
        [0.0f32; TILE],
    );
    features[2 * W * TILE..].fill(0.0);
    for (r, (&j, &owner)) in tile.iter().zip(owners).enumerate() {
        let Some(an) = anchors.get(owner as usize) else {
            continue;
        };
        let (anchor, (sin, cos)) = (an.position, an.rotation);
        let j = j as usize;
        let p = lanes.positions[j];
        let v = rotate(lanes.vectors[j], sin, cos);
        let d = rotate([p[0] - anchor[0], p[1] - anchor[1]], sin, cos);
        (vx[r], vy[r], px[r], py[r]) = (v[0], v[1], d[0], d[1]);
        let cat = category(
            lanes.is_intersection[j],
            lanes.turn_direction[j],
            lanes.traffic_control[j],
        );
        features[(2 * W + cat) * TILE + r] = 1.0;
    }
    let (hidden, _) = features.split_at_mut(2 * W * TILE);
    let (h0, h1) = hidden.split_at_mut(W * TILE);
    edge_hidden::<S>(block, 0, S::load(&vx), S::load(&vy), h0);
    edge_hidden::<S>(block, 1, S::load(&px), S::load(&py), h1);
}

/// Every column of a `[64][TILE]` tile set to the broadcast `values`.
#[inline(always)]
fn fill_columns<S: Simd>(tile: &mut [f32], values: &[f32]) {
    for (col, v) in columns_mut(tile).iter_mut().zip(values) {
        S::store(S::splat(*v), col);
    }
}

/// A `[64][TILE]` tile's slot `r` set to the 64-wide row `bases[owners[r]]` (padding slots keep
/// the last owner's, so they stay finite).
#[inline(always)]
fn fill_slots<S: Simd>(tile: &mut [f32], owners: &[u32], bases: &[f32]) {
    let first = owners.first().copied().unwrap_or(0) as usize;
    if owners.iter().all(|&o| o as usize == first) {
        fill_columns::<S>(tile, &bases[first * W..(first + 1) * W]);
        return;
    }
    let cols = columns_mut(tile);
    for r in 0..TILE {
        let owner = owners.get(r).or(owners.last()).copied().unwrap_or(0) as usize;
        for (col, &b) in cols.iter_mut().zip(&bases[owner * W..(owner + 1) * W]) {
            col[r] = b;
        }
    }
}

/// The scores of one anchor over tile `t`: `padding` -inf on the slots that are not its own.
#[inline(always)]
fn anchor_tile_scores<S: Simd, const OB: usize>(
    block: &FusedBlock,
    an: &PackedAnchor,
    t: usize,
    qk: &[f32],
    normalise: bool,
    e: &mut [f32],
    out: &mut [f32],
) {
    let heads = qk.len() / W;
    // The statistics only where this pass norms the tile (they are unused otherwise).
    let stats = if normalise {
        layer_norm_stats::<S>(e)
    } else {
        (S::splat(0.0), S::splat(1.0))
    };
    let mut padding = [f32::NEG_INFINITY; TILE];
    let (lo, hi) = (an.start.max(t * TILE), an.end.min((t + 1) * TILE));
    padding[lo - t * TILE..hi - t * TILE].fill(0.0);
    let padding = S::load(&padding);
    let (cols, out) = (columns_mut(e), columns_mut(out));
    let mut first = 0;
    // Eight heads' sums at once fill 8 of AVX-512's 32 registers; with 16 registers (AVX2,
    // where a vector is two) four at a time, or the sums would spill.
    while OB >= 16 && first + 8 <= heads {
        let n = normalise && first == 0;
        tile_scores::<S, 8>(
            cols,
            &block.aggr_norm_out,
            stats,
            n,
            qk,
            first,
            padding,
            out,
        );
        first += 8;
    }
    while first + 4 <= heads {
        let n = normalise && first == 0;
        tile_scores::<S, 4>(
            cols,
            &block.aggr_norm_out,
            stats,
            n,
            qk,
            first,
            padding,
            out,
        );
        first += 4;
    }
    while first < heads {
        let n = normalise && first == 0;
        tile_scores::<S, 1>(
            cols,
            &block.aggr_norm_out,
            stats,
            n,
            qk,
            first,
            padding,
            out,
        );
        first += 1;
    }
}

/// Scores of heads `first..first + HN` for one tile, `padding + sum_c qk[h][c] n_c`, with the
/// features `c` outer so that the `HN` sums are independent chains; with `normalise` the columns
/// get their LayerNorm in place in the same pass (`n_c` is the normed column).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile_scores<S: Simd, const HN: usize>(
    cols: &mut [Column],
    norm: &LayerNorm,
    stats: (S::V, S::V),
    normalise: bool,
    qk: &[f32],
    first: usize,
    padding: S::V,
    out: &mut [Column],
) {
    let mut s = [padding; HN];
    for (c, ((col, &g), &b)) in cols
        .iter_mut()
        .take(W)
        .zip(&norm.weight)
        .zip(&norm.bias)
        .enumerate()
    {
        let mut n = S::load(col);
        if normalise {
            n = normed::<S>(n, stats, g, b);
            S::store(n, col);
        }
        for (h, sh) in s.iter_mut().enumerate() {
            *sh = S::mul_add(S::splat(qk[(first + h) * W + c]), n, *sh);
        }
    }
    for (h, sh) in s.iter().enumerate() {
        S::store(*sh, &mut out[first + h]);
    }
}

/// Pass 2 for heads `first..first + HN`: `sums[h][c] = sum_j p_hj n_jc` over every tile.
#[inline(always)]
fn weighted_sums<S: Simd, const HN: usize>(
    embeddings: &[f32],
    scores: &[f32],
    tiles: usize,
    heads: usize,
    first: usize,
    sums: &mut [f32],
) {
    let (e, p) = (columns(embeddings), columns(scores));
    for c in (0..W).step_by(2) {
        let mut acc = [[S::splat(0.0); 2]; HN];
        for t in 0..tiles {
            let (e0, e1) = (S::load(&e[t * W + c]), S::load(&e[t * W + c + 1]));
            for (h, a) in acc.iter_mut().enumerate() {
                let ph = S::load(&p[t * heads + first + h]);
                a[0] = S::mul_add(ph, e0, a[0]);
                a[1] = S::mul_add(ph, e1, a[1]);
            }
        }
        for (h, a) in acc.iter().enumerate() {
            sums[(first + h) * W + c] = S::reduce_add(a[0]);
            sums[(first + h) * W + c + 1] = S::reduce_add(a[1]);
        }
    }
}

/// `weighted_sums` for four heads, one feature at a time: four accumulators (eight AVX2
/// registers) and the four sums of a feature in one shuffle tree (`Simd::reduce_add4`).
#[inline(always)]
fn weighted_sums4<S: Simd>(
    embeddings: &[f32],
    scores: &[f32],
    tiles: usize,
    heads: usize,
    first: usize,
    sums: &mut [f32],
) {
    let (e, p) = (columns(embeddings), columns(scores));
    for c in 0..W {
        let mut acc = [S::splat(0.0); 4];
        for t in 0..tiles {
            let ec = S::load(&e[t * W + c]);
            for (h, a) in acc.iter_mut().enumerate() {
                *a = S::mul_add(S::load(&p[t * heads + first + h]), ec, *a);
            }
        }
        for (h, v) in S::reduce_add4(acc).into_iter().enumerate() {
            sums[(first + h) * W + c] = v;
        }
    }
}

/// The attention outputs of every anchor pushed since `Scratch::begin_block`, into the rows of
/// `m` (`[anchors][64]`); zeros for an anchor without neighbours.
#[inline(always)]
pub fn attend_block<const FMA: bool, S: Simd, const OB: usize>(
    block: &FusedBlock,
    heads: usize,
    lanes: &LanePoints,
    scratch: &mut Scratch,
    m: &mut [f32],
) {
    m.fill(0.0);
    let Scratch {
        features,
        z,
        embeddings,
        scores,
        sums,
        totals,
        packed,
        owners,
        anchors,
        bases,
        qks,
        ..
    } = scratch;
    if packed.is_empty() {
        return;
    }
    let tiles = packed.len().div_ceil(TILE);
    let scored: usize = anchors.iter().map(|a| a.tiles().len()).sum();
    features.resize(tiles * EDGE_INPUTS * TILE, 0.0);
    z.resize(tiles * W * TILE, 0.0);
    embeddings.resize(tiles * W * TILE, 0.0);
    scores.resize(scored * heads * TILE, 0.0);

    // Pass 1, stage by stage over all tiles, so the tile products can serve several tiles per
    // weight read.
    for ((tile, own), (f, zt)) in packed.chunks(TILE).zip(owners.chunks(TILE)).zip(
        features
            .chunks_exact_mut(EDGE_INPUTS * TILE)
            .zip(z.chunks_exact_mut(W * TILE)),
    ) {
        tile_inputs::<S>(block, tile, own, anchors, lanes, f);
        fill_slots::<S>(zt, own, bases);
    }
    product_all::<S, OB>(&block.edge_second, features, z, tiles);
    for (zt, e) in z
        .chunks_exact_mut(W * TILE)
        .zip(embeddings.chunks_exact_mut(W * TILE))
        .take(tiles)
    {
        layer_norm::<S, true>(zt, &block.aggr_norm_in.weight, &block.aggr_norm_in.bias);
        fill_columns::<S>(e, &block.aggr_bias);
    }
    product_all::<S, OB>(&block.aggr, z, embeddings, tiles);

    // Scores per anchor over the tiles it touches; a tile's embeddings are normed in place by
    // the first anchor that scores it.
    let mut normed_tiles = 0;
    let mut offset = 0;
    for (an, qk) in anchors.iter().zip(qks.chunks_exact(heads * W)) {
        for t in an.tiles() {
            let e = &mut embeddings[t * W * TILE..(t + 1) * W * TILE];
            let out = &mut scores[offset * heads * TILE..(offset + 1) * heads * TILE];
            anchor_tile_scores::<S, OB>(block, an, t, qk, t >= normed_tiles, e, out);
            normed_tiles = normed_tiles.max(t + 1);
            offset += 1;
        }
    }

    let mut offset = 0;
    for (a, an) in anchors.iter().enumerate() {
        let range = an.tiles();
        let count = range.len();
        if count == 0 {
            continue;
        }
        let e = &embeddings[range.start * W * TILE..range.end * W * TILE];
        let p = &mut scores[offset * heads * TILE..(offset + count) * heads * TILE];
        offset += count;
        let ma: &mut [f32; W] = match (&mut m[a * W..(a + 1) * W]).try_into() {
            Ok(row) => row,
            Err(_) => continue,
        };
        anchor_output::<FMA, S, OB>(block, heads, e, p, count, sums, totals, ma);
    }
}

/// One anchor's output from its `tiles` tiles of embeddings `e` and scores `p`: the softmax per
/// head, the weighted sums, the values.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn anchor_output<const FMA: bool, S: Simd, const OB: usize>(
    block: &FusedBlock,
    heads: usize,
    embeddings: &[f32],
    scores: &mut [f32],
    tiles: usize,
    sums: &mut Vec<f32>,
    totals: &mut Vec<f32>,
    m: &mut [f32; W],
) {
    // Softmax numerators and denominators per head, over every tile.
    totals.resize(heads, 0.0);
    let cols = columns_mut(scores);
    for (h, sum) in totals.iter_mut().enumerate() {
        let mut max = S::splat(f32::NEG_INFINITY);
        for t in 0..tiles {
            max = S::max(max, S::load(&cols[t * heads + h]));
        }
        let max = S::splat(S::reduce_max(max));
        let mut part = S::splat(0.0);
        for t in 0..tiles {
            let col = &mut cols[t * heads + h];
            let p = exp::<S>(S::sub(S::load(col), max));
            S::store(p, col);
            part = S::add(part, p);
        }
        *sum = S::reduce_add(part);
    }

    sums.resize(heads * W, 0.0);
    let mut first = 0;
    while OB >= 16 && first + 8 <= heads {
        weighted_sums::<S, 8>(embeddings, scores, tiles, heads, first, sums);
        first += 8;
    }
    while OB < 16 && first + 4 <= heads {
        weighted_sums4::<S>(embeddings, scores, tiles, heads, first, sums);
        first += 4;
    }
    while first < heads {
        weighted_sums::<S, 1>(embeddings, scores, tiles, heads, first, sums);
        first += 1;
    }

    // m = V_h (sum_j a_j n_j) / total_h + c_h per head, from the input-major values: each input
    // feature's row of a head's outputs is contiguous, so the product needs no horizontal sums.
    head_values::<FMA>(
        &block.value_t,
        &block.value.bias,
        sums,
        Some(&totals[..]),
        heads,
        m,
    );
}
