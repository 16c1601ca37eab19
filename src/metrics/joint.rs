//! The joint metrics of the Argoverse 2 multi-agent track, computed as the av2 API computes them
//! (`compute_world_fde`, `compute_world_ade`, `compute_world_misses`, `compute_world_brier_fde`,
//! `compute_world_collisions` in `av2/datasets/motion_forecasting/eval/metrics.py`).
//!
//! A scene's K worlds: world k is every agent's mode k. Per world, the mean over the scene's
//! agents of each agent's FDE (ADE, brier-FDE), as `compute_world_*` return them; then per scene:
//! - avgMinFDE: the lowest world FDE; avgMinADE: the lowest world ADE (each its own best world);
//! - the best world is the one of avgMinFDE (lowest world FDE, the first on ties);
//! - actorMR: the agents whose FDE in the best world exceeds 2 m;
//! - avgBrierMinFDE: the best world's mean brier-FDE, `FDE + (1 - p_world)^2`;
//! - the actor collision rate: the agents that in the best world come within 1 m (strictly) of
//!   another agent of the scene at the same step, in the scene frame (`compute_world_collisions`,
//!   threshold 1 m).
//!
//! avgMinFDE, avgMinADE and avgBrierMinFDE average over scenes; actorMR and the collision rate
//! over agents (of every scene counted). The world probabilities are not the av2 API's to define:
//! ours are the focal (first) agent's mode probabilities, renormalised to sum to 1 - the order in
//! which an Argoverse 2 multi-agent submission lists its worlds.
//!
//! Ground-truth validity (which av2's scored tracks never need, every future step being observed)
//! follows the per-agent metrics: an agent's FDE is at its last valid step, its ADE the mean over
//! its valid steps; an agent with no valid step takes no part (in errors nor in collisions), and a
//! scene with no such agent is not counted. Collisions compare predictions only, at every step.

use super::per_agent::{MISS_THRESHOLD, probabilities};
use crate::error::{Error, Result};
use crate::scene::SceneBatch;

/// Two agents of one world collide when closer than this at the same step (metres).
pub const COLLISION_THRESHOLD: f64 = 1.0;

/// The scenes' agents as plain arrays: `agent_offsets` `[S + 1]` (scene s owns agents
/// `agent_offsets[s]..agent_offsets[s + 1]`), and per agent, each in its own agent frame
/// (`agent_origin`, `agent_heading` place it in the scene frame).
#[derive(Debug, Clone, Copy)]
pub struct JointInput<'a> {
    /// K, modes (worlds) per agent.
    pub modes: usize,
    /// T, future steps.
    pub steps: usize,
    /// `[S + 1]` scene s owns agents `agent_offsets[s]..agent_offsets[s + 1]`.
    pub agent_offsets: &'a [usize],
    /// `[A, K, T, 2]` predictions, agent frame.
    pub traj: &'a [f32],
    /// `[A, K]` mode probabilities of each agent (the first agent's are the worlds').
    pub prob: &'a [f32],
    /// `[A, T, 2]` ground truth, agent frame.
    pub gt: &'a [f32],
    /// `[A, T]`, 1 where the ground truth is observed (None: every step).
    pub gt_valid: Option<&'a [u8]>,
    /// `[A]` agent positions (scene frame, metres).
    pub agent_origin: &'a [[f32; 2]],
    /// `[A]` agent headings (rad, scene frame).
    pub agent_heading: &'a [f32],
}

impl JointInput<'_> {
    fn agents(&self) -> usize {
        self.agent_offsets.last().copied().unwrap_or(0)
    }

    /// Every array's length against `agent_offsets`, K and T.
    fn check(&self) -> Result<()> {
        let bad = |tensor: &str, problem: String| {
            Err(Error::Tensor {
                input: "joint metrics".into(),
                tensor: tensor.into(),
                problem,
            })
        };
        let offsets = self.agent_offsets;
        if offsets.first() != Some(&0) {
            return bad("agent_offsets", "does not start at 0".into());
        }
        if let Some(s) = offsets.windows(2).position(|w| w[1] <= w[0]) {
            return bad("agent_offsets", format!("gives scene {s} no agent"));
        }
        let (a, k, t) = (self.agents(), self.modes, self.steps);
        let lengths = [
            ("traj", self.traj.len(), a * k * t * 2),
            ("prob", self.prob.len(), a * k),
            ("gt", self.gt.len(), a * t * 2),
            ("gt_valid", self.gt_valid.map_or(a * t, <[u8]>::len), a * t),
            ("agent_origin", self.agent_origin.len(), a),
            ("agent_heading", self.agent_heading.len(), a),
        ];
        for (tensor, len, want) in lengths {
            if len != want {
                return bad(
                    tensor,
                    format!("has {len} values, {want} expected for A = {a}, K = {k}, T = {t}"),
                );
            }
        }
        Ok(())
    }
}

