//! The model's parameters re-laid for the fused CPU path: every matrix input-major (`[in][out]`)
//! so products broadcast inputs against contiguous output rows, the two per-neighbour second
//! layers stacked into one 128 x 64 product, the biases that are constant per anchor summed, and
//! the three categorical embeddings pre-added into one 12-row table.

use super::interact::FusedInteraction;
use super::kernels::{W, layer_norm_row, matmul, matvec, relu};
use super::tile::Blocked;
use crate::model::{HIDDEN, LayerNorm, Linear, Mlp, SegmentBlock, Weights};

/// A linear layer with its weight transposed to `[inputs][outputs]`.
#[derive(Debug, Clone)]
pub struct Dense {
    pub wt: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    pub fn new(l: &Linear) -> Self {
        let mut wt = vec![0.0; l.inputs * l.outputs];
        for o in 0..l.outputs {
            for i in 0..l.inputs {
                wt[i * l.outputs + o] = l.weight[o * l.inputs + i];
            }
        }
        Self {
            wt,
            bias: l.bias.clone(),
        }
    }

    #[inline(always)]
    pub fn apply<const FMA: bool>(&self, x: &[f32], y: &mut [f32]) {
        matvec::<FMA>(&self.wt, &self.bias, x, y);
    }

    /// The layer on every row of row-major `x`.
    #[inline(always)]
    pub fn apply_rows<const FMA: bool, const OB: usize>(&self, x: &[f32], y: &mut [f32]) {
        matmul::<FMA, OB>(&self.wt, &self.bias, x, y);
    }
}

/// `Linear -> LayerNorm -> ReLU -> Linear` with transposed weights.
#[derive(Debug, Clone)]
pub struct DenseMlp {
    pub first: Dense,
    pub norm: LayerNorm,
    pub second: Dense,
}

impl DenseMlp {
    pub fn new(m: &Mlp) -> Self {
        Self {
            first: Dense::new(&m.first),
            norm: m.norm.clone(),
            second: Dense::new(&m.second),
        }
    }

    #[inline(always)]
    pub fn apply<const FMA: bool>(&self, x: &[f32], y: &mut [f32]) {
        let mut hidden = [0.0f32; W];
        self.first.apply::<FMA>(x, &mut hidden);
        layer_norm_row(&mut hidden, &self.norm.weight, &self.norm.bias);
        relu(&mut hidden);
        self.second.apply::<FMA>(&hidden, y);
    }

    /// The MLP on every row of row-major `x`; `hidden` holds `rows x 64` scratch.
    #[inline(always)]
    pub fn apply_rows<const FMA: bool, const OB: usize>(
        &self,
        x: &[f32],
        hidden: &mut [f32],
        y: &mut [f32],
    ) {
        self.first.apply_rows::<FMA, OB>(x, hidden);
        for row in hidden.chunks_exact_mut(W) {
            layer_norm_row(row, &self.norm.weight, &self.norm.bias);
            relu(row);
        }
        self.second.apply_rows::<FMA, OB>(hidden, y);
    }
}

/// Number of (intersection, turn, traffic-control) combinations.
pub const CATEGORIES: usize = 2 * 3 * 2;

/// Row of the categorical table for a lane point's flags.
#[inline(always)]
pub fn category(is_intersection: u8, turn: u8, traffic_control: u8) -> usize {
    (usize::from(is_intersection) * 3 + usize::from(turn)) * 2 + usize::from(traffic_control)
}

/// A per-neighbour first layer `h = w0 x + w1 y + b` (2 -> 64) with its LayerNorm, re-laid so the
/// norm needs no stored `h`: the mean over features is `m0 x + m1 y + mb`, so the centred
/// `h - mean = u x + v y + d` comes straight from centred weights (`u = w0 - m0`, ...), and the
/// normed output is `inv (ug x + vg y + dg) + beta` with `ug = u * gamma`, ... per feature.
#[derive(Debug, Clone)]
pub struct EdgeFirst {
    /// `[64]` each: centred weights and bias.
    pub u: Vec<f32>,
    pub v: Vec<f32>,
    pub d: Vec<f32>,
    /// `[64]` each: the centred weights and bias times the norm's gamma.
    pub ug: Vec<f32>,
    pub vg: Vec<f32>,
    pub dg: Vec<f32>,
    /// The norm's beta.
    pub beta: Vec<f32>,
}

impl EdgeFirst {
    fn new(layer: &Linear, norm: &LayerNorm) -> Self {
        let column = |i: usize| -> Vec<f64> {
            (0..layer.outputs)
                .map(|c| f64::from(layer.weight[c * layer.inputs + i]))
                .collect()
        };
        let bias: Vec<f64> = layer.bias.iter().map(|&b| f64::from(b)).collect();
        let centred = |x: Vec<f64>| -> Vec<f64> {
            let mean = x.iter().sum::<f64>() / x.len().max(1) as f64;
            x.iter().map(|v| v - mean).collect()
        };
        let (u, v, d) = (centred(column(0)), centred(column(1)), centred(bias));
        let f32s = |x: &[f64]| -> Vec<f32> { x.iter().map(|&v| v as f32).collect() };
        let scaled = |x: &[f64]| -> Vec<f32> {
            x.iter()
                .zip(&norm.weight)
                .map(|(v, &g)| (v * f64::from(g)) as f32)
                .collect()
        };
        Self {
            ug: scaled(&u),
            vg: scaled(&v),
            dg: scaled(&d),
            u: f32s(&u),
            v: f32s(&v),
            d: f32s(&d),
            beta: norm.bias.clone(),
        }
    }
}

