//! One scene's state and steps on the fused path (the f32 twin of `cpu::refine` and
//! `cpu::joint`): step 0 and one iteration, with the same anchors, radii and retrieval as the
//! reference; with joint weights, one iteration of a scene's agents together.

use super::anchor::{Scratch, attend_block};
use super::interact::{interact, pair_feature};
use super::kernels::{W, layer_norm_row, relu};
use super::simd::Simd;
use super::tile::elu_scales;
use super::weights::FusedWeights;
use crate::cpu::refine::MIN_SCALE;
use crate::geometry::{LaneIndex, anchor, pair_geometry, path_length, to_scene_frame};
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
    let mut pass = AgentPass::begin(config, batch, s, state, iteration);
    for segment in 0..config.segments.min(fw.blocks.len()) {
        pass.segment_block::<FMA, S, OB>(fw, config, batch, index, state, segment, scratch);
    }
    pass.finish::<FMA, OB>(fw, state)
}

/// Iteration `iteration` for the agents of scene `scene` together (the joint model,
/// docs/joint.md), `states` theirs in agent order: per segment the interaction step of every
/// world, then each agent's segment block as `iterate` runs it. Returns each agent's K new
/// scores. A scene of one agent (or weights without interaction blocks) runs `iterate`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn iterate_joint<const FMA: bool, S: Simd, const OB: usize>(
    fw: &FusedWeights,
    config: &ModelConfig,
    batch: &SceneBatch,
    index: &LaneIndex,
    scene: usize,
    states: &mut [FusedState],
    iteration: usize,
    scratch: &mut Scratch,
) -> Vec<Vec<f32>> {
    // Loops, not closures, around the per-agent steps: a closure would not inherit the entry
    // point's instruction set (its multiply-adds would become calls to `fmaf`).
    let agents = batch.agent_range(scene);
    if states.len() == 1 || fw.interaction.len() < config.segments {
        let mut scores = Vec::with_capacity(states.len());
        for (a, state) in agents.zip(states.iter_mut()) {
            scores.push(iterate::<FMA, S, OB>(
                fw, config, batch, index, a, state, iteration, scratch,
            ));
        }
        return scores;
    }
    let mut passes: Vec<AgentPass> = agents
        .clone()
        .zip(states.iter())
        .map(|(a, state)| AgentPass::begin(config, batch, a, state, iteration))
        .collect();
    let origins: Vec<[f32; 2]> = agents.clone().map(|a| batch.agent_origin[a]).collect();
    let (k, per_segment) = (batch.modes, config.steps_per_segment());
    let count = states.len();
    let mut headings = vec![(0.0f32, 0.0f32); count];
    for segment in 0..config.segments {
        let first = segment * per_segment;
        for mode in 0..k {
            for (h, pass) in headings.iter_mut().zip(&passes) {
                *h = anchor(&pass.scene_trajs[mode], config, segment)
                    .heading
                    .sin_cos();
            }
            let features = |a: usize, b: usize| {
                let g = pair_geometry(
                    (&passes[a].scene_trajs[mode], origins[a]),
                    (&passes[b].scene_trajs[mode], origins[b]),
                    first..first + per_segment,
                );
                pair_feature(&g, headings[a], first, per_segment)
            };
            let mut rows: Vec<&mut [f32]> = states
                .iter_mut()
                .map(|state| &mut state.x[mode * W..(mode + 1) * W])
                .collect();
            interact::<FMA, OB>(
                &fw.interaction[segment],
                config.num_heads,
                &mut rows,
                features,
                &mut scratch.interact,
            );
        }
        for (pass, state) in passes.iter_mut().zip(states.iter_mut()) {
            pass.segment_block::<FMA, S, OB>(fw, config, batch, index, state, segment, scratch);
        }
    }
    let mut scores = Vec::with_capacity(states.len());
    for (pass, state) in passes.into_iter().zip(states.iter_mut()) {
        scores.push(pass.finish::<FMA, OB>(fw, state));
    }
    scores
}

