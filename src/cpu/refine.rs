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
    pub(crate) x: Vec<Vec<f64>>,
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
    let mut pass = AgentPass::begin(weights, batch, s, state, iteration);
    let mut scores = Vec::with_capacity(batch.modes);
    for mode in 0..batch.modes {
        for segment in 0..weights.config.segments {
            pass.segment_block(weights, batch, state, mode, segment, observe);
        }
        scores.push(pass.finish_mode(weights, state, mode));
    }
    pass.finish(state);
    scores
}

/// One agent's iteration in the pieces the joint model interleaves with its interaction steps
/// (`cpu::joint`): what the iteration's start fixes, one (mode, segment) block, one mode's
/// head, and the trajectory update. The official iteration runs them mode by mode.
pub(crate) struct AgentPass {
    /// The agent (row of the batch).
    agent: usize,
    iteration: usize,
    /// `pos_embed[i + 1]`.
    pos: Vec<f64>,
    /// Per mode the trajectory at the iteration's start, scene frame.
    pub(crate) scene_trajs: Vec<Vec<[f32; 2]>>,
    /// Per mode the retrieval radius.
    radii: Vec<f32>,
    /// `[K, T, 2]` offsets, added to the trajectories at the end.
    offsets: Vec<f32>,
}

impl AgentPass {
    /// Step 1-2 of the iteration for agent `a`: anchors and radii from the trajectories as
    /// they are at the iteration's start.
    pub(crate) fn begin(
        weights: &Weights,
        batch: &SceneBatch,
        a: usize,
        state: &SceneState,
        iteration: usize,
    ) -> Self {
        let (k, t) = (batch.modes, batch.steps);
        let (origin, heading) = (batch.agent_origin[a], batch.agent_heading[a]);
        let modes = state.traj.chunks_exact(t * 2);
        Self {
            agent: a,
            iteration,
            pos: pos_embed(weights, iteration + 1),
            scene_trajs: modes
                .clone()
                .map(|y| to_scene_frame(y, origin, heading))
                .collect(),
            radii: modes
                .map(|y| weights.config.radius(iteration, path_length(y)))
                .collect(),
            offsets: vec![0.0f32; k * t * 2],
        }
    }

    /// Step 3 for one (mode, segment): retrieval, attention, update, the segment's offsets and
    /// scales; updates the mode's state `x` in place.
    pub(crate) fn segment_block(
        &mut self,
        weights: &Weights,
        batch: &SceneBatch,
        state: &mut SceneState,
        mode: usize,
        segment: usize,
        observe: &mut dyn FnMut(Observed),
    ) {
        let config = &weights.config;
        let (k, t, n) = (batch.modes, batch.steps, config.segments);
        let per_segment = config.steps_per_segment();
        let lanes = batch.agent_lanes(self.agent);
        let lane_positions = &batch.lanes.positions[lanes.clone()];
        let origin = batch.agent_origin[self.agent];
        let radius = self.radii[mode];
        let anchor = anchor(&self.scene_trajs[mode], config, segment);
        let found: Vec<usize> = neighbours(lane_positions, anchor.position, radius)
            .into_iter()
            .map(|j| j + lanes.start)
            .collect();
        state.edges[(self.iteration * n + segment) * k + mode] = found.len() as i32;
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
        let x = &state.x[mode];
        let (xn, m) = attention(block, config.num_heads, x, &ctx);
        observe(Observed::Attended {
            segment,
            mode,
            m: &m,
        });
        let x = update(block, x, &xn, &m);
        observe(Observed::Updated {
            segment,
            mode,
            x: &x,
        });

        // Offsets and scales of this segment's steps, from x + pos_embed[i + 1].
        let decoder_in = add(&x, &self.pos);
        let loc = mlp(&weights.offset_loc, &decoder_in);
        let scale = mlp(&weights.offset_scale, &decoder_in);
        let first = (mode * t + segment * per_segment) * 2;
        for (c, (l, sc)) in loc.iter().zip(&scale).enumerate() {
            self.offsets[first + c] = *l as f32;
            state.scale[first + c] = (elu(*sc) + 1.0 + MIN_SCALE) as f32;
        }
        state.x[mode] = x;
    }

    /// Steps 4 and 6 for one mode after its last segment: its logit, its GRU state and its
    /// new score.
    pub(crate) fn finish_mode(
        &self,
        weights: &Weights,
        state: &mut SceneState,
        mode: usize,
    ) -> f32 {
        let x = &state.x[mode];
        let decoder_in = add(x, &self.pos);
        state.pi[mode] = mlp(&weights.logit, &decoder_in)[0] as f32;
        state.h[mode] = gru_cell(&weights.score_gru, x, &state.h[mode]);
        quality(weights, &state.h[mode], &self.pos) as f32
    }

    /// Step 5: the trajectories move by the iteration's offsets.
    pub(crate) fn finish(self, state: &mut SceneState) {
        for (y, dy) in state.traj.iter_mut().zip(&self.offsets) {
            *y += dy;
        }
    }
}
