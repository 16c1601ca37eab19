//! Host-side records for the per-batch buffers, byte for byte as the shaders declare them
//! (`Scene` and `Anchor` in geometry.wgsl, `Lane` in attend_io.wgsl), and the anchor records
//! the anchors kernel writes (read back by the trace). The `lanes` buffer holds every lane point,
//! then each scene's retrieval box hierarchy (`geometry::LaneBoxes`, once per scene) as `Lane`
//! records; each agent's scene record points at its scene's first box. `ActiveRow` is an entry of
//! an iteration's active list, each row with its own iteration (a pooled step mixes them).

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::geometry::LaneBoxes;
use crate::scene::SceneBatch;

/// Mirrors `Scene`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct SceneRecord {
    /// Agent position, scene frame, metres.
    pub origin: [f32; 2],
    /// `(cos, sin)` of the agent heading, formed on the host in f32 as the reference forms them.
    pub rotation: [f32; 2],
    /// Lane points `[begin, end)` of the scene.
    pub lanes: [u32; 2],
    /// The scene's first box record in `lanes` (its chunk boxes, then its super-chunk boxes).
    pub boxes: u32,
    pub _pad: u32,
}

/// Mirrors `Lane`: a lane point, or a box of the retrieval's hierarchy (`position` its smallest
/// corner, `vector` its largest, `flags` 0).
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct LaneRecord {
    /// Scene frame, metres.
    pub position: [f32; 2],
    /// Next point minus this point, metres.
    pub vector: [f32; 2],
    /// Bit 0 intersection, bits 1-2 turn direction, bit 3 traffic control.
    pub flags: u32,
    pub _pad: u32,
}

/// Mirrors `Anchor` (written by the anchors kernel).
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub struct AnchorRecord {
    /// Scene frame, metres.
    pub position: [f32; 2],
    /// `(cos, sin)` of the anchor heading.
    pub heading: [f32; 2],
    /// Metres.
    pub radius: f32,
    /// Batch index of its scene.
    pub scene: u32,
    /// The iteration its row runs.
    pub iteration: u32,
    pub _pad: u32,
}

/// Mirrors `ActiveRow` (the prelude, `gpu::prelude`): one entry of an iteration's active list.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ActiveRow {
    /// The row (agent) it runs, in the state buffers.
    pub row: u32,
    /// Its iteration, 0-based: the `edges` row and the position embedding `i + 1`.
    pub iteration: u32,
    /// `decay * 0.5^i` (`ModelConfig::radius_factor`).
    pub radius_factor: f32,
    pub _pad: u32,
}

/// Box records of every scene of `batch` (the records after the lane points in `lanes`).
pub fn box_records(batch: &SceneBatch) -> usize {
    (0..batch.scenes())
        .map(|s| LaneBoxes::records(batch.lane_range(s).len()))
        .sum()
}

/// The index in `lanes` of each scene's first box record: after every lane point, scene by
/// scene.
fn box_offsets(batch: &SceneBatch) -> Vec<usize> {
    let mut at = batch.lanes.len();
    (0..batch.scenes())
        .map(|s| {
            let first = at;
            at += LaneBoxes::records(batch.lane_range(s).len());
            first
        })
        .collect()
}

pub fn scene_records(batch: &SceneBatch) -> Result<Vec<SceneRecord>> {
    let max = batch.lanes.len() + box_records(batch);
    if u32::try_from(max).is_err() {
        return Err(Error::Input(format!(
            "{} lane points and {} retrieval boxes in one batch; the GPU path indexes them with \
             32 bits",
            batch.lanes.len(),
            max - batch.lanes.len()
        )));
    }
    let boxes = box_offsets(batch);
    Ok((0..batch.agents())
        .map(|s| {
            let (sin, cos) = batch.agent_heading[s].sin_cos();
            let range = batch.agent_lanes(s);
            SceneRecord {
                origin: batch.agent_origin[s],
                rotation: [cos, sin],
                lanes: [range.start as u32, range.end as u32],
                boxes: boxes[batch.scene_of(s)] as u32,
                _pad: 0,
            }
        })
        .collect())
}

/// Every lane point's record, then every scene's box hierarchy (`box_offsets` order).
pub fn lane_records(batch: &SceneBatch) -> Vec<LaneRecord> {
    let l = &batch.lanes;
    let mut records: Vec<LaneRecord> = (0..l.len())
        .map(|j| LaneRecord {
            position: l.positions[j],
            vector: l.vectors[j],
            flags: u32::from(l.is_intersection[j])
                | u32::from(l.turn_direction[j]) << 1
                | u32::from(l.traffic_control[j]) << 3,
            _pad: 0,
        })
        .collect();
    records.reserve(box_records(batch));
    for s in 0..batch.scenes() {
        let boxes = LaneBoxes::new(&l.positions[batch.lane_range(s)]);
        records.extend(
            boxes
                .chunks
                .iter()
                .chain(&boxes.supers)
                .map(|b| LaneRecord {
                    position: b.min,
                    vector: b.max,
                    flags: 0,
                    _pad: 0,
                }),
        );
    }
    records
}
