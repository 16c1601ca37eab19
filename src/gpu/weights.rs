//! The model's parameters laid out for the kernels. Two buffers:
//! - `main`: every parameter once, each tensor starting on a 4-word boundary. A Linear with a
//!   multiple of 4 inputs is stored in input quads (`[in / 4][out][4]`: output o reads 4 inputs
//!   with one vec4 load, and the lanes of a workgroup, one per output, read consecutive vec4s);
//!   one with other input counts (the 2-input lane MLPs, the embedding compressor) transposed
//!   (`[in][out]`); `lin_k` row-major, because the attention kernel folds the query into it
//!   column by column;
//! - `neighbour`: per segment block, the parameters applied to every retrieved lane point, in the
//!   order and `vec4` layout `attend.wgsl` reads them, one 256-byte-aligned region per block.
//!
//! Offsets are in f32 words and travel to the kernels in their params structs.

use bytemuck::{Pod, Zeroable};

use crate::model::{HIDDEN, LayerNorm, Linear, Mlp, Weights};

/// A Linear in `main`: weight at `w` (input quads, or transposed when `inputs % 4 != 0`), bias
/// at `b`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct LinearAt {
    /// Offset of the weight, words (a multiple of 4).
    pub w: u32,
    /// Offset of the bias, words.
    pub b: u32,
    pub inputs: u32,
    pub outputs: u32,
}

/// A LayerNorm in `main`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct NormAt {
    /// Offset of gamma, words.
    pub g: u32,
    /// Offset of beta, words.
    pub b: u32,
    pub _pad: [u32; 2],
}

/// `Linear -> LayerNorm -> ReLU -> Linear` in `main`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct MlpAt {
    pub first: LinearAt,
    pub norm: NormAt,
    pub second: LinearAt,
}

/// A block's lane-point embedding in `main`, as the attention kernels' params carry it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct LaneEmbedAt {
    /// `lane_embed.module_list.2` (origin minus anchor), evaluated once per anchor.
    pub origin_mlp: MlpAt,
    /// Second-layer biases of `module_list.0` and `.1` (folded into the per-anchor base).
    pub lane_bias: [u32; 2],
}

/// A block's query side of the attention in `main`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct AttentionAt {
    pub norm1: NormAt,
    pub lin_q: LinearAt,
    /// `lin_k` row-major (`[out][in]`) at `.w`.
    pub lin_k: LinearAt,
    pub lin_v: LinearAt,
}

/// A block's gated update and feed-forward in `main` (`norm1` again: the update normalises the
/// state as the attention did).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct UpdateAt {
    pub norm1: NormAt,
    pub lin_self: LinearAt,
    pub lin_ih: LinearAt,
    pub lin_hh: LinearAt,
    pub out_proj: LinearAt,
    pub norm2: NormAt,
    pub ff_in: LinearAt,
    pub ff_out: LinearAt,
}

/// Where one segment block's parameters are in `main`.
#[derive(Debug, Clone, Copy, Default)]
pub struct BlockAt {
    pub lane_embed: LaneEmbedAt,
    pub attention: AttentionAt,
    pub update: UpdateAt,
}

/// One interaction block of the joint model in `main` (docs/joint.md), as interact.wgsl's
/// params carry it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct InteractionAt {
    pub norm: NormAt,
    pub lin_src: LinearAt,
    /// `edge_embed.{0,1,3}`.
    pub edge: MlpAt,
    pub edge_norm: NormAt,
    pub lin_q: LinearAt,
    /// `lin_k` row-major (`[out][in]`) at `.w`: the kernel folds the query into it.
    pub lin_k: LinearAt,
    pub lin_v: LinearAt,
    pub lin_ih: LinearAt,
    pub lin_hh: LinearAt,
    /// `out_proj` (its bias zero).
    pub out_proj: LinearAt,
}

