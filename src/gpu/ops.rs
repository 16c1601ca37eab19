//! The GPU path as one op list (ggml's op table is the model). Every kernel module exports its
//! `OP` (label, binding table, workgroup rule, the resource it writes) and its params; an `Op`
//! is one dispatch of one of them. An iteration's dispatches are `Op::iteration`, the stages every
//! path runs (`cpu::stages::Stage::iteration`) less the one without a kernel; the backend writes
//! one params record per op and records the ops in that order (no record depends on the iteration:
//! each active row carries its own, `upload::ActiveRow`, so one set serves a pooled step), the trace reads each op's output
//! after it runs, the cost model counts the same list, and what a device must offer (storage and
//! uniform bindings per stage) is counted from the tables.

use bytemuck::Pod;

use super::attend::{self, AttendJob, AttendKernels, AttendKind};
use super::bindings::{Access, BatchShape, Binding};
use super::context::GpuContext;
use super::pipelines::{Kernel, KernelOp};
use super::weights::PackedWeights;
use super::{anchors, head, interact, start, update};
use crate::cpu::stages::Stage;
use crate::error::Result;
use crate::model::{ModelConfig, Weights};

/// One dispatch: a kernel, and the segment block it runs for where it runs per block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    Start,
    Anchors,
    Attend(usize),
    Update(usize),
    Head,
    /// The joint model's interaction step of a block (before its `Attend`), and the copy of
    /// its new states into the state buffer.
    Interact(usize),
    InteractApply(usize),
}

/// What an op's params record is made from.
pub struct Step<'a> {
    pub config: &'a ModelConfig,
    pub packed: &'a PackedWeights,
    pub shape: &'a BatchShape,
    /// Rows dispatched over: the started batch's agents for `Start`, the active rows otherwise
    /// (each with its own iteration, in the active list).
    pub rows: usize,
    /// `Start`: the started batch's first row in the state buffers.
    pub first_row: usize,
}

fn record<T: Pod>(params: &T) -> Vec<u8> {
    bytemuck::bytes_of(params).to_vec()
}

impl Op {
    /// An iteration's dispatches with `segments` blocks, in the order they run.
    pub fn iteration(segments: usize) -> Vec<Op> {
        Stage::iteration(segments)
            .filter_map(Op::of_stage)
            .collect()
    }

    /// An iteration's dispatches with the joint model's interaction step (and its copy) before
    /// each block's attention.
    pub fn joint_iteration(segments: usize) -> Vec<Op> {
        Op::iteration(segments)
            .into_iter()
            .flat_map(|op| match op {
                Op::Attend(s) => vec![Op::Interact(s), Op::InteractApply(s), op],
                _ => vec![op],
            })
            .collect()
    }

    /// The op that computes `stage` (none for the trajectories, which the updates leave in
    /// place).
    pub fn of_stage(stage: Stage) -> Option<Op> {
        match stage {
            Stage::Anchors => Some(Op::Anchors),
            Stage::Attend(s) => Some(Op::Attend(s)),
            Stage::Update(s) => Some(Op::Update(s)),
            Stage::Trajectories => None,
            Stage::Head => Some(Op::Head),
        }
    }

    pub fn kernel(self) -> &'static KernelOp {
        match self {
            Op::Start => &start::OP,
            Op::Anchors => &anchors::OP,
            Op::Attend(_) => &attend::OP,
            Op::Update(_) => &update::OP,
            Op::Head => &head::OP,
            Op::Interact(_) => &interact::OP,
            Op::InteractApply(_) => &interact::APPLY_OP,
        }
    }

    /// Its workgroups over `rows` rows of `modes` modes.
    pub fn workgroups(self, rows: usize, modes: usize) -> [u32; 3] {
        self.kernel().grid.workgroups(rows, modes)
    }

    /// Its params record.
    pub fn params(self, step: &Step) -> Vec<u8> {
        let (config, packed, shape) = (step.config, step.packed, step.shape);
        let k = shape.modes;
        match self {
            Op::Start => record(&start::params(
                &packed.shared,
                step.first_row,
                step.rows,
                k,
                shape.embed_dim,
            )),
            Op::Anchors => record(&anchors::params(config, step.rows, k)),
            Op::Attend(s) => record(&attend::params(
                config,
                &packed.blocks[s],
                s,
                shape.max_iterations,
                k,
            )),
            Op::Update(s) => record(&update::params(
                config,
                &packed.shared,
                &packed.blocks[s],
                s,
                k,
            )),
            Op::Head => record(&head::params(&packed.shared, step.rows, k)),
            Op::Interact(s) => match packed.interaction.get(s) {
                Some(block) => record(&interact::params(config, block, s, k)),
                None => Vec::new(),
            },
            Op::InteractApply(_) => record(&interact::apply_params(k)),
        }
    }
}

