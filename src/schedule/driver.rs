//! Runs a batch through a backend under a policy: score, skip, iterate the scenes still running,
//! stop each one when its score falls, and assemble the output. Large batches run in chunks;
//! scenes are independent, so chunking never changes a result.

use super::backend::Backend;
use super::policy::Policy;
use crate::error::{Error, Result};
use crate::model::ModelConfig;
use crate::scene::{RefineOutput, SceneBatch};

/// Refines every scene of `batch` (already validated against `config`).
pub fn refine(
    backend: &mut dyn Backend,
    config: &ModelConfig,
    batch: &SceneBatch,
    policy: &Policy,
) -> Result<RefineOutput> {
    if policy.max_iterations > config.iterations {
        return Err(Error::Input(format!(
            "--max-iterations {} exceeds the {} iterations the weights were trained for",
            policy.max_iterations, config.iterations
        )));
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
    let (s, k, n) = (batch.scenes(), batch.modes, policy.max_iterations);
    let mut out = RefineOutput::new(s, k, batch.steps, config.segments, n);
    if s == 0 {
        return Ok(out);
    }
    let initial = backend.start(batch, n)?;
    let mut previous = Vec::with_capacity(s);
    let mut active = Vec::new();
    for scene in 0..s {
        let q = &initial[scene * k..(scene + 1) * k];
        out.scores[scene * (n + 1) * k..][..k].copy_from_slice(q);
        let reduced = policy.reduce.apply(q);
        previous.push(reduced);
        if policy.refines(reduced) {
            active.push(scene as u32);
        }
    }
    for iteration in 0..n {
        if active.is_empty() {
            break;
        }
        let scores = backend.iterate(batch, iteration, &active)?;
        let mut still = Vec::with_capacity(active.len());
        for (j, &scene) in active.iter().enumerate() {
            let scene = scene as usize;
            let q = &scores[j * k..(j + 1) * k];
            out.scores[(scene * (n + 1) + iteration + 1) * k..][..k].copy_from_slice(q);
            out.iterations[scene] = iteration as i32 + 1;
            let reduced = policy.reduce.apply(q);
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

/// A scene that ran no iteration returns its proposals, scale NaN, and `log(prob)` (or 0) logits.
fn keep_proposals_where_not_run(batch: &SceneBatch, out: &mut RefineOutput) {
    let (k, per) = (batch.modes, batch.modes * batch.steps * 2);
    for scene in 0..batch.scenes() {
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
