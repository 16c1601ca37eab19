// The interaction step's new states (interact.wgsl, written per active slot into `attended`)
// copied into `state_x`, once every workgroup of the step has read the old ones: one workgroup
// per (mode, active slot), one invocation per channel. Dispatcher: src/gpu/interact.rs.

override CHANNELS: u32 = 64u;  // invocations per workgroup (the hidden width), set from Rust

struct ApplyParams {
    modes: u32,  // K
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> params: ApplyParams;
@group(0) @binding(2) var<storage, read> active_scenes: array<ActiveRow>;    // [A]
@group(0) @binding(3) var<storage, read> attended: array<f32>;              // [A, K, H]
@group(0) @binding(4) var<storage, read_write> state_x: array<f32>;         // [S, K, H]

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let row = active_scenes[slot].row;
    state_x[(row * params.modes + mode) * HIDDEN + lid] =
        attended[(slot * params.modes + mode) * HIDDEN + lid];
}
