//! Runs a batch through a backend under a policy: score, skip, iterate the agents still running,
//! stop each one by the policy's stop rule on its own scores, and assemble the output. The scheduler's unit is the
//! agent (a row of the batch; one per scene in a one-agent batch): each agent's quality score
//! decides for it alone. Under a budget each round refines only the lowest-scored running agents
//! its share of the budget pays for. Large batches run in chunks of whole scenes; without a
//! budget agents are independent, so chunking never changes a result; with one, each chunk gets
//! the budget of its own agents (see `refine`). A joint backend (docs/joint.md) is scheduled per
//! scene instead (`schedule::joint`).

use super::backend::Backend;
use super::joint::{check_joint_scenes, refine_chunk_joint};
use super::policy::Policy;
use crate::error::{Error, Result};
use crate::metrics::{probabilities, softmax};
use crate::model::ModelConfig;
use crate::scene::{RefineOutput, SceneBatch};

/// Refines every agent of `batch`, which must fit `config` and pass `SceneBatch::validate`
/// (the engine checks both; a batch that does not is an error here too).
///
/// Under a budget of B iterations per agent, the batch spends at most floor(B * A + 1e-6)
/// agent-iterations. Where the backend takes fewer scenes than the batch holds and the batch
/// runs in chunks of whole scenes, each chunk gets floor(B * A_c + 1e-6) of its own A_c agents, so
/// the bound holds for the whole batch; which agents get the iterations then depends on where
/// the chunks fall.
pub fn refine(
    backend: &mut dyn Backend,
    config: &ModelConfig,
    batch: &SceneBatch,
    policy: &Policy,
) -> Result<RefineOutput> {
    if policy.max_iterations > config.iterations {
        return Err(Error::Input(format!(
            "max_iterations = {} exceeds the {} iterations the weights were trained for",
            policy.max_iterations, config.iterations
        )));
    }
    policy.check()?;
    batch
        .validate()
        .map_err(|p| Error::input("scene batch", p))?;
    batch
        .check_model(config)
        .map_err(|p| Error::input("scene batch", p))?;
    if backend.joint() {
        check_joint_scenes(batch)?;
    }
    let chunk = backend.max_batch_scenes(batch).max(1);
    if batch.scenes() <= chunk {
        return refine_chunk(backend, config, batch, policy);
    }
    let mut out = RefineOutput::new(
        0,
        batch.modes,
        batch.steps,
        config.segments,
        policy.max_iterations,
    );
    let all: Vec<usize> = (0..batch.scenes()).collect();
    for part in all.chunks(chunk) {
        out.append(refine_chunk(backend, config, &batch.select(part), policy)?);
    }
    Ok(out)
}

fn refine_chunk(
    backend: &mut dyn Backend,
    config: &ModelConfig,
    batch: &SceneBatch,
    policy: &Policy,
) -> Result<RefineOutput> {
    if backend.joint() {
        return refine_chunk_joint(backend, config, batch, policy);
    }
    let (s, k, n) = (batch.agents(), batch.modes, policy.max_iterations);
    let mut out = RefineOutput::new(s, k, batch.steps, config.segments, n);
    if s == 0 {
        return Ok(out);
    }
    let initial = backend.start(batch, n)?;
    let prob = probabilities(batch, None);
    let mut previous = Vec::with_capacity(s);
    let mut active = Vec::new();
    for scene in 0..s {
        let q = &initial[scene * k..(scene + 1) * k];
        out.scores[scene * (n + 1) * k..][..k].copy_from_slice(q);
        let reduced = policy.reduce.apply(q, &prob[scene * k..(scene + 1) * k]);
        previous.push(reduced);
        if policy.refines(reduced) {
            active.push(scene as u32);
        }
    }
    let mut remaining = policy.total_budget(s);
    for iteration in 0..n {
        if let Some(r) = remaining.as_mut() {
            let quota = policy.round_quota(*r, n - iteration);
            active = lowest_scored(&active, &previous, quota);
            *r -= active.len() as u64;
        }
        if active.is_empty() {
            break;
        }
        let step = backend.iterate(batch, iteration, &active)?;
        if step.scores.len() != active.len() * k || step.pi.len() != active.len() * k {
            return Err(Error::Device(format!(
                "{} returned {} scores and {} logits for {} active scenes of {k} modes",
                backend.describe(),
                step.scores.len(),
                step.pi.len(),
                active.len()
            )));
        }
        let mut still = Vec::with_capacity(active.len());
        for (j, &scene) in active.iter().enumerate() {
            let scene = scene as usize;
            let q = &step.scores[j * k..(j + 1) * k];
            out.scores[(scene * (n + 1) + iteration + 1) * k..][..k].copy_from_slice(q);
            out.iterations[scene] = iteration as i32 + 1;
            let reduced = policy
                .reduce
                .apply(q, &softmax(&step.pi[j * k..(j + 1) * k]));
            if policy.continues(previous[scene], reduced) {
                still.push(scene as u32);
            }
            previous[scene] = reduced;
        }
        active = still;
    }
    backend.finish(batch, &mut out)?;
    keep_proposals_where_not_run(batch, &mut out);
    Ok(out)
}

/// The at most `quota` scenes of `running` (ascending) with the lowest current scores (ties: the
/// lower scene index), ascending.
fn lowest_scored(running: &[u32], score: &[f32], quota: u64) -> Vec<u32> {
    if running.len() as u64 <= quota {
        return running.to_vec();
    }
    let mut order = running.to_vec();
    order.sort_by(|&a, &b| {
        score[a as usize]
            .total_cmp(&score[b as usize])
            .then(a.cmp(&b))
    });
    order.truncate(quota as usize);
    order.sort_unstable();
    order
}

/// A scene that ran no iteration returns its proposals, scale NaN, and `log(prob)` (or 0) logits.
pub(super) fn keep_proposals_where_not_run(batch: &SceneBatch, out: &mut RefineOutput) {
    let (k, per) = (batch.modes, batch.modes * batch.steps * 2);
    for scene in 0..batch.agents() {
        if out.iterations[scene] != 0 {
            continue;
        }
        out.traj[scene * per..(scene + 1) * per].copy_from_slice(batch.traj_of(scene));
        out.scale[scene * per..(scene + 1) * per].fill(f32::NAN);
        let pi = &mut out.pi[scene * k..(scene + 1) * k];
        match &batch.prob {
            Some(prob) => pi
                .iter_mut()
                .zip(&prob[scene * k..])
                .for_each(|(l, p)| *l = p.ln()),
            None => pi.fill(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowest_scored_keeps_the_lowest_and_breaks_ties_by_index() {
        let score = [0.5, 0.1, 0.3, 0.1, 0.9];
        assert_eq!(lowest_scored(&[0, 1, 2, 3, 4], &score, 2), vec![1, 3]);
        assert_eq!(lowest_scored(&[0, 2, 3, 4], &score, 2), vec![2, 3]);
        assert_eq!(
            lowest_scored(&[0, 1, 3], &score, 1),
            vec![1],
            "tie: lower index"
        );
        assert_eq!(lowest_scored(&[0, 4], &score, 5), vec![0, 4]);
        assert!(lowest_scored(&[0, 4], &score, 0).is_empty());
    }
}
