//! One scene's refinement state and its steps: the initial score (docs/model.md step 0) and one
//! iteration (steps 1-6), in the order docs/model.md gives them.

use super::encoder::{AnchorContext, attention, update};
use super::ops::{add, elu, gru_cell, linear, mlp, widen};
use crate::geometry::{Anchor, anchor, neighbours, path_length, to_scene_frame};
use crate::model::{HIDDEN, Weights};
use crate::scene::SceneBatch;

/// Laplace scales are `ELU(.) + 1 + MIN_SCALE`.
pub const MIN_SCALE: f64 = 1e-3;

/// Everything one scene carries from one iteration to the next.
#[derive(Debug, Clone)]
pub struct SceneState {
    /// `[K, T, 2]` current trajectories, agent frame, f32 as the official code keeps them.
    pub traj: Vec<f32>,
    /// `[K, T, 2]` Laplace scale of the last iteration run.
    pub scale: Vec<f32>,
    /// `[K]` logits of the last iteration run.
    pub pi: Vec<f32>,
    /// `[I', N, K]` neighbours retrieved per anchor.
    pub edges: Vec<i32>,
    /// Per mode, the query state `x`.
    x: Vec<Vec<f64>>,
    /// Per mode, the quality-score GRU state.
    h: Vec<Vec<f64>>,
}

fn pos_embed(weights: &Weights, index: usize) -> Vec<f64> {
    widen(&weights.pos_embed[index * HIDDEN..(index + 1) * HIDDEN])
}

/// `q = (tanh(MLP_q(h + pos)) + 1) / 2`.
fn quality(weights: &Weights, h: &[f64], pos: &[f64]) -> f64 {
    let out = mlp(&weights.score_head, &add(h, pos));
    (out[0].tanh() + 1.0) / 2.0
}

/// Step 0 for scene `s`: compress the embeddings and score the proposals. Returns the state and
/// the K initial scores.
pub fn start_scene(
    weights: &Weights,
    batch: &SceneBatch,
    s: usize,
    max_iterations: usize,
) -> (SceneState, Vec<f32>) {
    let (k, t, d) = (batch.modes, batch.steps, batch.embed_dim);
    let pos = pos_embed(weights, 0);
    let embed = batch.embed_of(s);
    let mut x = Vec::with_capacity(k);
    let mut h = Vec::with_capacity(k);
    let mut scores = Vec::with_capacity(k);
    for mode in 0..k {
        let e0 = linear(
            &weights.fc_encoder,
            &widen(&embed[mode * d..(mode + 1) * d]),
        );
        let h1 = gru_cell(&weights.score_gru, &e0, &[0.0; HIDDEN]);
        scores.push(quality(weights, &h1, &pos) as f32);
        x.push(e0);
        h.push(h1);
    }
    let state = SceneState {
        traj: batch.traj_of(s).to_vec(),
        scale: vec![f32::NAN; k * t * 2],
        pi: vec![0.0; k],
        edges: vec![0; max_iterations * weights.config.segments * k],
        x,
        h,
    };
    (state, scores)
}

/// One stage of an iteration for one (segment, mode), as `iterate_scene_observed` reports it.
#[derive(Debug)]
pub enum Observed<'a> {
    /// The anchor and retrieval radius (metres).
    Anchor {
        segment: usize,
        mode: usize,
        anchor: Anchor,
        radius: f32,
    },
    /// The attention output `m`.
    Attended {
        segment: usize,
        mode: usize,
        m: &'a [f64],
    },
    /// The state `x` after the block's update.
    Updated {
        segment: usize,
        mode: usize,
        x: &'a [f64],
    },
}

/// Iteration `iteration` (0-based) for scene `s`. Returns the K new scores.
pub fn iterate_scene(
    weights: &Weights,
    batch: &SceneBatch,
    s: usize,
    state: &mut SceneState,
    iteration: usize,
) -> Vec<f32> {
    iterate_scene_observed(weights, batch, s, state, iteration, &mut |_| {})
}

/// `iterate_scene`, telling `observe` every anchor, attention output and updated state.
pub fn iterate_scene_observed(
    weights: &Weights,
    batch: &SceneBatch,
    s: usize,
    state: &mut SceneState,
    iteration: usize,
    observe: &mut dyn FnMut(Observed),
) -> Vec<f32> {
    let config = &weights.config;
    let (k, t) = (batch.modes, batch.steps);
    let (n, per_segment) = (config.segments, config.steps_per_segment());
    let pos = pos_embed(weights, iteration + 1);
    let lanes = batch.agent_lanes(s);
    let lane_positions = &batch.lanes.positions[lanes.clone()];
    let (origin, heading) = (batch.agent_origin[s], batch.agent_heading[s]);

    let mut offsets = vec![0.0f32; k * t * 2];
    let mut scores = Vec::with_capacity(k);
    for mode in 0..k {
        // Anchors and radius come from the trajectory as it was at the iteration's start.
        let mode_traj = &state.traj[mode * t * 2..(mode + 1) * t * 2];
        let scene_traj = to_scene_frame(mode_traj, origin, heading);
        let radius = config.radius(iteration, path_length(mode_traj));
        let mut x = state.x[mode].clone();
        for segment in 0..n {
            let anchor = anchor(&scene_traj, config, segment);
            let found: Vec<usize> = neighbours(lane_positions, anchor.position, radius)
                .into_iter()
                .map(|j| j + lanes.start)
                .collect();
            state.edges[(iteration * n + segment) * k + mode] = found.len() as i32;
            let ctx = AnchorContext {
                anchor,
                origin,
                lanes: &batch.lanes,
                neighbours: &found,
            };
            observe(Observed::Anchor {
                segment,
                mode,
                anchor,
                radius,
            });
            let block = &weights.blocks[segment];
            let (xn, m) = attention(block, config.num_heads, &x, &ctx);
            observe(Observed::Attended {
                segment,
                mode,
                m: &m,
            });
            x = update(block, &x, &xn, &m);
            observe(Observed::Updated {
                segment,
                mode,
                x: &x,
            });

            // Offsets and scales of this segment's steps, from x + pos_embed[i + 1].
            let decoder_in = add(&x, &pos);
            let loc = mlp(&weights.offset_loc, &decoder_in);
            let scale = mlp(&weights.offset_scale, &decoder_in);
            let first = (mode * t + segment * per_segment) * 2;
            for (c, (l, sc)) in loc.iter().zip(&scale).enumerate() {
                offsets[first + c] = *l as f32;
                state.scale[first + c] = (elu(*sc) + 1.0 + MIN_SCALE) as f32;
            }
        }
        let decoder_in = add(&x, &pos);
        state.pi[mode] = mlp(&weights.logit, &decoder_in)[0] as f32;
        state.h[mode] = gru_cell(&weights.score_gru, &x, &state.h[mode]);
        scores.push(quality(weights, &state.h[mode], &pos) as f32);
        state.x[mode] = x;
    }
    for (y, dy) in state.traj.iter_mut().zip(&offsets) {
        *y += dy;
    }
    scores
}