/// Every binding table a backend can build its kernels from.
pub const TABLES: [&[Binding]; 8] = [
    start::OP.bindings,
    anchors::OP.bindings,
    attend::OP.bindings,
    attend::PER_NEIGHBOUR_BINDINGS,
    update::OP.bindings,
    head::OP.bindings,
    interact::OP.bindings,
    interact::APPLY_OP.bindings,
];

/// The most bindings of one kind (`storage`: read or written storage buffers; else uniform
/// windows) that one kernel declares.
pub fn most_bindings(storage: bool) -> u32 {
    let count = |table: &[Binding]| {
        let windows = table
            .iter()
            .filter(|b| matches!(b.access, Access::Window { .. }))
            .count();
        if storage {
            table.len() - windows
        } else {
            windows
        }
    };
    TABLES.iter().map(|t| count(t)).max().unwrap_or(0) as u32
}

/// The built pipelines of every op.
pub struct Kernels {
    start: Kernel,
    anchors: Kernel,
    attend: AttendKernels,
    update: Kernel,
    head: Kernel,
    /// The interaction kernel and its copy, built for joint weights only.
    interact: Option<[Kernel; 2]>,
}

impl Kernels {
    pub fn build(ctx: &GpuContext, weights: &Weights, job: AttendJob) -> Result<Self> {
        Ok(Self {
            start: Kernel::new(ctx, start::spec())?,
            anchors: Kernel::new(ctx, anchors::spec())?,
            attend: AttendKernels::build(ctx, weights, job)?,
            update: Kernel::new(ctx, update::spec())?,
            head: Kernel::new(ctx, head::spec())?,
            interact: match weights.is_joint() {
                true => Some([
                    Kernel::new(ctx, interact::spec())?,
                    Kernel::new(ctx, interact::apply_spec())?,
                ]),
                false => None,
            },
        })
    }

    /// Every distinct pipeline (one bind group each), `index` order.
    pub fn all(&self) -> Vec<&Kernel> {
        let mut all = vec![&self.start, &self.anchors];
        all.extend(self.attend.all());
        all.extend([&self.update, &self.head]);
        all.extend(self.interact.iter().flatten());
        all
    }

    /// The position in `all` of `op`'s pipeline, and the dynamic offset of its neighbour-weights
    /// window where it reads one (the tiled attention kernel).
    pub fn index(&self, op: Op) -> (usize, Option<u32>) {
        let attend = self.attend.all().len();
        match op {
            Op::Start => (0, None),
            Op::Anchors => (1, None),
            Op::Attend(s) => {
                let (at, window) = self.attend.for_segment(s);
                (2 + at, window)
            }
            Op::Update(_) => (2 + attend, None),
            Op::Head => (3 + attend, None),
            Op::Interact(_) => (4 + attend, None),
            Op::InteractApply(_) => (5 + attend, None),
        }
    }

    /// The pipeline of `op`.
    pub fn of(&self, op: Op) -> Option<&Kernel> {
        self.all().get(self.index(op).0).copied()
    }

    /// Whether the interaction kernels were built (joint weights).
    pub fn joint(&self) -> bool {
        self.interact.is_some()
    }

    pub fn attend_kind(&self) -> AttendKind {
        self.attend.kind()
    }

    pub fn attend_tile(&self) -> Option<attend::Tile> {
        self.attend.tile()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_iteration_runs_every_stage_that_has_a_kernel_in_order() {
        let ops = Op::iteration(3);
        assert_eq!(ops.len(), 8);
        assert_eq!(ops[0], Op::Anchors);
        assert_eq!(ops[1..3], [Op::Attend(0), Op::Update(0)]);
        assert_eq!(ops.last(), Some(&Op::Head));
        // The cost model counts the stages by their kernels' labels.
        for stage in Stage::iteration(3) {
            let label = Op::of_stage(stage).map(|op| op.kernel().label);
            assert_eq!(label, stage.kernel(), "{stage}");
        }
    }

    #[test]
    fn a_joint_iteration_interacts_before_each_attention() {
        let ops = Op::joint_iteration(2);
        assert_eq!(
            ops,
            [
                Op::Anchors,
                Op::Interact(0),
                Op::InteractApply(0),
                Op::Attend(0),
                Op::Update(0),
                Op::Interact(1),
                Op::InteractApply(1),
                Op::Attend(1),
                Op::Update(1),
                Op::Head
            ]
        );
    }

    #[test]
    fn binding_counts_come_from_the_tables() {
        // attend.wgsl: weights (twice), lanes, scenes, anchors, x, attended, edges; params and
        // the neighbour weights.
        assert_eq!(most_bindings(true), 8);
        assert_eq!(most_bindings(false), 2);
    }
}