/// The quality-score GRU step and head in `main` (initial score and every iteration's).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct QualityAt {
    /// GRU input and hidden products, `[3H]` outputs each (gates r, z, n).
    pub gru_input: LinearAt,
    pub gru_hidden: LinearAt,
    pub score: MlpAt,
}

/// Where the parameters shared by all segments are in `main`.
#[derive(Debug, Clone, Copy, Default)]
pub struct SharedAt {
    pub fc_encoder: LinearAt,
    /// `pos_embed` rows, `[I + 1][H]`.
    pub pos_embed: u32,
    pub offset_loc: MlpAt,
    pub offset_scale: MlpAt,
    pub logit: MlpAt,
    pub quality: QualityAt,
}

/// One block's neighbour region, in the order `attend.wgsl` reads it: each part's WGSL constant
/// (its vec4 offset, declared by the generated prelude, `prelude.rs`) and its vec4s. The two
/// lane-point input layers (W^T rows x, y; bias; LN gamma; LN beta), their second layers
/// (W^T), the three categorical tables, the aggregation LayerNorm, Linear (W^T) and LayerNorm.
pub const NEIGHBOUR_REGION: [(&str, usize); 13] = [
    ("IN0", 80),
    ("IN1", 80),
    ("SECOND0", 1024),
    ("SECOND1", 1024),
    ("E_INT", 32),
    ("E_TURN", 48),
    ("E_TC", 32),
    ("AGG_G", 16),
    ("AGG_B", 16),
    ("AGG_W", 1024),
    ("AGG_BIAS", 16),
    ("OUT_G", 16),
    ("OUT_B", 16),
];

/// vec4s in one block's neighbour region.
pub const NEIGHBOUR_VEC4: usize = {
    let mut total = 0;
    let mut i = 0;
    while i < NEIGHBOUR_REGION.len() {
        total += NEIGHBOUR_REGION[i].1;
        i += 1;
    }
    total
};

/// Words in one block's neighbour region.
pub const NEIGHBOUR_WORDS: usize = NEIGHBOUR_VEC4 * 4;

/// Byte stride between neighbour regions (uniform offsets must be 256-byte aligned).
pub const NEIGHBOUR_STRIDE_BYTES: u64 = (NEIGHBOUR_WORDS as u64 * 4).div_ceil(256) * 256;

/// Both buffers' contents and the offsets into them.
pub struct PackedWeights {
    pub main: Vec<f32>,
    pub neighbour: Vec<f32>,
    pub shared: SharedAt,
    pub blocks: Vec<BlockAt>,
    /// The joint model's interaction blocks (none for official weights), packed after every
    /// official parameter.
    pub interaction: Vec<InteractionAt>,
}

struct Packer {
    data: Vec<f32>,
}

impl Packer {
    fn at(&self) -> u32 {
        self.data.len() as u32
    }

    fn raw(&mut self, values: &[f32]) -> u32 {
        self.data.resize(self.data.len().next_multiple_of(4), 0.0);
        let at = self.at();
        self.data.extend_from_slice(values);
        at
    }

    /// `[in / 4][out][4]`: for each quad of inputs, every output's four weights together (what
    /// a vec4 load per output reads), when the input count is a multiple of 4; else
    /// `input_major`.
    fn input_quads(&mut self, l: &Linear) -> LinearAt {
        if l.inputs % 4 != 0 {
            return self.input_major(l);
        }
        let mut quads = Vec::with_capacity(l.weight.len());
        for i4 in 0..l.inputs / 4 {
            for o in 0..l.outputs {
                quads.extend_from_slice(&l.weight[o * l.inputs + 4 * i4..][..4]);
            }
        }
        let w = self.raw(&quads);
        self.linear_at(w, l)
    }

    /// `[in][out]`: the weight matrix transposed, outputs contiguous for each input.
    fn input_major(&mut self, l: &Linear) -> LinearAt {
        let w = self.raw(&transpose(l));
        self.linear_at(w, l)
    }

