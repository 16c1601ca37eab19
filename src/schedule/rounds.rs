//! One batch's schedule as a state machine: from the initial scores, which agents each round runs
//! (the skip rule, the stop rule and a budget's quota), and what each round's scores decide. The
//! chunked driver (`driver::refine`) runs one `Rounds` at a time; the pool (`pool::refine_pooled`)
//! runs several side by side, each at its own iteration, so both take exactly the same decisions.
//! The unit of a decision is an agent for official weights and a scene for joint weights
//! (docs/joint.md): a unit's score is `Policy::agents` over its agents' reduced scores (for a
//! unit of one agent, that agent's score).

use std::ops::Range;

use super::backend::Iterated;
use super::joint::lowest_scored_fitting;
use super::policy::Policy;
use crate::error::{Error, Result};
use crate::metrics::{probabilities, softmax};
use crate::model::ModelConfig;
use crate::scene::{RefineOutput, SceneBatch};

/// The schedule of one started batch.
pub(super) struct Rounds {
    policy: Policy,
    /// The agent rows of each unit (one agent each, or a scene's agents).
    units: Vec<Range<usize>>,
    /// Whether every unit is one agent (official weights).
    single: bool,
    modes: usize,
    /// Each unit's current reduced score.
    previous: Vec<f32>,
    /// The units still running, ascending.
    active: Vec<usize>,
    /// The units the round handed out by `next_round` runs, awaiting `record`.
    running: Vec<usize>,
    remaining: Option<u64>,
    /// The iteration the next round runs (0-based).
    iteration: usize,
    out: RefineOutput,
}

impl Rounds {
    /// The schedule of `batch` from its initial scores `[A, K]`; `joint`: decide per scene.
    pub fn new(
        batch: &SceneBatch,
        config: &ModelConfig,
        policy: &Policy,
        joint: bool,
        initial: &[f32],
    ) -> Result<Self> {
        let (a, k, n) = (batch.agents(), batch.modes, policy.max_iterations);
        if initial.len() != a * k {
            return Err(Error::Device(format!(
                "the backend returned {} initial scores for {a} agents of {k} modes",
                initial.len()
            )));
        }
        let mut out = RefineOutput::new(a, k, batch.steps, config.segments, n);
        let units: Vec<Range<usize>> = if joint {
            (0..batch.scenes()).map(|s| batch.agent_range(s)).collect()
        } else {
            (0..a).map(|agent| agent..agent + 1).collect()
        };
        let prob = probabilities(batch, None);
        let mut rounds = Self {
            policy: policy.clone(),
            single: !joint,
            modes: k,
            previous: Vec::with_capacity(units.len()),
            active: Vec::new(),
            running: Vec::new(),
            remaining: policy.total_budget(a),
            iteration: 0,
            out: RefineOutput::default(),
            units: Vec::new(),
        };
        for agent in 0..a {
            out.scores[agent * (n + 1) * k..][..k].copy_from_slice(&initial[agent * k..][..k]);
        }
        for (u, range) in units.iter().enumerate() {
            let reduced = rounds.unit_score(range.clone(), |agent| {
                let at = agent * k..(agent + 1) * k;
                policy.reduce.apply(&initial[at.clone()], &prob[at])
            });
            rounds.previous.push(reduced);
            if policy.refines(reduced) {
                rounds.active.push(u);
            }
        }
        rounds.units = units;
        rounds.out = out;
        Ok(rounds)
    }

    /// A unit's score from its agents' reduced scores.
    fn unit_score(&self, agents: Range<usize>, reduced: impl Fn(usize) -> f32) -> f32 {
        if agents.len() == 1 && self.single {
            return reduced(agents.start);
        }
        let scores: Vec<f32> = agents.map(reduced).collect();
        self.policy.agents.apply(&scores)
    }

    /// The next round: its iteration and the agents it runs (ascending), or `None` when the
    /// batch is done. Spends the round's share of a budget.
    pub fn next_round(&mut self) -> Option<(usize, Vec<u32>)> {
        let n = self.policy.max_iterations;
        if self.iteration >= n {
            return None;
        }
        if let Some(r) = self.remaining.as_mut() {
            let quota = self.policy.round_quota(*r, n - self.iteration);
            self.active = if self.single {
                lowest_scored(&self.active, &self.previous, quota)
            } else {
                let sizes: Vec<usize> = self.units.iter().map(Range::len).collect();
                lowest_scored_fitting(&self.active, &self.previous, &sizes, quota, *r)
            };
            *r -= self
                .active
                .iter()
                .map(|&u| self.units[u].len() as u64)
                .sum::<u64>();
        }
        if self.active.is_empty() {
            return None;
        }
        self.running = std::mem::take(&mut self.active);
        let agents = self
            .running
            .iter()
            .flat_map(|&u| self.units[u].clone().map(|a| a as u32))
            .collect();
        Some((self.iteration, agents))
    }

    /// The agents the round handed out runs (for sizing a pooled step).
    pub fn running_agents(&self) -> usize {
        self.running.iter().map(|&u| self.units[u].len()).sum()
    }

    /// Records the round's scores and logits (row j: the round's j-th agent) and decides which
    /// units go on; `backend` names the path in an error.
    pub fn record(&mut self, step: &Iterated, backend: &str) -> Result<()> {
        let (k, n, i) = (self.modes, self.policy.max_iterations, self.iteration);
        let rows = self.running_agents();
        if step.scores.len() != rows * k || step.pi.len() != rows * k {
            return Err(Error::Device(format!(
                "{backend} returned {} scores and {} logits for {rows} active agents of {k} modes",
                step.scores.len(),
                step.pi.len(),
            )));
        }
        let running = std::mem::take(&mut self.running);
        let mut still = Vec::with_capacity(running.len());
        let mut first_row = 0;
        for u in running {
            let range = self.units[u].clone();
            for (j, agent) in (first_row..).zip(range.clone()) {
                let q = &step.scores[j * k..(j + 1) * k];
                self.out.scores[(agent * (n + 1) + i + 1) * k..][..k].copy_from_slice(q);
                self.out.iterations[agent] = i as i32 + 1;
            }
            let reduced = self.unit_score(range.clone(), |agent| {
                let j = first_row + (agent - range.start);
                let q = &step.scores[j * k..(j + 1) * k];
                self.policy
                    .reduce
                    .apply(q, &softmax(&step.pi[j * k..(j + 1) * k]))
            });
            if self.policy.continues(self.previous[u], reduced) {
                still.push(u);
            }
            self.previous[u] = reduced;
            first_row += range.len();
        }
        self.active = still;
        self.iteration += 1;
        Ok(())
    }

    /// The output so far (scores and iterations), for the backend's `finish` to complete.
    pub fn into_output(self) -> RefineOutput {
        self.out
    }
}

/// The at most `quota` scenes of `running` (ascending) with the lowest current scores (ties: the
/// lower scene index), ascending.
fn lowest_scored(running: &[usize], score: &[f32], quota: u64) -> Vec<usize> {
    if running.len() as u64 <= quota {
        return running.to_vec();
    }
    let mut order = running.to_vec();
    order.sort_by(|&a, &b| score[a].total_cmp(&score[b]).then(a.cmp(&b)));
    order.truncate(quota as usize);
    order.sort_unstable();
    order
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
