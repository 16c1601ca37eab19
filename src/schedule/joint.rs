//! Scheduling the joint model (docs/joint.md, "Scores and scheduling"; docs/scheduling.md): a
//! scene's agents are refined together or not at all, so Algorithm 1, the stop rules and the
//! budget decide per scene. Each agent's K mode scores are reduced as for the official model
//! (`Policy::reduce`), then the agents' numbers to one per scene (`Policy::agents`, an
//! `AgentReduce`). A budget counts agent-iterations: a round refines the lowest-scored running
//! scenes whose agents fit its quota, so a batch never spends more than floor(B x A).

use crate::error::{Error, Result};
use crate::model::MAX_JOINT_AGENTS;
use crate::scene::{SceneBatch, schema};

/// How the agents' reduced scores of a scene become the scene's one decision score.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentReduce {
    /// The mean over the scene's agents (the default, `DEFAULT_AGENT_REDUCE`): the scene's
    /// quality as the joint metrics average it.
    Mean,
    /// The lowest agent's: a scene is skipped, or stops, only when every agent would be.
    Min,
    /// The highest agent's.
    Max,
}

/// The engine's default reduction over agents, the one place it is set. The mean, as the joint
/// benchmarks average over a scene's agents (avgMinFDE); no trained joint weights have measured
/// the choice yet (docs/joint.md).
pub const DEFAULT_AGENT_REDUCE: AgentReduce = AgentReduce::Mean;

impl Default for AgentReduce {
    fn default() -> Self {
        DEFAULT_AGENT_REDUCE
    }
}

impl AgentReduce {
    /// Every reduction (what `FromStr` accepts, by `name`).
    pub const ALL: [AgentReduce; 3] = [Self::Mean, Self::Min, Self::Max];

    /// The scene's score from its agents' reduced scores (at least one).
    pub fn apply(self, agents: &[f32]) -> f32 {
        match self {
            Self::Mean => agents.iter().sum::<f32>() / agents.len().max(1) as f32,
            Self::Min => agents.iter().copied().fold(f32::INFINITY, f32::min),
            Self::Max => agents.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        }
    }

    /// The reduction's name, as `FromStr` parses it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mean => "mean",
            Self::Min => "min",
            Self::Max => "max",
        }
    }
}

named_choice!(AgentReduce, "agent reduction", "mean, min or max");

/// Refuses a scene of more than `MAX_JOINT_AGENTS` agents, naming it.
pub fn check_joint_scenes(batch: &SceneBatch) -> Result<()> {
    match (0..batch.scenes()).find(|&s| batch.agent_range(s).len() > MAX_JOINT_AGENTS) {
        None => Ok(()),
        Some(s) => Err(Error::Tensor {
            input: "scene batch".to_string(),
            tensor: schema::AGENT_OFFSETS.to_string(),
            problem: format!(
                "scene {s} has {} agents, but the joint model refines at most {MAX_JOINT_AGENTS} \
                 agents per scene (split the scene, or refine it with official weights)",
                batch.agent_range(s).len()
            ),
        }),
    }
}

/// The running scenes (ascending) a round of `quota` agent-iterations refines: in order of
/// their scores (lowest first; ties: the lower scene), each whose agents still fit the quota;
/// where none fits, the lowest-scored one that fits the `remaining` budget (so a round refines
/// a scene whenever the budget pays for one). Ascending.
pub(super) fn lowest_scored_fitting(
    running: &[usize],
    score: &[f32],
    sizes: &[usize],
    quota: u64,
    remaining: u64,
) -> Vec<usize> {
    let mut order = running.to_vec();
    order.sort_by(|&a, &b| score[a].total_cmp(&score[b]).then(a.cmp(&b)));
    let mut picked = Vec::new();
    let mut used = 0u64;
    for &s in &order {
        if used + sizes[s] as u64 <= quota {
            used += sizes[s] as u64;
            picked.push(s);
        }
    }
    if picked.is_empty()
        && let Some(&s) = order.iter().find(|&&s| sizes[s] as u64 <= remaining)
    {
        picked.push(s);
    }
    picked.sort_unstable();
    picked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reductions_over_agents() {
        let q = [0.2, 0.8, 0.5];
        assert!((AgentReduce::Mean.apply(&q) - 0.5).abs() < 1e-7);
        assert_eq!(AgentReduce::Min.apply(&q), 0.2);
        assert_eq!(AgentReduce::Max.apply(&q), 0.8);
        for r in AgentReduce::ALL {
            assert_eq!(r.apply(&[0.3]), 0.3, "{r} of one agent is its score");
            assert_eq!(r.to_string().parse::<AgentReduce>(), Ok(r));
        }
        assert!("median".parse::<AgentReduce>().is_err());
    }

    #[test]
    fn a_round_takes_the_lowest_scored_scenes_that_fit() {
        let score = [0.5, 0.1, 0.3, 0.2];
        let sizes = [1, 4, 2, 3];
        // Order by score: 1 (4 agents), 3 (3), 2 (2), 0 (1).
        assert_eq!(
            lowest_scored_fitting(&[0, 1, 2, 3], &score, &sizes, 5, 10),
            [0, 1]
        );
        assert_eq!(
            lowest_scored_fitting(&[0, 1, 2, 3], &score, &sizes, 6, 10),
            [1, 2]
        );
        assert_eq!(
            lowest_scored_fitting(&[0, 2, 3], &score, &sizes, 10, 10),
            [0, 2, 3]
        );
        // Nothing fits a quota of 1 but scene 0: taken; with the quota below every scene the
        // lowest-scored that the remaining budget pays for.
        assert_eq!(lowest_scored_fitting(&[1, 2, 3], &score, &sizes, 1, 3), [3]);
        assert!(lowest_scored_fitting(&[1, 2, 3], &score, &sizes, 1, 1).is_empty());
    }
}
