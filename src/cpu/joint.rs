//! The joint model on the reference path (docs/joint.md): one scene's agents iterated together.
//! Per segment, first the interaction step over every world (mode k of every agent), all agents
//! from one snapshot of the states, then each agent's lane block and decoder exactly as the
//! official iteration runs them (`refine::AgentPass`). A scene of one agent has no pair and runs
//! the official iteration itself.

use super::ops::{layer_norm, linear, mlp, sigmoid};
use super::refine::{AgentPass, SceneState, iterate_scene};
use crate::geometry::{PairGeometry, anchor, pair_geometry, rotate_into};
use crate::model::{HIDDEN, InteractionBlock, PAIR_FEATURES, Weights};
use crate::scene::SceneBatch;

/// The pair feature of docs/joint.md in the query's anchor frame (heading `theta`): relative
/// position, the query's and the source's step displacements, the distance, and where in the
/// segment (first step `first`, `per_segment` steps) the closest approach lies.
pub fn pair_feature(
    g: &PairGeometry,
    theta: f32,
    first: usize,
    per_segment: usize,
) -> [f64; PAIR_FEATURES] {
    let wide = |v: [f32; 2]| [f64::from(v[0]), f64::from(v[1])];
    let rel = rotate_into(wide(g.relative), theta);
    let va = rotate_into(wide(g.query_step), theta);
    let vb = rotate_into(wide(g.source_step), theta);
    [
        rel[0],
        rel[1],
        va[0],
        va[1],
        vb[0],
        vb[1],
        f64::from(g.d2).sqrt(),
        (g.step - first) as f64 / per_segment as f64,
    ]
}

/// The interaction step for one world: `states[a]` the agents' states (one snapshot),
/// `features[a][b]` the pair feature of query a and source b (unused where a == b). Returns
/// every agent's new state, `x_a + out_proj(g * m_a)`.
pub fn interact(
    block: &InteractionBlock,
    num_heads: usize,
    states: &[&[f64]],
    features: &[Vec<[f64; PAIR_FEATURES]>],
) -> Vec<Vec<f64>> {
    let agents = states.len();
    let normed: Vec<Vec<f64>> = states
        .iter()
        .map(|x| {
            let mut xn = x.to_vec();
            layer_norm(&block.norm, &mut xn);
            xn
        })
        .collect();
    let sources: Vec<Vec<f64>> = normed.iter().map(|xn| linear(&block.lin_src, xn)).collect();
    let d = HIDDEN / num_heads;
    let scale = (d as f64).sqrt();
    (0..agents)
        .map(|a| {
            // Pair vectors h_ab, keys and values for every other agent, ascending.
            let mut keys = Vec::with_capacity(agents);
            let mut values = Vec::with_capacity(agents);
            for b in (0..agents).filter(|&b| b != a) {
                let e = mlp(&block.edge_embed, &features[a][b]);
                let mut h: Vec<f64> = e.iter().zip(&sources[b]).map(|(e, s)| e + s).collect();
                layer_norm(&block.edge_norm, &mut h);
                keys.push(linear(&block.lin_k, &h));
                values.push(linear(&block.lin_v, &h));
            }
            let mut m = vec![0.0; HIDDEN];
            if !keys.is_empty() {
                let q = linear(&block.lin_q, &normed[a]);
                for head in 0..num_heads {
                    let channels = head * d..(head + 1) * d;
                    let logits: Vec<f64> = keys
                        .iter()
                        .map(|key| channels.clone().map(|c| q[c] * key[c]).sum::<f64>() / scale)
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
            }
            let gate_m = linear(&block.lin_ih, &m);
            let gate_x = linear(&block.lin_hh, &normed[a]);
            let gated: Vec<f64> = (0..HIDDEN)
                .map(|c| sigmoid(gate_m[c] + gate_x[c]) * m[c])
                .collect();
            let update = linear(&block.out_proj, &gated);
            states[a].iter().zip(&update).map(|(x, u)| x + u).collect()
        })
        .collect()
}

/// What the interaction step of one (segment, world) decided, as `iterate_joint_scene_observed`
/// reports it.
#[derive(Debug)]
pub struct Interaction<'a> {
    pub segment: usize,
    pub mode: usize,
    /// `t*` (a step of the trajectory, counted from its first) of every ordered pair, `[A][A]`
    /// row-major (query, source); the diagonal is 0.
    pub closest: &'a [usize],
}