    /// The layer with weights at `w` and its bias appended.
    fn linear_at(&mut self, w: u32, l: &Linear) -> LinearAt {
        let b = self.raw(&l.bias);
        LinearAt {
            w,
            b,
            inputs: l.inputs as u32,
            outputs: l.outputs as u32,
        }
    }

    /// `[out][in]`, as the weights are stored.
    fn row_major(&mut self, l: &Linear) -> LinearAt {
        let w = self.raw(&l.weight);
        self.linear_at(w, l)
    }

    fn norm(&mut self, n: &LayerNorm) -> NormAt {
        let g = self.raw(&n.weight);
        let b = self.raw(&n.bias);
        NormAt { g, b, _pad: [0; 2] }
    }

    fn mlp(&mut self, m: &Mlp) -> MlpAt {
        MlpAt {
            first: self.input_quads(&m.first),
            norm: self.norm(&m.norm),
            second: self.input_quads(&m.second),
        }
    }
}

/// `W^T` of a Linear, `[inputs][outputs]`.
fn transpose(l: &Linear) -> Vec<f32> {
    (0..l.inputs)
        .flat_map(|i| (0..l.outputs).map(move |o| l.weight[o * l.inputs + i]))
        .collect()
}

/// One block's neighbour region, the parts of `NEIGHBOUR_REGION` in its order.
fn neighbour_region(block: &crate::model::SegmentBlock) -> Vec<f32> {
    let input_layer = |m: &Mlp| {
        let mut part = transpose(&m.first); // [2][64]
        part.extend(&m.first.bias);
        part.extend(&m.norm.weight);
        part.extend(&m.norm.bias);
        part
    };
    let [m0, m1] = [&block.input_mlps[0], &block.input_mlps[1]];
    let parts: [Vec<f32>; NEIGHBOUR_REGION.len()] = [
        input_layer(m0),
        input_layer(m1),
        transpose(&m0.second), // [64][64]
        transpose(&m1.second),
        block.intersection_embed.clone(),
        block.turn_direction_embed.clone(),
        block.traffic_control_embed.clone(),
        block.aggr_norm_in.weight.clone(),
        block.aggr_norm_in.bias.clone(),
        transpose(&block.aggr_linear),
        block.aggr_linear.bias.clone(),
        block.aggr_norm_out.weight.clone(),
        block.aggr_norm_out.bias.clone(),
    ];
    let mut r = Vec::with_capacity(NEIGHBOUR_STRIDE_BYTES as usize / 4);
    for (part, (name, vec4s)) in parts.iter().zip(NEIGHBOUR_REGION) {
        debug_assert_eq!(part.len(), 4 * vec4s, "neighbour region part {name}");
        r.extend(part);
    }
    debug_assert_eq!(r.len(), NEIGHBOUR_WORDS);
    r.resize(NEIGHBOUR_STRIDE_BYTES as usize / 4, 0.0);
    r
}

