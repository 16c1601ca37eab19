//! Continuous (iteration-level) batching: a pool of started groups (consecutive scene batches
//! read from a stream), each at its own iteration, run one step at a time over the running
//! agents of every group together and refilled from the stream, so that while adaptive
//! refinement or a budget stops agents each step still runs about `width` agents. Each group's
//! decisions are its own `Rounds`, exactly those of the chunked driver on that group, so every
//! output is the chunked path's, to the bit, with or without a budget: a budget is shared within
//! each group, floor(B x A_g + 1e-6) among its A_g agents (docs/scheduling.md, "Continuous
//! batching"). Outputs leave in stream order.

use std::collections::{BTreeMap, VecDeque};

use super::backend::{Backend, Iterated, PoolPart};
use super::driver::{check_run, keep_proposals_where_not_run, refine};
use super::policy::Policy;
use super::rounds::Rounds;
use crate::error::{Error, Result};
use crate::model::ModelConfig;
use crate::scene::{RefineOutput, SceneBatch};

/// How a stream is batched.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Pooling {
    /// Agents a step aims at: groups are admitted while the next step runs fewer. 0: no pool,
    /// each group refined alone (today's chunked path), as on a backend that does not pool.
    pub width: usize,
    /// Keep every step's rows in `PoolStats::rows` (for the cost model; memory grows with the run).
    pub record: bool,
}

/// One agent of a step: its group (stream order), its agent index in the group and its
/// iteration (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepRow {
    /// The group, counted from 0 in stream order.
    pub group: u32,
    /// The agent's row in its group.
    pub agent: u32,
    /// The iteration it ran (0-based).
    pub iteration: u32,
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Backend starts (groups, and the pieces of groups larger than the backend takes).
    pub starts: u64,
    /// Points of the run at which at least one start happened (a GPU pool would upload and
    /// start those groups together).
    pub admissions: u64,
    /// Iteration steps: one backend call each.
    pub steps: u64,
    /// Agent-iterations the steps ran.
    pub agent_iterations: u64,
    /// The most agents one step ran.
    pub widest_step: u64,
    /// With `Pooling::record`: each step's rows.
    pub rows: Vec<Vec<StepRow>>,
}

impl PoolStats {
    fn count_step(&mut self, rows: usize) {
        self.steps += 1;
        self.agent_iterations += rows as u64;
        self.widest_step = self.widest_step.max(rows as u64);
    }
}

/// Refines every group `groups` yields (consecutive scene batches of one stream) under `policy`,
/// handing each group's output to `sink` in stream order. With `pooling.width > 0` on a backend
/// that pools (`Backend::pools`) the groups run side by side; otherwise one after another through
/// `refine`: the same outputs either way. On an error nothing more reaches `sink`.
pub fn refine_pooled(
    backend: &mut dyn Backend,
    config: &ModelConfig,
    policy: &Policy,
    pooling: Pooling,
    groups: &mut dyn Iterator<Item = Result<SceneBatch>>,
    sink: &mut dyn FnMut(&SceneBatch, RefineOutput) -> Result<()>,
) -> Result<PoolStats> {
    if pooling.width == 0 || !backend.pools() {
        return refine_one_by_one(backend, config, policy, pooling.record, groups, sink);
    }
    backend.pool_reset();
    let n = policy.max_iterations;
    let result = Pool {
        backend,
        config,
        policy,
        width: pooling.width,
        hold: pooling.width.saturating_mul(n + 1),
        record: pooling.record,
        stats: PoolStats::default(),
        members: Vec::new(),
        waiting: BTreeMap::new(),
        ahead: VecDeque::new(),
        next_seq: 0,
        next_write: 0,
        exhausted: false,
    }
    .run(groups, sink);
    backend.pool_reset();
    result
}

/// Today's chunked path over a stream, with its steps counted (and recorded) from the outputs.
fn refine_one_by_one(
    backend: &mut dyn Backend,
    config: &ModelConfig,
    policy: &Policy,
    record: bool,
    groups: &mut dyn Iterator<Item = Result<SceneBatch>>,
    sink: &mut dyn FnMut(&SceneBatch, RefineOutput) -> Result<()>,
) -> Result<PoolStats> {
    let mut stats = PoolStats::default();
    for (seq, group) in groups.enumerate() {
        let batch = group?;
        let out = refine(backend, config, &batch, policy)?;
        // `refine` cuts the group as `Pool::cut` does; each piece's rounds run while any of
        // its agents does (once no agent runs, none runs again).
        let most = backend.max_batch_scenes(&batch).max(1);
        let mut first_scene = 0;
        while first_scene < batch.scenes() {
            let last = (first_scene + most).min(batch.scenes());
            let agents = batch.agent_range(first_scene).start..batch.agent_range(last - 1).end;
            let ran = |a: usize| out.iterations[a].max(0) as usize;
            let rounds = agents.clone().map(ran).max().unwrap_or(0);
            stats.starts += 1;
            stats.admissions += 1;
            for i in 0..rounds {
                let rows: Vec<StepRow> = agents
                    .clone()
                    .filter(|&a| ran(a) > i)
                    .map(|a| StepRow {
                        group: seq as u32,
                        agent: a as u32,
                        iteration: i as u32,
                    })
                    .collect();
                stats.count_step(rows.len());
                if record {
                    stats.rows.push(rows);
                }
            }
            first_scene = last;
        }
        sink(&batch, out)?;
    }
    Ok(stats)
}

