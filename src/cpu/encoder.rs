//! One segment block for one mode (docs/model.md iteration step 3): encode each retrieved lane point
//! in the anchor frame, attend to them from the mode's query, and update the mode's state.

use super::ops::{add, layer_norm, linear, mlp, relu, sigmoid, widen};
use crate::geometry::{Anchor, rotate_into};
use crate::model::{HIDDEN, SegmentBlock};
use crate::scene::LanePoints;

/// Everything the block needs about one anchor: where it is, its retrieved lane points (indices
/// into `lanes`) and the agent's origin, all in the scene frame.
pub struct AnchorContext<'a> {
    pub anchor: Anchor,
    pub origin: [f32; 2],
    pub lanes: &'a LanePoints,
    pub neighbours: &'a [usize],
}

/// Embedding of one lane point j seen from the anchor:
/// `n_j = LN_b(Lin_a(ReLU(LN_a(u_0 + u_1 + u_2 + E_int + E_turn + E_tc))))`.
pub fn edge_embedding(block: &SegmentBlock, ctx: &AnchorContext, j: usize) -> Vec<f64> {
    let a = ctx.anchor.position;
    let p = ctx.lanes.positions[j];
    let v = ctx.lanes.vectors[j];
    // Differences in f32, as the official code forms them, then rotated into the anchor frame.
    let rel = [f64::from(p[0] - a[0]), f64::from(p[1] - a[1])];
    let ao = [
        f64::from(ctx.origin[0] - a[0]),
        f64::from(ctx.origin[1] - a[1]),
    ];
    let inputs = [
        rotate_into([f64::from(v[0]), f64::from(v[1])], ctx.anchor.heading),
        rotate_into(rel, ctx.anchor.heading),
        rotate_into(ao, ctx.anchor.heading),
    ];
    let mut z = vec![0.0; HIDDEN];
    for (m, f) in block.input_mlps.iter().zip(inputs) {
        z = add(&z, &mlp(m, &f));
    }
    let row = |table: &[f32], index: u8| widen(&table[usize::from(index) * HIDDEN..][..HIDDEN]);
    z = add(
        &z,
        &row(&block.intersection_embed, ctx.lanes.is_intersection[j]),
    );
    z = add(
        &z,
        &row(&block.turn_direction_embed, ctx.lanes.turn_direction[j]),
    );
    z = add(
        &z,
        &row(&block.traffic_control_embed, ctx.lanes.traffic_control[j]),
    );
    layer_norm(&block.aggr_norm_in, &mut z);
    relu(&mut z);
    let mut n = linear(&block.aggr_linear, &z);
    layer_norm(&block.aggr_norm_out, &mut n);
    n
}

/// Multi-head attention of the normalised query state `xn` over the neighbours' embeddings:
/// per head, `alpha_j = softmax_j(q . key_j / sqrt(d))`, `m = sum_j alpha_j val_j`; zero when
/// there are no neighbours.
pub fn attend(
    block: &SegmentBlock,
    num_heads: usize,
    xn: &[f64],
    embeddings: &[Vec<f64>],
) -> Vec<f64> {
    let mut m = vec![0.0; HIDDEN];
    if embeddings.is_empty() {
        return m;
    }
    let d = HIDDEN / num_heads;
    let q = linear(&block.lin_q, xn);
    let keys: Vec<Vec<f64>> = embeddings.iter().map(|n| linear(&block.lin_k, n)).collect();
    let values: Vec<Vec<f64>> = embeddings.iter().map(|n| linear(&block.lin_v, n)).collect();
    let scale = (d as f64).sqrt();
    for head in 0..num_heads {
        let channels = head * d..(head + 1) * d;
        let logits: Vec<f64> = keys
            .iter()
            .map(|k| {
                q[channels.clone()]
                    .iter()
                    .zip(&k[channels.clone()])
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
                    / scale
            })
            .collect();
        let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let weights: Vec<f64> = logits.iter().map(|l| (l - max).exp()).collect();
        let total: f64 = weights.iter().sum();
        for (w, v) in weights.iter().zip(&values) {
            for c in channels.clone() {
                m[c] += w / total * v[c];
            }
        }
    }
    m
}

/// The attention half of the block for one mode: the normalised state `xn = norm1(x)` and the
/// attention output `m` over the anchor's neighbours (what the GPU's attend kernels write).
pub fn attention(
    block: &SegmentBlock,
    num_heads: usize,
    x: &[f64],
    ctx: &AnchorContext,
) -> (Vec<f64>, Vec<f64>) {
    let embeddings: Vec<Vec<f64>> = ctx
        .neighbours
        .iter()
        .map(|&j| edge_embedding(block, ctx, j))
        .collect();
    let mut xn = x.to_vec();
    layer_norm(&block.norm1, &mut xn);
    let m = attend(block, num_heads, &xn, &embeddings);
    (xn, m)
}

/// The update half: the gated update of `x` by `m` and the feed-forward block; returns the
/// mode's new state `x`.
pub fn update(block: &SegmentBlock, x: &[f64], xn: &[f64], m: &[f64]) -> Vec<f64> {
    // Gated update: g = σ(lin_ih(m) + lin_hh(xn)), u = m + g ⊙ (lin_self(xn) - m).
    let gate_m = linear(&block.lin_ih, m);
    let gate_x = linear(&block.lin_hh, xn);
    let own = linear(&block.lin_self, xn);
    let u: Vec<f64> = (0..HIDDEN)
        .map(|c| m[c] + sigmoid(gate_m[c] + gate_x[c]) * (own[c] - m[c]))
        .collect();
    let x = add(x, &linear(&block.out_proj, &u));

    // Feed-forward block: x + mlp(norm2(x)).
    let mut xn2 = x.clone();
    layer_norm(&block.norm2, &mut xn2);
    let mut hidden = linear(&block.ff_in, &xn2);
    relu(&mut hidden);
    add(&x, &linear(&block.ff_out, &hidden))
}
