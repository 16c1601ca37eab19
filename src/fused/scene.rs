//! One scene's state and steps on the fused path (the f32 twin of `cpu::refine`): step 0 and one
//! iteration, with the same anchors, radii and retrieval as the reference.

use super::anchor::{Scratch, attend, fold_query};
use super::kernels::{W, layer_norm_row, relu};
use super::simd::Simd;
use super::tile::elu_scales;
use super::weights::FusedWeights;
use crate::cpu::refine::MIN_SCALE;
use crate::geometry::{LaneIndex, anchor, path_length, to_scene_frame};
use crate::model::ModelConfig;
use crate::scene::SceneBatch;

/// Everything one scene carries between iterations.
#[derive(Debug, Clone)]
pub struct FusedState {
    pub traj: Vec<f32>,
    pub scale: Vec<f32>,
    pub pi: Vec<f32>,
    pub edges: Vec<i32>,
    /// `[K][64]` query states.
    x: Vec<f32>,
    /// `[K][64]` score-GRU states.
    h: Vec<f32>,
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// GRU cell: gates r, z, n; writes the new state into `h`.
#[inline(always)]
fn gru<const FMA: bool>(fw: &FusedWeights, x: &[f32], h: &mut [f32]) {
    let mut gi = [0.0f32; 3 * W];
    let mut gh = [0.0f32; 3 * W];
    fw.gru_input.apply::<FMA>(x, &mut gi);
    fw.gru_hidden.apply::<FMA>(h, &mut gh);
    for j in 0..W {
        let r = sigmoid(gi[j] + gh[j]);
        let z = sigmoid(gi[W + j] + gh[W + j]);
        let n = (gi[2 * W + j] + r * gh[2 * W + j]).tanh();
        h[j] = (1.0 - z) * n + z * h[j];
    }
}

/// `(tanh(MLP_q(h + pos)) + 1) / 2`.
#[inline(always)]
fn quality<const FMA: bool>(fw: &FusedWeights, h: &[f32], pos: &[f32]) -> f32 {
    let mut input = [0.0f32; W];
    for j in 0..W {
        input[j] = h[j] + pos[j];
    }
    let mut out = [0.0f32; 1];
    fw.score_head.apply::<FMA>(&input, &mut out);
    (out[0].tanh() + 1.0) / 2.0
}

/// Step 0 for scene `s`.
#[inline(always)]
pub fn start<const FMA: bool>(
    fw: &FusedWeights,
    config: &ModelConfig,
    batch: &SceneBatch,
    s: usize,
    max_iterations: usize,
) -> (FusedState, Vec<f32>) {
    let (k, t, d) = (batch.modes, batch.steps, batch.embed_dim);
    let embed = batch.embed_of(s);
    let mut x = vec![0.0f32; k * W];
    let mut h = vec![0.0f32; k * W];
    let mut scores = Vec::with_capacity(k);
    for mode in 0..k {
        let xm = &mut x[mode * W..(mode + 1) * W];
        fw.fc_encoder
            .apply::<FMA>(&embed[mode * d..(mode + 1) * d], xm);
        let hm = &mut h[mode * W..(mode + 1) * W];
        gru::<FMA>(fw, xm, hm);
        scores.push(quality::<FMA>(fw, hm, fw.pos(0)));
    }
    let state = FusedState {
        traj: batch.traj_of(s).to_vec(),
        scale: vec![f32::NAN; k * t * 2],
        pi: vec![0.0; k],
        edges: vec![0; max_iterations * config.segments * k],
        x,
        h,
    };
    (state, scores)
}

/// Buffers of one iteration, `K` rows each.
struct Rows {
    xn: Vec<f32>,
    q: Vec<f32>,
    m: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
    own: Vec<f32>,
    u: Vec<f32>,
    hidden: Vec<f32>,
    decoder_in: Vec<f32>,
    loc: Vec<f32>,
    scale: Vec<f32>,
}

impl Rows {
    fn new(k: usize, per_segment: usize) -> Self {
        let v = |n: usize| vec![0.0f32; k * n];
        Self {
            xn: v(W),
            q: v(W),
            m: v(W),
            gi: v(3 * W),
            gh: v(3 * W),
            own: v(W),
            u: v(W),
            hidden: v(4 * W),
            decoder_in: v(W),
            loc: v(2 * per_segment),
            scale: v(2 * per_segment),
        }
    }
}

/// `out[r] = LayerNorm(x[r])` for every 64-wide row.
#[inline(always)]
fn norm_rows(x: &[f32], out: &mut [f32], norm: &crate::model::LayerNorm) {
    out.copy_from_slice(x);
    for row in out.chunks_exact_mut(W) {
        layer_norm_row(row, &norm.weight, &norm.bias);
    }
}

/// `out[r] = x[r] + pos` for every 64-wide row.
#[inline(always)]
fn add_pos(x: &[f32], pos: &[f32], out: &mut [f32]) {
    for (o, xr) in out.chunks_exact_mut(W).zip(x.chunks_exact(W)) {
        for c in 0..W {
            o[c] = xr[c] + pos[c];
        }
    }
}

/// Iteration `iteration` for agent `s`, whose scene's lane points `index` indexes; returns the
/// K new scores. Retrieval and attention run
/// per mode; every dense layer runs on all K modes at once, so its weights are read once.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn iterate<const FMA: bool, S: Simd, const OB: usize>(
    fw: &FusedWeights,
    config: &ModelConfig,
    batch: &SceneBatch,
    index: &LaneIndex,
    s: usize,
    state: &mut FusedState,
    iteration: usize,
    scratch: &mut Scratch,
) -> Vec<f32> {
    let (k, t) = (batch.modes, batch.steps);
    let (n, per_segment, heads) = (
        config.segments,
        config.steps_per_segment(),
        config.num_heads,
    );
    let pos = fw.pos(iteration + 1);
    let lanes = batch.agent_lanes(s);
    let lane_positions = &batch.lanes.positions[lanes.clone()];
    let (origin, heading) = (batch.agent_origin[s], batch.agent_heading[s]);

    // Anchors and radii come from the trajectories as they were at the iteration's start.
    let scene_trajs: Vec<Vec<[f32; 2]>> = state
        .traj
        .chunks_exact(t * 2)
        .map(|y| to_scene_frame(y, origin, heading))
        .collect();
    let radii: Vec<f32> = state
        .traj
        .chunks_exact(t * 2)
        .map(|y| config.radius(iteration, path_length(y)))
        .collect();

    let mut rows = Rows::new(k, per_segment);
    let mut qk = vec![0.0f32; heads * W];
    let mut offsets = vec![0.0f32; k * t * 2];
    let x = &mut state.x;
    for (segment, block) in fw.blocks.iter().enumerate().take(n) {
        norm_rows(x, &mut rows.xn, &block.norm1);
        block.lin_q.apply_rows::<FMA, OB>(&rows.xn, &mut rows.q);
        for mode in 0..k {
            let anchor = anchor(&scene_trajs[mode], config, segment);
            index.neighbours_into(
                lane_positions,
                anchor.position,
                radii[mode],
                lanes.start,
                &mut scratch.neighbours,
            );
            state.edges[(iteration * n + segment) * k + mode] = scratch.neighbours.len() as i32;
            fold_query(block, &rows.q[mode * W..(mode + 1) * W], heads, &mut qk);
            let m: &mut [f32; W] = match (&mut rows.m[mode * W..(mode + 1) * W]).try_into() {
                Ok(m) => m,
                Err(_) => continue,
            };
            attend::<FMA, S, OB>(block, heads, anchor, origin, &batch.lanes, &qk, scratch, m);
        }

        // Gated update, output projection, feed-forward.
        block
            .lin_ih
            .apply_rows::<FMA, OB>(&rows.m, &mut rows.gi[..k * W]);
        block
            .lin_hh
            .apply_rows::<FMA, OB>(&rows.xn, &mut rows.gh[..k * W]);
        block
            .lin_self
            .apply_rows::<FMA, OB>(&rows.xn, &mut rows.own);
        for i in 0..k * W {
            let m = rows.m[i];
            rows.u[i] = m + sigmoid(rows.gi[i] + rows.gh[i]) * (rows.own[i] - m);
        }
        block.out_proj.apply_rows::<FMA, OB>(&rows.u, &mut rows.own);
        for (xi, p) in x.iter_mut().zip(&rows.own) {
            *xi += p;
        }
        norm_rows(x, &mut rows.xn, &block.norm2);
        block
            .ff_in
            .apply_rows::<FMA, OB>(&rows.xn, &mut rows.hidden);
        relu(&mut rows.hidden);
        block
            .ff_out
            .apply_rows::<FMA, OB>(&rows.hidden, &mut rows.own);
        for (xi, p) in x.iter_mut().zip(&rows.own) {
            *xi += p;
        }

        // This segment's offsets and scales, from x + pos_embed[i + 1].
        add_pos(x, pos, &mut rows.decoder_in);
        let hidden = &mut rows.hidden[..k * W];
        fw.offset_loc
            .apply_rows::<FMA, OB>(&rows.decoder_in, hidden, &mut rows.loc);
        fw.offset_scale
            .apply_rows::<FMA, OB>(&rows.decoder_in, hidden, &mut rows.scale);
        elu_scales::<S>(&mut rows.scale, MIN_SCALE as f32);
        let width = 2 * per_segment;
        for mode in 0..k {
            let first = (mode * t + segment * per_segment) * 2;
            offsets[first..first + width]
                .copy_from_slice(&rows.loc[mode * width..(mode + 1) * width]);
            state.scale[first..first + width]
                .copy_from_slice(&rows.scale[mode * width..(mode + 1) * width]);
        }
    }

    // Logits, then the score GRU and head.
    add_pos(x, pos, &mut rows.decoder_in);
    let hidden = &mut rows.hidden[..k * W];
    fw.logit
        .apply_rows::<FMA, OB>(&rows.decoder_in, hidden, &mut state.pi);
    fw.gru_input.apply_rows::<FMA, OB>(x, &mut rows.gi);
    fw.gru_hidden.apply_rows::<FMA, OB>(&state.h, &mut rows.gh);
    for (mode, h) in state.h.chunks_exact_mut(W).enumerate() {
        let (gi, gh) = (
            &rows.gi[mode * 3 * W..(mode + 1) * 3 * W],
            &rows.gh[mode * 3 * W..(mode + 1) * 3 * W],
        );
        for j in 0..W {
            let r = sigmoid(gi[j] + gh[j]);
            let z = sigmoid(gi[W + j] + gh[W + j]);
            let nn = (gi[2 * W + j] + r * gh[2 * W + j]).tanh();
            h[j] = (1.0 - z) * nn + z * h[j];
        }
    }
    add_pos(&state.h, pos, &mut rows.decoder_in);
    let mut out = vec![0.0f32; k];
    fw.score_head
        .apply_rows::<FMA, OB>(&rows.decoder_in, hidden, &mut out);
    for (y, dy) in state.traj.iter_mut().zip(&offsets) {
        *y += dy;
    }
    out.iter().map(|v| (v.tanh() + 1.0) / 2.0).collect()
}