/// A started group (or piece of one).
struct Member {
    seq: usize,
    /// Where the piece's agents start in its group.
    offset: usize,
    slot: usize,
    batch: SceneBatch,
    rounds: Rounds,
    /// The round handed out and not yet run: its iteration and agents.
    round: Option<(usize, Vec<u32>)>,
}

/// A group's output, assembled piece by piece.
struct Assembly {
    batch: SceneBatch,
    out: RefineOutput,
    pieces_left: usize,
}

/// A group read from the stream, cut into pieces of whole scenes the backend takes at once.
struct Ahead {
    seq: usize,
    offset: usize,
    piece: SceneBatch,
}

struct Pool<'a> {
    backend: &'a mut dyn Backend,
    config: &'a ModelConfig,
    policy: &'a Policy,
    width: usize,
    /// The most agents the pool holds (running, or finished and waiting for an earlier group),
    /// beyond the first group: a group waits only while an earlier one runs, at most N steps.
    hold: usize,
    record: bool,
    stats: PoolStats,
    /// Running pieces, in admission order.
    members: Vec<Member>,
    /// Groups started and not yet written, by sequence number.
    waiting: BTreeMap<usize, Assembly>,
    ahead: VecDeque<Ahead>,
    next_seq: usize,
    next_write: usize,
    /// Whether the stream has yielded its last group.
    exhausted: bool,
}