/// One scene's joint errors.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneJoint {
    /// `[K]` mean FDE over the scene's evaluated agents, per world (metres).
    pub world_fde: Vec<f64>,
    /// `[K]` mean ADE per world (metres).
    pub world_ade: Vec<f64>,
    /// `[K]` mean brier-FDE per world, `FDE + (1 - p_world)^2`.
    pub world_brier_fde: Vec<f64>,
    /// The world of the lowest `world_fde`.
    pub best_world: usize,
    /// Agents evaluated (with a valid ground-truth step).
    pub agents: usize,
    /// Of them, those whose FDE in the best world exceeds `MISS_THRESHOLD`.
    pub missed: usize,
    /// Of them, those that come within `COLLISION_THRESHOLD` of another agent in the best world.
    pub collided: usize,
}

/// Point `p` of an agent frame at `origin` with `heading`, in the scene frame (f64).
fn to_scene(p: [f32; 2], origin: [f32; 2], (sin, cos): (f64, f64)) -> [f64; 2] {
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    [
        f64::from(origin[0]) + cos * x - sin * y,
        f64::from(origin[1]) + sin * x + cos * y,
    ]
}

/// The joint errors of scene `s`; None when none of its agents has a valid ground-truth step.
pub fn scene_joint(input: &JointInput, s: usize) -> Option<SceneJoint> {
    let (k, t) = (input.modes, input.steps);
    let valid = |a: usize, i: usize| input.gt_valid.is_none_or(|v| v[a * t + i] == 1);
    let agents: Vec<(usize, Vec<usize>)> = (input.agent_offsets[s]..input.agent_offsets[s + 1])
        .map(|a| (a, (0..t).filter(|&i| valid(a, i)).collect::<Vec<_>>()))
        .filter(|(_, steps)| !steps.is_empty())
        .collect();
    if agents.is_empty() || k == 0 {
        return None;
    }
    let point = |a: usize, mode: usize, i: usize| {
        let p = &input.traj[((a * k + mode) * t + i) * 2..][..2];
        [f64::from(p[0]), f64::from(p[1])]
    };
    let error = |a: usize, mode: usize, i: usize| {
        let (p, g) = (point(a, mode, i), &input.gt[(a * t + i) * 2..][..2]);
        (p[0] - f64::from(g[0])).hypot(p[1] - f64::from(g[1]))
    };
    // World probabilities: the first agent's, renormalised.
    let first = input.agent_offsets[s];
    let focal = &input.prob[first * k..(first + 1) * k];
    let total: f64 = focal.iter().map(|&p| f64::from(p)).sum();
    let world_prob: Vec<f64> = focal
        .iter()
        .map(|&p| {
            if total > 0.0 {
                f64::from(p) / total
            } else {
                1.0 / k as f64
            }
        })
        .collect();
    let n = agents.len() as f64;
    let fde = |a: usize, steps: &[usize], mode: usize| error(a, mode, steps[steps.len() - 1]);
    let mean_over_agents = |f: &dyn Fn(usize, &[usize], usize) -> f64, mode: usize| {
        agents.iter().map(|(a, st)| f(*a, st, mode)).sum::<f64>() / n
    };
    let world_fde: Vec<f64> = (0..k).map(|m| mean_over_agents(&fde, m)).collect();
    let ade = |a: usize, steps: &[usize], mode: usize| {
        steps.iter().map(|&i| error(a, mode, i)).sum::<f64>() / steps.len() as f64
    };
    let world_ade: Vec<f64> = (0..k).map(|m| mean_over_agents(&ade, m)).collect();
    let world_brier_fde: Vec<f64> = (0..k)
        .map(|m| world_fde[m] + (1.0 - world_prob[m]).powi(2))
        .collect();
    let best_world = (0..k).fold(0, |best, m| {
        if world_fde[m] < world_fde[best] {
            m
        } else {
            best
        }
    });
    let missed = agents
        .iter()
        .filter(|(a, st)| fde(*a, st, best_world) > f64::from(MISS_THRESHOLD))
        .count();
    // Collisions in the best world, scene frame.
    let paths: Vec<Vec<[f64; 2]>> = agents
        .iter()
        .map(|(a, _)| {
            let h = f64::from(input.agent_heading[*a]);
            let rotation = (libm::sin(h), libm::cos(h));
            (0..t)
                .map(|i| {
                    let p = &input.traj[((a * k + best_world) * t + i) * 2..][..2];
                    to_scene([p[0], p[1]], input.agent_origin[*a], rotation)
                })
                .collect()
        })
        .collect();
    let collided = (0..paths.len())
        .filter(|&x| {
            (0..paths.len()).any(|y| {
                y != x
                    && (0..t).any(|i| {
                        let (p, q) = (paths[x][i], paths[y][i]);
                        (p[0] - q[0]).hypot(p[1] - q[1]) < COLLISION_THRESHOLD
                    })
            })
        })
        .count();
    Some(SceneJoint {
        world_fde,
        world_ade,
        world_brier_fde,
        best_world,
        agents: agents.len(),
        missed,
        collided,
    })
}

