//! The joint model's interaction step on the fused path (the f32 twin of `cpu::joint::interact`,
//! docs/joint.md), one world (mode k of every agent of a scene) at a time. Every dense layer runs
//! on all pairs (or all agents) of the world at once, and the exact rewrites of the lane
//! attention apply:
//! - keys are never formed: `q_h . (K_h h + b_h) = (K_h^T q_h) . h + q_h . b_h`, the last term
//!   the same for every source agent of a head, so it cancels in the softmax;
//! - values are applied once per head to the alpha-weighted mean of the pair vectors:
//!   `sum_b alpha_b (V_h h_b + c_h) = V_h (sum_b alpha_b h_b) + c_h`, the weights summing to one.
//!
//! `t*` comes from the shared `geometry::pair_geometry`, so it is decided as on every path.

use super::kernels::{W, dot_row, head_values, layer_norm_row, relu};
use super::weights::Dense;
use crate::geometry::PairGeometry;
use crate::model::{InteractionBlock, LayerNorm, Linear, PAIR_FEATURES};

/// One interaction block re-laid for the fused path.
#[derive(Debug, Clone)]
pub struct FusedInteraction {
    /// `edge_embed.0` (8 -> 64), `.1` and `.3` (64 -> 64).
    pub edge_first: Dense,
    pub edge_hidden_norm: LayerNorm,
    pub edge_second: Dense,
    pub norm: LayerNorm,
    pub lin_src: Dense,
    pub edge_norm: LayerNorm,
    pub lin_q: Dense,
    /// Key and value weights kept `[out][in]`: folded onto the query and applied to the
    /// weighted sums.
    pub key: Linear,
    pub value: Linear,
    /// The value weights input-major, `[64][64]`.
    pub value_t: Vec<f32>,
    pub lin_ih: Dense,
    pub lin_hh: Dense,
    /// `out_proj` (its bias zero).
    pub out_proj: Dense,
}

impl FusedInteraction {
    pub fn new(b: &InteractionBlock) -> Self {
        Self {
            edge_first: Dense::new(&b.edge_embed.first),
            edge_hidden_norm: b.edge_embed.norm.clone(),
            edge_second: Dense::new(&b.edge_embed.second),
            norm: b.norm.clone(),
            lin_src: Dense::new(&b.lin_src),
            edge_norm: b.edge_norm.clone(),
            lin_q: Dense::new(&b.lin_q),
            key: b.lin_k.clone(),
            value: b.lin_v.clone(),
            value_t: Dense::new(&b.lin_v).wt,
            lin_ih: Dense::new(&b.lin_ih),
            lin_hh: Dense::new(&b.lin_hh),
            out_proj: Dense::new(&b.out_proj),
        }
    }
}

/// Buffers of one scene's interaction steps, grown to the largest world seen.
#[derive(Debug, Default)]
pub struct InteractScratch {
    /// `[A][64]` each: states, normed states, source terms, queries, attention outputs, gates.
    x: Vec<f32>,
    xn: Vec<f32>,
    src: Vec<f32>,
    q: Vec<f32>,
    m: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
    /// `[P][8]` pair features, `[P][64]` hidden layer and pair vectors, P = A (A - 1).
    features: Vec<f32>,
    hidden: Vec<f32>,
    pairs: Vec<f32>,
}

fn sized(v: &mut Vec<f32>, len: usize) -> &mut [f32] {
    v.resize(len, 0.0);
    &mut v[..len]
}

/// The pair feature of docs/joint.md in f32, in the query's anchor frame (`sin`, `cos` of its
/// heading).
#[inline(always)]
pub fn pair_feature(
    g: &PairGeometry,
    (sin, cos): (f32, f32),
    first: usize,
    per_segment: usize,
) -> [f32; PAIR_FEATURES] {
    let rotate = |v: [f32; 2]| [cos * v[0] + sin * v[1], -sin * v[0] + cos * v[1]];
    let (rel, va, vb) = (
        rotate(g.relative),
        rotate(g.query_step),
        rotate(g.source_step),
    );
    [
        rel[0],
        rel[1],
        va[0],
        va[1],
        vb[0],
        vb[1],
        g.d2.sqrt(),
        (g.step - first) as f32 / per_segment as f32,
    ]
}

