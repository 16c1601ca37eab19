//! Encoding and attention for one anchor, fused over tiles of neighbours (the CPU twin of
//! `cpu::encoder::{edge_embedding, attend}`): each tile's embeddings are built in cache, scored
//! against the key-folded query, and folded into a running softmax, so no per-neighbour tensor
//! outlives its tile.
//!
//! Two exact rewrites cut the per-neighbour work in half. Keys are never formed:
//! `q_h . (K_h n + b_h) = (K_h^T q_h) . n + q_h . b_h`, and the last term is the same for every
//! neighbour of a head, so it cancels in the softmax. Values are applied after the sum:
//! `sum_j a_j (V_h n_j + c_h) = V_h (sum_j a_j n_j) + c_h` because the weights sum to one.
//! The origin-minus-anchor input MLP is the same for every neighbour and runs once per anchor.

use super::kernels::{W, dot_row, gemm_rows, layer_norm_row, relu};
use super::weights::{FusedBlock, category};
use crate::cpu::geometry::Anchor;
use crate::scene::LanePoints;

/// Neighbours per tile.
pub const TILE: usize = 32;

/// Per-thread buffers reused across anchors.
pub struct Scratch {
    features: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    logits: Vec<f32>,
    running_max: Vec<f32>,
    total: Vec<f32>,
    acc: Vec<f32>,
    pub neighbours: Vec<u32>,
}

impl Scratch {
    pub fn new(heads: usize) -> Self {
        Self {
            features: vec![0.0; TILE * 2 * W],
            z: vec![0.0; TILE * W],
            n: vec![0.0; TILE * W],
            logits: vec![0.0; TILE * heads],
            running_max: vec![0.0; heads],
            total: vec![0.0; heads],
            acc: vec![0.0; heads * W],
            neighbours: Vec::new(),
        }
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

/// The attention output `m` for one anchor, or zeros when it has no neighbours.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn attend<const FMA: bool>(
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
    let neighbours = std::mem::take(&mut scratch.neighbours);
    if neighbours.is_empty() {
        scratch.neighbours = neighbours;
        return;
    }
    let (sin, cos) = anchor.heading.sin_cos();
    let a = anchor.position;

    // Per-anchor constant: both second-layer biases plus the origin-minus-anchor MLP.
    let mut base = [0.0f32; W];
    let ao = rotate([origin[0] - a[0], origin[1] - a[1]], sin, cos);
    block.origin_mlp.apply::<FMA>(&ao, &mut base);
    for (b, e) in base.iter_mut().zip(&block.edge_bias) {
        *b += e;
    }

    let Scratch { features, z, n, logits, running_max, total, acc, .. } = scratch;
    running_max.fill(f32::NEG_INFINITY);
    total.fill(0.0);
    acc.fill(0.0);
    for tile in neighbours.chunks(TILE) {
        let rows = tile.len();
        for (r, &j) in tile.iter().enumerate() {
            let j = j as usize;
            let p = lanes.positions[j];
            let inputs = [rotate(lanes.vectors[j], sin, cos), rotate([p[0] - a[0], p[1] - a[1]], sin, cos)];
            for (c, f) in inputs.iter().enumerate() {
                let out = &mut features[(r * 2 + c) * W..(r * 2 + c + 1) * W];
                block.edge_first[c].apply::<FMA>(f, out);
                layer_norm_row(out, &block.edge_norm[c].weight, &block.edge_norm[c].bias);
                relu(out);
            }
            let cat = category(lanes.is_intersection[j], lanes.turn_direction[j], lanes.traffic_control[j]);
            let table = &block.categorical[cat * W..(cat + 1) * W];
            for (zc, (b, t)) in z[r * W..(r + 1) * W].iter_mut().zip(base.iter().zip(table)) {
                *zc = b + t;
            }
        }
        gemm_rows::<FMA>(features, 2 * W, &block.edge_second, &mut z[..rows * W]);
        for r in 0..rows {
            let row = &mut z[r * W..(r + 1) * W];
            layer_norm_row(row, &block.aggr_norm_in.weight, &block.aggr_norm_in.bias);
            relu(row);
            n[r * W..(r + 1) * W].copy_from_slice(&block.aggr.bias);
        }
        gemm_rows::<FMA>(z, W, &block.aggr.wt, &mut n[..rows * W]);
        for r in 0..rows {
            layer_norm_row(&mut n[r * W..(r + 1) * W], &block.aggr_norm_out.weight, &block.aggr_norm_out.bias);
        }

        // Scores, then the running softmax per head.
        for r in 0..rows {
            let nr = &n[r * W..(r + 1) * W];
            for h in 0..heads {
                let qh = &qk[h * W..(h + 1) * W];
                logits[r * heads + h] = dot_row::<FMA>(nr, qh);
            }
        }
        for h in 0..heads {
            let tile_max = (0..rows).map(|r| logits[r * heads + h]).fold(f32::NEG_INFINITY, f32::max);
            let new_max = running_max[h].max(tile_max);
            let correction = (running_max[h] - new_max).exp();
            total[h] *= correction;
            let acc_h = &mut acc[h * W..(h + 1) * W];
            for v in acc_h.iter_mut() {
                *v *= correction;
            }
            for r in 0..rows {
                let p = (logits[r * heads + h] - new_max).exp();
                total[h] += p;
                for (v, x) in acc_h.iter_mut().zip(&n[r * W..(r + 1) * W]) {
                    *v += p * x;
                }
            }
            running_max[h] = new_max;
        }
    }

    // m = V_h (sum_j a_j n_j) + c_h per head.
    let dh = W / heads;
    for h in 0..heads {
        let acc_h = &acc[h * W..(h + 1) * W];
        let inv = 1.0 / total[h];
        for d in h * dh..(h + 1) * dh {
            let vd = &block.value.weight[d * W..(d + 1) * W];
            m[d] = block.value.bias[d] + inv * dot_row::<FMA>(vd, acc_h);
        }
    }
    scratch.neighbours = neighbours;
}