impl Pool<'_> {
    fn run(
        mut self,
        groups: &mut dyn Iterator<Item = Result<SceneBatch>>,
        sink: &mut dyn FnMut(&SceneBatch, RefineOutput) -> Result<()>,
    ) -> Result<PoolStats> {
        loop {
            self.hand_out_rounds()?;
            self.admit(groups)?;
            self.flush(sink)?;
            if self.members.is_empty() {
                if self.exhausted && self.ahead.is_empty() {
                    return match self.waiting.is_empty() {
                        true => Ok(self.stats),
                        false => Err(Error::Device("the pool ended with groups unwritten".into())),
                    };
                }
                continue;
            }
            self.step()?;
        }
    }

    /// Writes the finished groups that are next in stream order.
    fn flush(
        &mut self,
        sink: &mut dyn FnMut(&SceneBatch, RefineOutput) -> Result<()>,
    ) -> Result<()> {
        while self
            .waiting
            .get(&self.next_write)
            .is_some_and(|g| g.pieces_left == 0)
        {
            if let Some(group) = self.waiting.remove(&self.next_write) {
                sink(&group.batch, group.out)?;
            }
            self.next_write += 1;
        }
        Ok(())
    }

    /// Agents the pool holds: every group read and not yet written (the one read ahead too).
    fn held(&self) -> usize {
        self.waiting.values().map(|g| g.batch.agents()).sum()
    }

    /// Agents the next step runs.
    fn next_width(&self) -> usize {
        self.members
            .iter()
            .filter_map(|m| m.round.as_ref().map(|(_, a)| a.len()))
            .sum()
    }

    /// Starts the next pieces while the next step runs fewer than `width` agents and the pool
    /// holds fewer than `hold` (the first piece always); each gets its first round.
    fn admit(&mut self, groups: &mut dyn Iterator<Item = Result<SceneBatch>>) -> Result<()> {
        let mut admitted = false;
        while self.next_width() < self.width {
            if self.ahead.is_empty() && !self.read(groups)? {
                break;
            }
            let Some(next) = self.ahead.front() else {
                break;
            };
            // Two of the largest pieces always fit, so that a group can start beside the last.
            if !self.members.is_empty() && self.held() > self.hold.max(2 * next.piece.agents()) {
                break;
            }
            let slot = (0..)
                .find(|s| self.members.iter().all(|m| m.slot != *s))
                .unwrap_or(0);
            let n = self.policy.max_iterations;
            let Some(initial) = self.backend.pool_start(slot, &next.piece, n)? else {
                if self.members.is_empty() {
                    return Err(Error::Device(format!(
                        "{} refused {} agents while holding none",
                        self.backend.describe(),
                        next.piece.agents()
                    )));
                }
                break;
            };
            let Some(Ahead { seq, offset, piece }) = self.ahead.pop_front() else {
                break;
            };
            let joint = self.backend.joint();
            let mut rounds = Rounds::new(&piece, self.config, self.policy, joint, &initial)?;
            let round = rounds.next_round();
            admitted = true;
            self.stats.starts += 1;
            let member = Member {
                seq,
                offset,
                slot,
                batch: piece,
                rounds,
                round,
            };
            if member.round.is_some() {
                self.members.push(member);
            } else {
                self.finish(member)?;
            }
        }
        self.stats.admissions += u64::from(admitted);
        Ok(())
    }

    /// Reads the next group into `ahead`, cut into pieces the backend takes at once (as the
    /// chunked driver cuts it); false at the end of the stream.
    fn read(&mut self, groups: &mut dyn Iterator<Item = Result<SceneBatch>>) -> Result<bool> {
        if self.exhausted {
            return Ok(false);
        }
        let Some(group) = groups.next() else {
            self.exhausted = true;
            return Ok(false);
        };
        let batch = group?;
        check_run(&*self.backend, self.config, &batch, self.policy)?;
        let seq = self.next_seq;
        self.next_seq += 1;
        let most = self.backend.max_batch_scenes(&batch).max(1);
        let all: Vec<usize> = (0..batch.scenes()).collect();
        let pieces: Vec<&[usize]> = all.chunks(most).collect();
        let (k, n) = (batch.modes, self.policy.max_iterations);
        let out = RefineOutput::new(0, k, batch.steps, self.config.segments, n);
        let pieces_left = if batch.agents() == 0 { 0 } else { pieces.len() };
        if pieces_left > 0 {
            for part in &pieces {
                self.ahead.push_back(Ahead {
                    seq,
                    offset: batch.agent_range(part[0]).start,
                    piece: if pieces.len() == 1 {
                        batch.clone()
                    } else {
                        batch.select(part)
                    },
                });
            }
        }
        let group = Assembly {
            batch,
            out,
            pieces_left,
        };
        self.waiting.insert(seq, group);
        Ok(true)
    }

    /// Gives every running piece its next round; finishes the pieces that have none.
    fn hand_out_rounds(&mut self) -> Result<()> {
        let mut at = 0;
        while at < self.members.len() {
            let member = &mut self.members[at];
            if member.round.is_none() {
                member.round = member.rounds.next_round();
            }
            if member.round.is_some() {
                at += 1;
                continue;
            }
            let member = self.members.remove(at);
            self.finish(member)?;
        }
        Ok(())
    }

    /// Reads a piece's final state into its group's output and frees its slot.
    fn finish(&mut self, member: Member) -> Result<()> {
        let Member {
            seq,
            slot,
            batch,
            rounds,
            ..
        } = member;
        let mut out = rounds.into_output();
        self.backend.pool_finish(slot, &batch, &mut out)?;
        keep_proposals_where_not_run(&batch, &mut out);
        let Some(group) = self.waiting.get_mut(&seq) else {
            return Err(Error::Device(format!("group {seq} finished twice")));
        };
        // Pieces start and finish in order, so appending keeps the group's agent order.
        group.out.append(out);
        group.pieces_left -= 1;
        Ok(())
    }

    /// One backend call over every running piece's round.
    fn step(&mut self) -> Result<()> {
        let mut parts = Vec::with_capacity(self.members.len());
        for m in &self.members {
            if let Some((iteration, active)) = &m.round {
                parts.push(PoolPart {
                    slot: m.slot,
                    batch: &m.batch,
                    iteration: *iteration,
                    active,
                });
            }
        }
        let rows: usize = parts.iter().map(|p| p.active.len()).sum();
        let step = self.backend.pool_iterate(&parts)?;
        let k = self.members.first().map_or(0, |m| m.batch.modes);
        if step.scores.len() != rows * k || step.pi.len() != rows * k {
            return Err(Error::Device(format!(
                "{} returned {} scores and {} logits for a pooled step of {rows} agents of {k} \
                 modes",
                self.backend.describe(),
                step.scores.len(),
                step.pi.len()
            )));
        }
        self.stats.count_step(rows);
        let describe = self.backend.describe();
        let mut logged = Vec::with_capacity(if self.record { rows } else { 0 });
        let mut first = 0;
        for m in &mut self.members {
            let Some((iteration, active)) = m.round.take() else {
                continue;
            };
            if self.record {
                logged.extend(active.iter().map(|&a| StepRow {
                    group: m.seq as u32,
                    agent: (m.offset + a as usize) as u32,
                    iteration: iteration as u32,
                }));
            }
            let span = first * k..(first + active.len()) * k;
            let part = Iterated {
                scores: step.scores[span.clone()].to_vec(),
                pi: step.pi[span].to_vec(),
            };
            m.rounds.record(&part, &describe)?;
            first += active.len();
        }
        if self.record {
            self.stats.rows.push(logged);
        }
        Ok(())
    }
}