/// One agent's iteration in pieces (`iterate` runs them in order; `iterate_joint` puts the
/// interaction steps between the segments): what the iteration's start fixes, one segment
/// block over all K modes, the head.
struct AgentPass {
    agent: usize,
    iteration: usize,
    /// Per mode the trajectory at the iteration's start, scene frame, and the radius.
    scene_trajs: Vec<Vec<[f32; 2]>>,
    radii: Vec<f32>,
    rows: Rows,
    /// `[K, T, 2]` offsets, added to the trajectories at the end.
    offsets: Vec<f32>,
}

impl AgentPass {
    #[inline(always)]
    fn begin(
        config: &ModelConfig,
        batch: &SceneBatch,
        s: usize,
        state: &FusedState,
        iteration: usize,
    ) -> Self {
        let (k, t) = (batch.modes, batch.steps);
        let (origin, heading) = (batch.agent_origin[s], batch.agent_heading[s]);
        // Anchors and radii come from the trajectories as they were at the iteration's start.
        Self {
            agent: s,
            iteration,
            scene_trajs: state
                .traj
                .chunks_exact(t * 2)
                .map(|y| to_scene_frame(y, origin, heading))
                .collect(),
            radii: state
                .traj
                .chunks_exact(t * 2)
                .map(|y| config.radius(iteration, path_length(y)))
                .collect(),
            rows: Rows::new(k, config.steps_per_segment()),
            offsets: vec![0.0f32; k * t * 2],
        }
    }

    /// Segment block `segment` on all K modes of the agent: retrieval and attention per mode,
    /// the dense layers on all modes at once, the segment's offsets and scales.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn segment_block<const FMA: bool, S: Simd, const OB: usize>(
        &mut self,
        fw: &FusedWeights,
        config: &ModelConfig,
        batch: &SceneBatch,
        index: &LaneIndex,
        state: &mut FusedState,
        segment: usize,
        scratch: &mut Scratch,
    ) {
        let (k, t) = (batch.modes, batch.steps);
        let (n, per_segment, heads) = (
            config.segments,
            config.steps_per_segment(),
            config.num_heads,
        );
        let (iteration, s) = (self.iteration, self.agent);
        let pos = fw.pos(iteration + 1);
        let lanes = batch.agent_lanes(s);
        let lane_positions = &batch.lanes.positions[lanes.clone()];
        let origin = batch.agent_origin[s];
        let block = &fw.blocks[segment];
        let rows = &mut self.rows;
        let x = &mut state.x;
        norm_rows(x, &mut rows.xn, &block.norm1);
        block.lin_q.apply_rows::<FMA, OB>(&rows.xn, &mut rows.q);
        scratch.begin_block();
        for mode in 0..k {
            let anchor = anchor(&self.scene_trajs[mode], config, segment);
            index.neighbours_into(
                lane_positions,
                anchor.position,
                self.radii[mode],
                lanes.start,
                &mut scratch.neighbours,
            );
            state.edges[(iteration * n + segment) * k + mode] = scratch.neighbours.len() as i32;
            let q = &rows.q[mode * W..(mode + 1) * W];
            scratch.push_anchor::<FMA>(block, heads, anchor, origin, q);
        }
        attend_block::<FMA, S, OB>(block, heads, &batch.lanes, scratch, &mut rows.m);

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
            self.offsets[first..first + width]
                .copy_from_slice(&rows.loc[mode * width..(mode + 1) * width]);
            state.scale[first..first + width]
                .copy_from_slice(&rows.scale[mode * width..(mode + 1) * width]);
        }
    }

    /// Logits, the score GRU and head, then the trajectories move by the offsets; the K new
    /// scores.
    #[inline(always)]
    fn finish<const FMA: bool, const OB: usize>(
        mut self,
        fw: &FusedWeights,
        state: &mut FusedState,
    ) -> Vec<f32> {
        let k = state.pi.len();
        let pos = fw.pos(self.iteration + 1);
        let (rows, x) = (&mut self.rows, &state.x);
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
        for (y, dy) in state.traj.iter_mut().zip(&self.offsets) {
            *y += dy;
        }
        out.iter().map(|v| (v.tanh() + 1.0) / 2.0).collect()
    }
}