/// Iteration `iteration` of scene `scene`, whose agents' states `states` are (in agent order);
/// returns each agent's K new scores.
pub fn iterate_joint_scene(
    weights: &Weights,
    batch: &SceneBatch,
    scene: usize,
    states: &mut [SceneState],
    iteration: usize,
) -> Vec<Vec<f32>> {
    iterate_joint_scene_observed(weights, batch, scene, states, iteration, &mut |_| {})
}

/// `iterate_joint_scene`, telling `observe` every interaction step's closest steps.
pub fn iterate_joint_scene_observed(
    weights: &Weights,
    batch: &SceneBatch,
    scene: usize,
    states: &mut [SceneState],
    iteration: usize,
    observe: &mut dyn FnMut(Interaction),
) -> Vec<Vec<f32>> {
    let agents = batch.agent_range(scene);
    if states.len() == 1 || weights.interaction.is_empty() {
        // No pair (or no interaction block): the interaction leaves x as it is (docs/joint.md),
        // so this is the official iteration, agent by agent.
        return agents
            .zip(states.iter_mut())
            .map(|(a, state)| iterate_scene(weights, batch, a, state, iteration))
            .collect();
    }
    let config = &weights.config;
    let (k, per_segment) = (batch.modes, config.steps_per_segment());
    let mut passes: Vec<AgentPass> = agents
        .clone()
        .zip(states.iter())
        .map(|(a, state)| AgentPass::begin(weights, batch, a, state, iteration))
        .collect();
    let origins: Vec<[f32; 2]> = agents.clone().map(|a| batch.agent_origin[a]).collect();
    let count = states.len();
    for segment in 0..config.segments {
        let first = segment * per_segment;
        let steps = first..first + per_segment;
        for mode in 0..k {
            let mut closest = vec![0usize; count * count];
            let features: Vec<Vec<[f64; PAIR_FEATURES]>> = (0..count)
                .map(|a| {
                    let ya = &passes[a].scene_trajs[mode];
                    let theta = anchor(ya, config, segment).heading;
                    (0..count)
                        .map(|b| {
                            if a == b {
                                return [0.0; PAIR_FEATURES];
                            }
                            let yb = &passes[b].scene_trajs[mode];
                            let g =
                                pair_geometry((ya, origins[a]), (yb, origins[b]), steps.clone());
                            closest[a * count + b] = g.step;
                            pair_feature(&g, theta, first, per_segment)
                        })
                        .collect()
                })
                .collect();
            observe(Interaction {
                segment,
                mode,
                closest: &closest,
            });
            let snapshot: Vec<&[f64]> = states.iter().map(|s| s.x[mode].as_slice()).collect();
            let updated = interact(
                &weights.interaction[segment],
                config.num_heads,
                &snapshot,
                &features,
            );
            for (state, x) in states.iter_mut().zip(updated) {
                state.x[mode] = x;
            }
        }
        for (pass, state) in passes.iter_mut().zip(states.iter_mut()) {
            for mode in 0..k {
                pass.segment_block(weights, batch, state, mode, segment, &mut |_| {});
            }
        }
    }
    passes
        .into_iter()
        .zip(states.iter_mut())
        .map(|(pass, state)| {
            let scores = (0..k)
                .map(|mode| pass.finish_mode(weights, state, mode))
                .collect();
            pass.finish(state);
            scores
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelConfig, ModelFamily};

    fn block(seed: u64) -> InteractionBlock {
        let config = ModelConfig::for_tests(30, 2);
        let mut w = Weights::initialised_of(config, ModelFamily::Joint, seed);
        let mut b = w.interaction.swap_remove(1);
        // Non-trivial norms and biases, so that a mistake in either shows.
        let mut v = 0.0f32;
        for p in [
            &mut b.norm.bias,
            &mut b.edge_norm.bias,
            &mut b.lin_v.bias,
            &mut b.lin_src.bias,
        ] {
            for x in p.iter_mut() {
                v += 0.37;
                *x = (v.sin() * 0.3).abs() - 0.1;
            }
        }
        b
    }

    fn state(seed: f64) -> Vec<f64> {
        (0..HIDDEN)
            .map(|c| ((c as f64 + seed) * 0.731).sin())
            .collect()
    }

    /// `W x + b` written out.
    fn affine(l: &crate::model::Linear, x: &[f64]) -> Vec<f64> {
        (0..l.outputs)
            .map(|o| {
                f64::from(l.bias[o])
                    + (0..l.inputs)
                        .map(|i| f64::from(l.weight[o * l.inputs + i]) * x[i])
                        .sum::<f64>()
            })
            .collect()
    }

    fn norm(n: &crate::model::LayerNorm, x: &[f64]) -> Vec<f64> {
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64;
        x.iter()
            .enumerate()
            .map(|(i, v)| {
                (v - mean) / (var + 1e-5).sqrt() * f64::from(n.weight[i]) + f64::from(n.bias[i])
            })
            .collect()
    }

    #[test]
    fn two_agents_by_hand() {
        // With one source the softmax is 1: m_a = lin_v(h_ab), whatever the query and keys.
        let b = block(7);
        let (x0, x1) = (state(0.0), state(5.0));
        let f01 = [1.5, -0.5, 0.8, 0.1, -0.7, 0.2, 1.6, 0.25];
        let f10 = [-1.2, 0.9, -0.6, 0.3, 0.8, -0.1, 1.6, 0.25];
        let features = vec![
            vec![[0.0; PAIR_FEATURES], f01],
            vec![f10, [0.0; PAIR_FEATURES]],
        ];
        let got = interact(&b, 8, &[&x0, &x1], &features);
        let by_hand = |x: &[f64], other: &[f64], f: &[f64; 8]| -> Vec<f64> {
            let (xn, on) = (norm(&b.norm, x), norm(&b.norm, other));
            let mut hidden = norm(&b.edge_embed.norm, &affine(&b.edge_embed.first, f));
            hidden.iter_mut().for_each(|v| *v = v.max(0.0));
            let e = affine(&b.edge_embed.second, &hidden);
            let src = affine(&b.lin_src, &on);
            let h = norm(
                &b.edge_norm,
                &e.iter().zip(&src).map(|(a, b)| a + b).collect::<Vec<_>>(),
            );
            let m = affine(&b.lin_v, &h);
            let (gi, gh) = (affine(&b.lin_ih, &m), affine(&b.lin_hh, &xn));
            let u: Vec<f64> = (0..HIDDEN)
                .map(|c| m[c] / (1.0 + (-(gi[c] + gh[c])).exp()))
                .collect();
            let p = affine(&b.out_proj, &u);
            x.iter().zip(&p).map(|(a, b)| a + b).collect()
        };
        for (a, want) in [by_hand(&x0, &x1, &f01), by_hand(&x1, &x0, &f10)]
            .iter()
            .enumerate()
        {
            for c in 0..HIDDEN {
                assert!((got[a][c] - want[c]).abs() < 1e-12, "agent {a} channel {c}");
            }
        }
        let mut blind = b.clone();
        blind.lin_q.weight.fill(0.0);
        blind.lin_k.weight.iter_mut().for_each(|w| *w *= 3.0);
        assert_eq!(interact(&blind, 8, &[&x0, &x1], &features), got);
    }

    #[test]
    fn keys_weigh_the_sources_and_the_order_is_ascending() {
        // Keys all zero: every source weighs the same, m is the mean of the values.
        let mut b = block(8);
        b.lin_k.weight.fill(0.0);
        b.lin_k.bias.fill(0.0);
        let xs = [state(0.0), state(1.0), state(2.0)];
        let f = |a: usize, b: usize| -> [f64; 8] {
            let s = (a * 3 + b) as f64;
            [s.sin(), s.cos(), 0.1 * s, -0.2, 0.3, 0.05 * s, 1.0 + s, 0.5]
        };
        let features: Vec<Vec<[f64; 8]>> =
            (0..3).map(|a| (0..3).map(|c| f(a, c)).collect()).collect();
        let refs: Vec<&[f64]> = xs.iter().map(|x| x.as_slice()).collect();
        let uniform = interact(&b, 8, &refs, &features);
        // Swapping agents 1 and 2 swaps their outputs and leaves agent 0's (up to the order of
        // its two-term sum).
        let swapped: Vec<&[f64]> = vec![&xs[0], &xs[2], &xs[1]];
        let perm = [0, 2, 1];
        let sf: Vec<Vec<[f64; 8]>> = (0..3)
            .map(|a| (0..3).map(|c| f(perm[a], perm[c])).collect())
            .collect();
        let out = interact(&b, 8, &swapped, &sf);
        for a in 0..3 {
            for c in 0..HIDDEN {
                assert!((out[a][c] - uniform[perm[a]][c]).abs() < 1e-12);
            }
        }
        assert!(uniform[0] != xs[0], "the update acts");
    }
}