/// The interaction step of one world: `states` the A agents' states (rows of 64, one snapshot,
/// updated in place to `x + out_proj(g * m)`), `features(a, b)` the pair feature of query a and
/// source b; A >= 2.
#[inline(always)]
pub fn interact<const FMA: bool, const OB: usize>(
    block: &FusedInteraction,
    heads: usize,
    states: &mut [&mut [f32]],
    features: impl Fn(usize, usize) -> [f32; PAIR_FEATURES],
    scratch: &mut InteractScratch,
) {
    let agents = states.len();
    let pairs = agents * (agents - 1);
    let x = sized(&mut scratch.x, agents * W);
    for (row, state) in x.chunks_exact_mut(W).zip(states.iter()) {
        row.copy_from_slice(&state[..W]);
    }
    let xn = sized(&mut scratch.xn, agents * W);
    xn.copy_from_slice(x);
    for row in xn.chunks_exact_mut(W) {
        layer_norm_row(row, &block.norm.weight, &block.norm.bias);
    }
    let src = sized(&mut scratch.src, agents * W);
    block.lin_src.apply_rows::<FMA, OB>(xn, src);
    let q = sized(&mut scratch.q, agents * W);
    block.lin_q.apply_rows::<FMA, OB>(xn, q);

    // Pair vectors h_ab = edge_norm(edge_embed(f_ab) + lin_src(xn_b)), query-major, sources
    // ascending.
    let f = sized(&mut scratch.features, pairs * PAIR_FEATURES);
    let mut p = 0;
    for a in 0..agents {
        for b in (0..agents).filter(|&b| b != a) {
            f[p * PAIR_FEATURES..(p + 1) * PAIR_FEATURES].copy_from_slice(&features(a, b));
            p += 1;
        }
    }
    let hidden = sized(&mut scratch.hidden, pairs * W);
    block.edge_first.apply_rows::<FMA, OB>(f, hidden);
    let norm = &block.edge_hidden_norm;
    for row in hidden.chunks_exact_mut(W) {
        layer_norm_row(row, &norm.weight, &norm.bias);
        relu(row);
    }
    let h = sized(&mut scratch.pairs, pairs * W);
    block.edge_second.apply_rows::<FMA, OB>(hidden, h);
    let mut p = 0;
    for a in 0..agents {
        for b in (0..agents).filter(|&b| b != a) {
            let row = &mut h[p * W..(p + 1) * W];
            for (v, s) in row.iter_mut().zip(&src[b * W..(b + 1) * W]) {
                *v += s;
            }
            layer_norm_row(row, &block.edge_norm.weight, &block.edge_norm.bias);
            p += 1;
        }
    }

    // Attention per query agent and head, keys folded onto the query, values applied once.
    let dh = W / heads;
    let inv = 1.0 / (dh as f32).sqrt();
    let sources = agents - 1;
    let m = sized(&mut scratch.m, agents * W);
    let mut qk = [0.0f32; W];
    let mut logits = vec![0.0f32; sources];
    let mut means = vec![0.0f32; heads * W];
    for a in 0..agents {
        let qa = &q[a * W..(a + 1) * W];
        let ha = &h[a * sources * W..(a + 1) * sources * W];
        for (head, mean) in means.chunks_exact_mut(W).enumerate() {
            qk.fill(0.0);
            for d in head * dh..(head + 1) * dh {
                let kd = &block.key.weight[d * W..(d + 1) * W];
                let qd = qa[d] * inv;
                for c in 0..W {
                    qk[c] += qd * kd[c];
                }
            }
            let mut max = f32::NEG_INFINITY;
            for (l, hb) in logits.iter_mut().zip(ha.chunks_exact(W)) {
                *l = dot_row::<FMA>(&qk, hb);
                max = max.max(*l);
            }
            let mut total = 0.0f32;
            mean.fill(0.0);
            for (l, hb) in logits.iter().zip(ha.chunks_exact(W)) {
                let e = (l - max).exp();
                total += e;
                for c in 0..W {
                    mean[c] += e * hb[c];
                }
            }
            let scale = 1.0 / total;
            for v in mean.iter_mut() {
                *v *= scale;
            }
        }
        // Every head's outputs at once from the input-major values: no horizontal sums.
        let ma = &mut m[a * W..(a + 1) * W];
        head_values::<FMA>(&block.value_t, &block.value.bias, &means, None, heads, ma);
    }

    // Gated update: x + out_proj(sigmoid(lin_ih(m) + lin_hh(xn)) * m).
    let gi = sized(&mut scratch.gi, agents * W);
    block.lin_ih.apply_rows::<FMA, OB>(m, gi);
    let gh = sized(&mut scratch.gh, agents * W);
    block.lin_hh.apply_rows::<FMA, OB>(xn, gh);
    for ((g, &h), &mv) in gi.iter_mut().zip(gh.iter()).zip(m.iter()) {
        *g = mv / (1.0 + (-(*g + h)).exp());
    }
    block.out_proj.apply_rows::<FMA, OB>(gi, gh);
    for (state, update) in states.iter_mut().zip(gh.chunks_exact(W)) {
        for (v, u) in state.iter_mut().zip(update) {
            *v += u;
        }
    }
}
