//! Runs a batch through a backend under a policy: score, skip, iterate the agents still running,
//! stop each one by the policy's stop rule on its own scores, and assemble the output. The scheduler's unit is the
//! agent (a row of the batch; one per scene in a one-agent batch): each agent's quality score
//! decides for it alone. Under a budget each round refines only the lowest-scored running agents
//! its share of the budget pays for. Large batches run in chunks of whole scenes; without a
//! budget agents are independent, so chunking never changes a result; with one, each chunk gets
//! the budget of its own agents (see `refine`). A joint backend (docs/joint.md) is scheduled per
//! scene instead (`schedule::joint`). Each chunk's decisions are a `Rounds` (`schedule::rounds`),
//! the same the pool (`schedule::pool`) runs side by side.

use super::backend::Backend;
use super::joint::check_joint_scenes;
use super::policy::Policy;
use super::rounds::Rounds;
use crate::error::{Error, Result};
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
    check_run(&*backend, config, batch, policy)?;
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

/// What `refine` and the pool check before running `batch`: the policy against the weights and
/// the batch against the schema, the weights and (joint) the backend's agents per scene.
pub(super) fn check_run(
    backend: &dyn Backend,
    config: &ModelConfig,
    batch: &SceneBatch,
    policy: &Policy,
) -> Result<()> {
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
    Ok(())
}

fn refine_chunk(
    backend: &mut dyn Backend,
    config: &ModelConfig,
    batch: &SceneBatch,
    policy: &Policy,
) -> Result<RefineOutput> {
    let (a, k, n) = (batch.agents(), batch.modes, policy.max_iterations);
    if a == 0 {
        return Ok(RefineOutput::new(a, k, batch.steps, config.segments, n));
    }
    let initial = backend.start(batch, n)?;
    let mut rounds = Rounds::new(batch, config, policy, backend.joint(), &initial)?;
    while let Some((iteration, agents)) = rounds.next_round() {
        let step = backend.iterate(batch, iteration, &agents)?;
        rounds.record(&step, &backend.describe())?;
    }
    let mut out = rounds.into_output();
    backend.finish(batch, &mut out)?;
    keep_proposals_where_not_run(batch, &mut out);
    Ok(out)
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