/// One segment block.
#[derive(Debug, Clone)]
pub struct FusedBlock {
    /// First layers (2 -> 64) with their norms of the lane-vector and point-minus-anchor MLPs.
    pub edge_first: [EdgeFirst; 2],
    /// `[140][64]`: rows 0..64 the lane-vector MLP's second layer, 64..128 the point MLP's,
    /// 128..140 the sums of the three categorical embeddings indexed by `category`.
    pub edge_second: Blocked,
    /// Sum of the two second-layer biases.
    pub edge_bias: Vec<f32>,
    /// The origin-minus-anchor MLP, evaluated once per anchor.
    pub origin_mlp: DenseMlp,
    pub aggr_norm_in: LayerNorm,
    pub aggr: Blocked,
    pub aggr_bias: Vec<f32>,
    pub aggr_norm_out: LayerNorm,
    pub norm1: LayerNorm,
    pub lin_q: Dense,
    /// Key and value weights kept `[out][in]`: attention folds them onto the query and the
    /// weighted neighbour sum instead of applying them per neighbour.
    pub key: Linear,
    pub value: Linear,
    /// The value weights input-major, `[64][64]`, for the per-head product with the sums.
    pub value_t: Vec<f32>,
    pub lin_self: Dense,
    pub lin_ih: Dense,
    pub lin_hh: Dense,
    pub out_proj: Dense,
    pub norm2: LayerNorm,
    pub ff_in: Dense,
    pub ff_out: Dense,
}

impl FusedBlock {
    fn new(b: &SegmentBlock) -> Self {
        let [m0, m1, m2] = &b.input_mlps;
        let (s0, s1) = (Dense::new(&m0.second), Dense::new(&m1.second));
        let mut edge_second = s0.wt.clone();
        edge_second.extend_from_slice(&s1.wt);
        let edge_bias = m0
            .second
            .bias
            .iter()
            .zip(&m1.second.bias)
            .map(|(a, b)| a + b)
            .collect();
        let mut categorical = vec![0.0; CATEGORIES * HIDDEN];
        for i in 0..2u8 {
            for t in 0..3u8 {
                for c in 0..2u8 {
                    let row = &mut categorical[category(i, t, c) * HIDDEN..][..HIDDEN];
                    for (j, v) in row.iter_mut().enumerate() {
                        *v = b.intersection_embed[usize::from(i) * HIDDEN + j]
                            + b.turn_direction_embed[usize::from(t) * HIDDEN + j]
                            + b.traffic_control_embed[usize::from(c) * HIDDEN + j];
                    }
                }
            }
        }
        edge_second.extend_from_slice(&categorical);
        Self {
            edge_first: [
                EdgeFirst::new(&m0.first, &m0.norm),
                EdgeFirst::new(&m1.first, &m1.norm),
            ],
            edge_second: Blocked::new(&edge_second, 2 * HIDDEN + CATEGORIES),
            edge_bias,
            origin_mlp: DenseMlp::new(m2),
            aggr_norm_in: b.aggr_norm_in.clone(),
            aggr: Blocked::new(&Dense::new(&b.aggr_linear).wt, HIDDEN),
            aggr_bias: b.aggr_linear.bias.clone(),
            aggr_norm_out: b.aggr_norm_out.clone(),
            norm1: b.norm1.clone(),
            lin_q: Dense::new(&b.lin_q),
            key: b.lin_k.clone(),
            value: b.lin_v.clone(),
            value_t: Dense::new(&b.lin_v).wt,
            lin_self: Dense::new(&b.lin_self),
            lin_ih: Dense::new(&b.lin_ih),
            lin_hh: Dense::new(&b.lin_hh),
            out_proj: Dense::new(&b.out_proj),
            norm2: b.norm2.clone(),
            ff_in: Dense::new(&b.ff_in),
            ff_out: Dense::new(&b.ff_out),
        }
    }
}

/// Every parameter, re-laid.
#[derive(Debug, Clone)]
pub struct FusedWeights {
    pub fc_encoder: Dense,
    pub pos_embed: Vec<f32>,
    pub blocks: Vec<FusedBlock>,
    pub offset_loc: DenseMlp,
    pub offset_scale: DenseMlp,
    pub logit: DenseMlp,
    /// GRU input and hidden products, `[64][192]` each (gates r, z, n).
    pub gru_input: Dense,
    pub gru_hidden: Dense,
    pub score_head: DenseMlp,
    /// The joint model's interaction blocks (empty for official weights).
    pub interaction: Vec<FusedInteraction>,
}

impl FusedWeights {
    pub fn new(w: &Weights) -> Self {
        Self {
            fc_encoder: Dense::new(&w.fc_encoder),
            pos_embed: w.pos_embed.clone(),
            blocks: w.blocks.iter().map(FusedBlock::new).collect(),
            offset_loc: DenseMlp::new(&w.offset_loc),
            offset_scale: DenseMlp::new(&w.offset_scale),
            logit: DenseMlp::new(&w.logit),
            gru_input: Dense::new(&w.score_gru.input),
            gru_hidden: Dense::new(&w.score_gru.hidden),
            score_head: DenseMlp::new(&w.score_head),
            interaction: w.interaction.iter().map(FusedInteraction::new).collect(),
        }
    }

    /// Row `index` of `pos_embed`.
    pub fn pos(&self, index: usize) -> &[f32] {
        &self.pos_embed[index * HIDDEN..(index + 1) * HIDDEN]
    }
}