impl PackedWeights {
    pub fn new(weights: &Weights) -> Self {
        let mut p = Packer { data: Vec::new() };
        let fc_encoder = p.input_major(&weights.fc_encoder);
        let pos_embed = p.raw(&weights.pos_embed);
        let blocks = weights
            .blocks
            .iter()
            .map(|b| {
                // Packed in this order (the layout the kernels read).
                let lane_embed = LaneEmbedAt {
                    origin_mlp: p.mlp(&b.input_mlps[2]),
                    lane_bias: [
                        p.raw(&b.input_mlps[0].second.bias),
                        p.raw(&b.input_mlps[1].second.bias),
                    ],
                };
                let attention = AttentionAt {
                    norm1: p.norm(&b.norm1),
                    lin_q: p.input_quads(&b.lin_q),
                    lin_k: p.row_major(&b.lin_k),
                    lin_v: p.input_quads(&b.lin_v),
                };
                let update = UpdateAt {
                    norm1: attention.norm1,
                    lin_self: p.input_quads(&b.lin_self),
                    lin_ih: p.input_quads(&b.lin_ih),
                    lin_hh: p.input_quads(&b.lin_hh),
                    out_proj: p.input_quads(&b.out_proj),
                    norm2: p.norm(&b.norm2),
                    ff_in: p.input_quads(&b.ff_in),
                    ff_out: p.input_quads(&b.ff_out),
                };
                BlockAt {
                    lane_embed,
                    attention,
                    update,
                }
            })
            .collect();
        let shared = SharedAt {
            fc_encoder,
            pos_embed,
            offset_loc: p.mlp(&weights.offset_loc),
            offset_scale: p.mlp(&weights.offset_scale),
            logit: p.mlp(&weights.logit),
            quality: QualityAt {
                gru_input: p.input_quads(&weights.score_gru.input),
                gru_hidden: p.input_quads(&weights.score_gru.hidden),
                score: p.mlp(&weights.score_head),
            },
        };
        let interaction = weights
            .interaction
            .iter()
            .map(|b| InteractionAt {
                norm: p.norm(&b.norm),
                lin_src: p.input_quads(&b.lin_src),
                edge: p.mlp(&b.edge_embed),
                edge_norm: p.norm(&b.edge_norm),
                lin_q: p.input_quads(&b.lin_q),
                lin_k: p.row_major(&b.lin_k),
                lin_v: p.input_quads(&b.lin_v),
                lin_ih: p.input_quads(&b.lin_ih),
                lin_hh: p.input_quads(&b.lin_hh),
                out_proj: p.input_quads(&b.out_proj),
            })
            .collect();
        let neighbour = weights.blocks.iter().flat_map(neighbour_region).collect();
        debug_assert_eq!(HIDDEN, 64);
        Self {
            main: p.data,
            neighbour,
            shared,
            blocks,
            interaction,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelConfig;

    #[test]
    fn transposed_linear_reads_back_by_input_then_output() {
        let mut p = Packer { data: vec![9.0] };
        let l = Linear {
            inputs: 2,
            outputs: 3,
            weight: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            bias: vec![7.0, 8.0, 9.0],
        };
        let at = p.input_quads(&l);
        assert_eq!(at.w, 4, "tensors start on 4-word boundaries");
        // W^T[i][o] = W[o][i]
        assert_eq!(&p.data[4..10], &[1.0, 3.0, 5.0, 2.0, 4.0, 6.0]);
        assert_eq!(&p.data[at.b as usize..], &[7.0, 8.0, 9.0]);
    }

    #[test]
    fn quad_layout_groups_four_inputs_per_output() {
        let mut p = Packer { data: Vec::new() };
        // 8 inputs, 2 outputs: W[o][i] = 10 o + i.
        let l = Linear {
            inputs: 8,
            outputs: 2,
            weight: (0..2)
                .flat_map(|o| (0..8).map(move |i| (10 * o + i) as f32))
                .collect(),
            bias: vec![0.0; 2],
        };
        let at = p.input_quads(&l);
        let w = &p.data[at.w as usize..][..16];
        // [i4][o][4]: quad 0 of output 0, quad 0 of output 1, quad 1 of output 0, ...
        assert_eq!(&w[..4], &[0.0, 1.0, 2.0, 3.0]);
        assert_eq!(&w[4..8], &[10.0, 11.0, 12.0, 13.0]);
        assert_eq!(&w[8..12], &[4.0, 5.0, 6.0, 7.0]);
    }

    #[test]
    fn neighbour_regions_are_aligned_and_sized() {
        let config = ModelConfig {
            embed_dim: 16,
            segments: 3,
            future_steps: 12,
            iterations: 2,
            num_heads: 8,
            r_lo: 2.0,
            r_hi: 10.0,
            radius_decay: 0.8,
            num_modes: None,
        };
        let packed = PackedWeights::new(&Weights::zeros(config));
        assert_eq!(NEIGHBOUR_STRIDE_BYTES % 256, 0);
        assert_eq!(
            packed.neighbour.len() * 4,
            3 * NEIGHBOUR_STRIDE_BYTES as usize
        );
        assert_eq!(packed.blocks.len(), 3);
    }
}
