//! One scene's state and steps on the fused path (the f32 twin of `cpu::refine`): step 0 and one
//! iteration, with the same anchors, radii and retrieval as the reference.

use super::anchor::{Scratch, attend, fold_query};
use super::kernels::{W, layer_norm_row, relu};
use super::simd::Simd;
use super::weights::FusedWeights;
use crate::cpu::geometry::{anchor, neighbours_into, path_length, to_scene_frame};
use crate::cpu::refine::MIN_SCALE;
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

#[inline(always)]
fn elu(x: f32) -> f32 {
    if x > 0.0 { x } else { x.exp_m1() }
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
        fw.fc_encoder.apply::<FMA>(&embed[mode * d..(mode + 1) * d], xm);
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

/// Iteration `iteration` for scene `s`; returns the K new scores.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn iterate<const FMA: bool, S: Simd, const OB: usize>(
    fw: &FusedWeights,
    config: &ModelConfig,
    batch: &SceneBatch,
    s: usize,
    state: &mut FusedState,
    iteration: usize,
    scratch: &mut Scratch,
) -> Vec<f32> {
    let (k, t) = (batch.modes, batch.steps);
    let (n, per_segment, heads) = (config.segments, config.steps_per_segment(), config.num_heads);
    let pos = fw.pos(iteration + 1);
    let lanes = batch.lane_range(s);
    let lane_positions = &batch.lanes.positions[lanes.clone()];
    let (origin, heading) = (batch.agent_origin[s], batch.agent_heading[s]);

    let mut offsets = vec![0.0f32; k * t * 2];
    let mut scores = Vec::with_capacity(k);
    let mut qk = vec![0.0f32; heads * W];
    let (mut xn, mut q, mut m) = ([0.0f32; W], [0.0f32; W], [0.0f32; W]);
    let (mut gi, mut gh, mut own, mut u, mut proj) = ([0.0f32; W], [0.0f32; W], [0.0f32; W], [0.0f32; W], [0.0f32; W]);
    let mut hidden = [0.0f32; 4 * W];
    let mut decoder_in = [0.0f32; W];
    let mut loc = vec![0.0f32; 2 * per_segment];
    let mut scale = vec![0.0f32; 2 * per_segment];
    for mode in 0..k {
        let mode_traj = &state.traj[mode * t * 2..(mode + 1) * t * 2];
        let scene_traj = to_scene_frame(mode_traj, origin, heading);
        let radius = config.radius(iteration, path_length(mode_traj));
        let x = &mut state.x[mode * W..(mode + 1) * W];
        for segment in 0..n {
            let block = &fw.blocks[segment];
            let anchor = anchor(&scene_traj, config, segment);
            neighbours_into(lane_positions, anchor.position, radius, lanes.start, &mut scratch.neighbours);
            state.edges[(iteration * n + segment) * k + mode] = scratch.neighbours.len() as i32;

            xn.copy_from_slice(x);
            layer_norm_row(&mut xn, &block.norm1.weight, &block.norm1.bias);
            block.lin_q.apply::<FMA>(&xn, &mut q);
            fold_query(block, &q, heads, &mut qk);
            attend::<FMA, S, OB>(block, heads, anchor, origin, &batch.lanes, &qk, scratch, &mut m);

            // Gated update, output projection, feed-forward.
            block.lin_ih.apply::<FMA>(&m, &mut gi);
            block.lin_hh.apply::<FMA>(&xn, &mut gh);
            block.lin_self.apply::<FMA>(&xn, &mut own);
            for c in 0..W {
                u[c] = m[c] + sigmoid(gi[c] + gh[c]) * (own[c] - m[c]);
            }
            block.out_proj.apply::<FMA>(&u, &mut proj);
            for c in 0..W {
                x[c] += proj[c];
            }
            xn.copy_from_slice(x);
            layer_norm_row(&mut xn, &block.norm2.weight, &block.norm2.bias);
            block.ff_in.apply::<FMA>(&xn, &mut hidden);
            relu(&mut hidden);
            block.ff_out.apply::<FMA>(&hidden, &mut proj);
            for c in 0..W {
                x[c] += proj[c];
                decoder_in[c] = x[c] + pos[c];
            }

            // This segment's offsets and scales.
            fw.offset_loc.apply::<FMA>(&decoder_in, &mut loc);
            fw.offset_scale.apply::<FMA>(&decoder_in, &mut scale);
            let first = (mode * t + segment * per_segment) * 2;
            offsets[first..first + loc.len()].copy_from_slice(&loc);
            for (out, sc) in state.scale[first..first + scale.len()].iter_mut().zip(&scale) {
                *out = elu(*sc) + 1.0 + MIN_SCALE as f32;
            }
        }
        for c in 0..W {
            decoder_in[c] = x[c] + pos[c];
        }
        let mut logit = [0.0f32; 1];
        fw.logit.apply::<FMA>(&decoder_in, &mut logit);
        state.pi[mode] = logit[0];
        let hm = &mut state.h[mode * W..(mode + 1) * W];
        gru::<FMA>(fw, x, hm);
        scores.push(quality::<FMA>(fw, hm, pos));
    }
    for (y, dy) in state.traj.iter_mut().zip(&offsets) {
        *y += dy;
    }
    scores
}
