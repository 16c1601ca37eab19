//! Dispatchers of `shaders/interact.wgsl` (the joint model's interaction step of a segment
//! block, docs/joint.md: pair geometry and `t*`, pair vectors, attention over the other agents
//! of the world, the gated update) and `shaders/interact_apply.wgsl` (its new states into the
//! state buffer), and the per-slot records that tell the kernel which agents share a scene.

use bytemuck::{Pod, Zeroable};

use super::bindings::{Binding, Resource, read, window, write};
use super::pipelines::{
    GEOMETRY, Grid, INTERACT, INTERACT_APPLY, KernelOp, KernelSpec, PARAMS_RECORD,
};
use super::weights::InteractionAt;
use crate::error::{Error, Result};
use crate::model::ModelConfig;

/// Mirrors `InteractParams` in interact.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct InteractParams {
    /// K.
    pub modes: u32,
    /// T.
    pub steps: u32,
    /// N.
    pub segments: u32,
    /// s.
    pub segment: u32,
    /// T / N.
    pub steps_per_segment: u32,
    pub heads: u32,
    /// Always 0: the shader's rounding fence (`rounded` in geometry.wgsl).
    pub fence: u32,
    pub _pad: u32,
    pub block: InteractionAt,
}

/// Mirrors `ApplyParams` in interact_apply.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct ApplyParams {
    /// K.
    pub modes: u32,
    pub _pad: [u32; 3],
}

/// Mirrors `JointSlot` in interact.wgsl: one per active slot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
pub struct JointSlot {
    /// The agent's row in the batch.
    pub row: u32,
    /// The active slot and the row of its scene's first agent.
    pub first_slot: u32,
    pub first_row: u32,
    /// Its scene's agents.
    pub agents: u32,
}

/// One workgroup per (mode, active slot); writes the new states per slot into `attended`.
pub const OP: KernelOp = KernelOp {
    label: "interact",
    bindings: BINDINGS,
    grid: Grid::PerMode,
    output: Resource::Attended,
};

/// One workgroup per (mode, active slot); copies them into the states.
pub const APPLY_OP: KernelOp = KernelOp {
    label: "interact_apply",
    bindings: APPLY_BINDINGS,
    grid: Grid::PerMode,
    output: Resource::StateX,
};

/// interact.wgsl's bindings (8 storage buffers, WebGPU's default limit).
const BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(1, Resource::Weights),
    read(2, Resource::JointSlots),
    read(3, Resource::Traj),
    read(4, Resource::Scenes),
    read(5, Resource::Anchors),
    read(6, Resource::StateX),
    write(7, Resource::Attended),
    read(9, Resource::Weights4),
];

/// interact_apply.wgsl's bindings.
const APPLY_BINDINGS: &[Binding] = &[
    window(0, Resource::Params, PARAMS_RECORD),
    read(2, Resource::ActiveScenes),
    read(3, Resource::Attended),
    write(4, Resource::StateX),
];

/// interact.wgsl after the shared helpers and the shared geometry.
pub fn spec() -> KernelSpec {
    KernelSpec::new(OP.label, true, &[GEOMETRY, INTERACT], BINDINGS)
}

/// interact_apply.wgsl (no shared helpers).
pub fn apply_spec() -> KernelSpec {
    KernelSpec::new(APPLY_OP.label, false, &[INTERACT_APPLY], APPLY_BINDINGS)
}

pub fn params(
    config: &ModelConfig,
    block: &InteractionAt,
    segment: usize,
    modes: usize,
) -> InteractParams {
    InteractParams {
        modes: modes as u32,
        steps: config.future_steps as u32,
        segments: config.segments as u32,
        segment: segment as u32,
        steps_per_segment: config.steps_per_segment() as u32,
        heads: config.num_heads as u32,
        fence: 0,
        _pad: 0,
        block: *block,
    }
}

pub fn apply_params(modes: usize) -> ApplyParams {
    ApplyParams {
        modes: modes as u32,
        _pad: [0; 3],
    }
}

/// The joint slots of an iteration over `active` rows, `scene_of_row[r]` the (first row,
/// agents) of row r's scene: every active scene's agents must be active together, consecutive
/// and in agent order (the per-scene scheduler runs them so).
pub fn joint_slots(active: &[u32], scene_of_row: &[(u32, u32)]) -> Result<Vec<JointSlot>> {
    let mut slots = Vec::with_capacity(active.len());
    let mut at = 0;
    while at < active.len() {
        let row = active[at];
        let &(first_row, agents) = scene_of_row
            .get(row as usize)
            .ok_or_else(|| Error::Device(format!("active agent {row} past the batch's agents")))?;
        let run = active.get(at..at + agents as usize);
        let whole = run.is_some_and(|run| {
            run.iter()
                .zip(first_row..)
                .all(|(&r, expected)| r == expected)
        });
        if !whole {
            return Err(Error::Device(format!(
                "the joint model refines a scene's agents together: active agent {row} is not \
                 the first of its scene's {agents} agents (rows {first_row}..) in order"
            )));
        }
        for j in 0..agents {
            slots.push(JointSlot {
                row: first_row + j,
                first_slot: at as u32,
                first_row,
                agents,
            });
        }
        at += agents as usize;
    }
    Ok(slots)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_slots_name_each_agents_scene() {
        // Rows 0 (alone), 1-3 (one scene), 4-5 (another).
        let scenes = [(0, 1), (1, 3), (1, 3), (1, 3), (4, 2), (4, 2)];
        let slots = joint_slots(&[1, 2, 3, 4, 5], &scenes).unwrap();
        assert_eq!(slots.len(), 5);
        assert_eq!(
            slots[2],
            JointSlot {
                row: 3,
                first_slot: 0,
                first_row: 1,
                agents: 3
            }
        );
        assert_eq!(slots[4].first_slot, 3);
        // Part of a scene, or out of order: refused.
        assert!(joint_slots(&[1, 2], &scenes).is_err());
        assert!(joint_slots(&[2, 1, 3], &scenes).is_err());
        assert!(joint_slots(&[9], &scenes).is_err());
    }
}
