//! Host-side records for the per-batch buffers, byte for byte as the shaders declare them
//! (`Scene` and `Lane` in anchors.wgsl / attend.wgsl).

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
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
    pub _pad: [u32; 2],
}

/// Mirrors `Lane`.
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

pub fn scene_records(batch: &SceneBatch) -> Result<Vec<SceneRecord>> {
    let max = batch.lanes.len();
    if u32::try_from(max).is_err() {
        return Err(Error::Input(format!(
            "{max} lane points in one batch; the GPU path indexes them with 32 bits"
        )));
    }
    Ok((0..batch.agents())
        .map(|s| {
            let (sin, cos) = batch.agent_heading[s].sin_cos();
            let range = batch.agent_lanes(s);
            SceneRecord {
                origin: batch.agent_origin[s],
                rotation: [cos, sin],
                lanes: [range.start as u32, range.end as u32],
                _pad: [0; 2],
            }
        })
        .collect())
}

pub fn lane_records(batch: &SceneBatch) -> Vec<LaneRecord> {
    let l = &batch.lanes;
    (0..l.len())
        .map(|j| LaneRecord {
            position: l.positions[j],
            vector: l.vectors[j],
            flags: u32::from(l.is_intersection[j])
                | u32::from(l.turn_direction[j]) << 1
                | u32::from(l.traffic_control[j]) << 3,
            _pad: 0,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::buffers::{LANE_BYTES, SCENE_BYTES};

    #[test]
    fn records_match_the_shader_strides() {
        assert_eq!(size_of::<SceneRecord>() as u64, SCENE_BYTES);
        assert_eq!(size_of::<LaneRecord>() as u64, LANE_BYTES);
    }
}
