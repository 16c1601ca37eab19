//! Encoding and attention for one anchor (the CPU twin of `cpu::encoder::{edge_embedding,
//! attend}`), over tiles of neighbours stored feature-major (`tile.rs`).
//!
//! Pass 1 builds each tile's embeddings `n_j` and per-head scores; the softmax then runs over all
//! scores of the anchor; pass 2 sums `alpha_j n_j` per head. Exact rewrites halve the work:
//! - keys are never formed: `q_h . (K_h n + b_h) = (K_h^T q_h) . n + q_h . b_h`, and the last
//!   term is the same for every neighbour of a head, so it cancels in the softmax;
//! - values are applied after the sum: `sum_j a_j (V_h n_j + c_h) = V_h (sum_j a_j n_j) + c_h`,
//!   the weights summing to one;
//! - the origin-minus-anchor MLP and both second-layer biases are per-anchor constants, and the
//!   categorical embeddings enter the stacked second-layer product as a one-hot input.

use super::interact::InteractScratch;
use super::kernels::{W, dot_row};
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

/// The inputs of one tile: the two first layers (with their norms) and the one-hot categories,
/// into `features` `[EDGE_INPUTS][TILE]`.
#[inline(always)]
fn tile_inputs<S: Simd>(
    block: &FusedBlock,
    tile: &[u32],
    anchor: [f32; 2],
    (sin, cos): (f32, f32),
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
    for (r, &j) in tile.iter().enumerate() {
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

/// Pass 1 over the anchor's `tiles`: embeddings into `embeddings`, per-head scores into `scores`
/// (padding slots get -inf, so they weigh nothing). Stage by stage over all tiles, so the tile
/// products can serve several tiles per weight read.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn encode_tiles<S: Simd, const OB: usize>(
    block: &FusedBlock,
    neighbours: &[u32],
    anchor: [f32; 2],
    rotation: (f32, f32),
    base: &[f32; W],
    lanes: &LanePoints,
    qk: &[f32],
    features: &mut [f32],
    z: &mut [f32],
    embeddings: &mut [f32],
    scores: &mut [f32],
) {
    let tiles = neighbours.len().div_ceil(TILE);
    let heads = qk.len() / W;
    for ((tile, f), zt) in neighbours
        .chunks(TILE)
        .zip(features.chunks_exact_mut(EDGE_INPUTS * TILE))
        .zip(z.chunks_exact_mut(W * TILE))
    {
        tile_inputs::<S>(block, tile, anchor, rotation, lanes, f);
        fill_columns::<S>(zt, base);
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

    for ((t, e), out) in embeddings
        .chunks_exact_mut(W * TILE)
        .enumerate()
        .zip(scores.chunks_exact_mut(heads * TILE))
        .take(tiles)
    {
        let stats = layer_norm_stats::<S>(e);
        let mut padding = [0.0f32; TILE];
        padding[(neighbours.len() - t * TILE).min(TILE)..].fill(f32::NEG_INFINITY);
        let padding = S::load(&padding);
        let (cols, out) = (columns_mut(e), columns_mut(out));
        let mut first = 0;
        while first + 8 <= heads {
            tile_scores::<S, 8>(
                cols,
                &block.aggr_norm_out,
                stats,
                first == 0,
                qk,
                first,
                padding,
                out,
            );
            first += 8;
        }
        while first < heads {
            tile_scores::<S, 1>(
                cols,
                &block.aggr_norm_out,
                stats,
                first == 0,
                qk,
                first,
                padding,
                out,
            );
            first += 1;
        }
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

/// The attention output `m` of one anchor over `scratch.neighbours`; zeros when there are none.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn attend<const FMA: bool, S: Simd, const OB: usize>(
    block: &FusedBlock,
    heads: usize,
    anchor: Anchor,
    origin: [f32; 2],
    lanes: &LanePoints,
    qk: &[f32],
    scratch: &mut Scratch,
    m: &mut [f32; W],
) {
    m.fill(0.0);
    let Scratch {
        features,
        z,
        embeddings,
        scores,
        sums,
        totals,
        neighbours,
        ..
    } = scratch;
    if neighbours.is_empty() {
        return;
    }
    let tiles = neighbours.len().div_ceil(TILE);
    features.resize(tiles * EDGE_INPUTS * TILE, 0.0);
    z.resize(tiles * W * TILE, 0.0);
    embeddings.resize(tiles * W * TILE, 0.0);
    scores.resize(tiles * heads * TILE, 0.0);
    let rotation = anchor.heading.sin_cos();
    let a = anchor.position;

    let mut base = [0.0f32; W];
    let ao = rotate([origin[0] - a[0], origin[1] - a[1]], rotation.0, rotation.1);
    block.origin_mlp.apply::<FMA>(&ao, &mut base);
    for (b, e) in base.iter_mut().zip(&block.edge_bias) {
        *b += e;
    }
    encode_tiles::<S, OB>(
        block, neighbours, a, rotation, &base, lanes, qk, features, z, embeddings, scores,
    );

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
    while first + 8 <= heads {
        weighted_sums::<S, 8>(embeddings, scores, tiles, heads, first, sums);
        first += 8;
    }
    while first < heads {
        weighted_sums::<S, 1>(embeddings, scores, tiles, heads, first, sums);
        first += 1;
    }

    // m = V_h (sum_j a_j n_j) + c_h per head.
    let dh = W / heads;
    for h in 0..heads {
        let inv = 1.0 / totals[h];
        for d in h * dh..(h + 1) * dh {
            let vd = &block.value.weight[d * W..(d + 1) * W];
            m[d] = block.value.bias[d] + inv * dot_row::<FMA>(vd, &sums[h * W..(h + 1) * W]);
        }
    }
}