/// The joint metrics over the scenes evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointMetrics {
    /// Scenes with at least one evaluated agent.
    pub scenes: usize,
    /// Their evaluated agents.
    pub agents: usize,
    /// avgMinFDE: the mean over scenes of the lowest world FDE (metres).
    pub avg_min_fde: f64,
    /// avgMinADE: the mean over scenes of the lowest world ADE (metres).
    pub avg_min_ade: f64,
    /// actorMR: the share of agents whose FDE in their scene's best world exceeds 2 m.
    pub actor_miss_rate: f64,
    /// avgBrierMinFDE: the mean over scenes of the best world's brier-FDE.
    pub avg_brier_min_fde: f64,
    /// The share of agents that collide with another in their scene's best world.
    pub actor_collision_rate: f64,
}

/// Joint metrics summed scene by scene: adding the scenes of a batch chunk by chunk (whole scenes
/// per chunk) in order gives exactly what one `evaluate_joint` over the whole batch gives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointSum {
    sums: JointMetrics,
    missed: usize,
    collided: usize,
}

impl JointSum {
    /// Adds every scene of `input`.
    pub fn add(&mut self, input: &JointInput) -> Result<()> {
        input.check()?;
        for s in 0..input.agent_offsets.len() - 1 {
            let Some(j) = scene_joint(input, s) else {
                continue;
            };
            let m = &mut self.sums;
            m.scenes += 1;
            m.agents += j.agents;
            m.avg_min_fde += j.world_fde[j.best_world];
            m.avg_min_ade += j.world_ade.iter().copied().fold(f64::INFINITY, f64::min);
            m.avg_brier_min_fde += j.world_brier_fde[j.best_world];
            self.missed += j.missed;
            self.collided += j.collided;
        }
        Ok(())
    }

    /// Adds the scenes of `batch` with predictions `traj` `[A, K, T, 2]` and mode logits `pi`
    /// `[A, K]` (None: the batch's own proposals and probabilities), as the per-agent
    /// `MetricsSum::add` takes them; a batch without `agent_offsets` is one agent per scene.
    pub fn add_batch(
        &mut self,
        batch: &SceneBatch,
        traj: &[f32],
        pi: Option<&[f32]>,
    ) -> Result<()> {
        let Some(gt) = batch.gt.as_deref() else {
            return Err(Error::Input(
                "the scene batch has no ground truth (`gt`), so there is nothing to score".into(),
            ));
        };
        let one_each: Vec<usize>;
        let agent_offsets = match batch.agent_offsets.as_deref() {
            Some(offsets) => offsets,
            None => {
                one_each = (0..=batch.agents()).collect();
                &one_each
            }
        };
        let prob = probabilities(batch, pi);
        self.add(&JointInput {
            modes: batch.modes,
            steps: batch.steps,
            agent_offsets,
            traj,
            prob: &prob,
            gt,
            gt_valid: batch.gt_valid.as_deref(),
            agent_origin: &batch.agent_origin,
            agent_heading: &batch.agent_heading,
        })
    }

    /// The averages over every scene (and agent) added.
    pub fn metrics(&self) -> JointMetrics {
        let mut m = self.sums;
        if m.scenes > 0 {
            let (scenes, agents) = (m.scenes as f64, m.agents as f64);
            m.avg_min_fde /= scenes;
            m.avg_min_ade /= scenes;
            m.avg_brier_min_fde /= scenes;
            m.actor_miss_rate = self.missed as f64 / agents;
            m.actor_collision_rate = self.collided as f64 / agents;
        }
        m
    }
}

/// The joint metrics of `input`'s scenes.
pub fn evaluate_joint(input: &JointInput) -> Result<JointMetrics> {
    let mut sum = JointSum::default();
    sum.add(input)?;
    Ok(sum.metrics())
}

#[cfg(test)]
#[path = "joint_tests.rs"]
mod tests;
