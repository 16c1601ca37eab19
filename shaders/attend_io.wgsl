// Shared by the two retrieval/attention kernels, attend.wgsl (tiles of neighbours, one
// invocation per channel) and attend_lanes.wgsl (one invocation per neighbour): their params,
// the lane-point, scene and anchor records, the bindings both read and write, and the anchor
// frame geometry whose roundings must equal the CPU reference's.

const MAX_HEADS: u32 = 8u;
const NEG_BIG: f32 = -3.0e38;

struct AttendParams {
    modes: u32,           // K
    segments: u32,        // N
    segment: u32,         // s, this block
    iteration: u32,       // i (0-based)
    max_iterations: u32,  // I', rows of `edges` per scene
    heads: u32,           // attention heads (<= MAX_HEADS)
    head_dim: u32,        // H / heads
    key_scale: f32,       // 1 / sqrt(head_dim)
    origin_mlp: MlpAt,    // lane_embed.module_list.2
    lane_bias0: u32,      // offset of module_list.0's second-layer bias
    lane_bias1: u32,      // offset of module_list.1's second-layer bias
    fence: u32,           // 0 at run time, unknown to the compiler: see `rounded`
    pad1: u32,
    norm1: NormAt,
    lin_q: LinearAt,
    lin_k: LinearAt,      // row-major
    lin_v: LinearAt,
}

struct Lane {
    position: vec2<f32>,  // scene frame, metres
    vector: vec2<f32>,    // next point minus this one, metres
    flags: u32,           // bit 0 intersection, bits 1-2 turn direction, bit 3 traffic control
    pad: u32,
}

struct Scene {
    origin: vec2<f32>,
    rotation: vec2<f32>,
    lanes: vec2<u32>,
    pad: vec2<u32>,
}

struct Anchor {
    position: vec2<f32>,
    heading: vec2<f32>,
    radius: f32,
    scene: u32,
    pad: vec2<u32>,
}

@group(0) @binding(0) var<uniform> params: AttendParams;
@group(0) @binding(3) var<storage, read> lanes: array<Lane>;
@group(0) @binding(4) var<storage, read> scenes: array<Scene>;
@group(0) @binding(5) var<storage, read> anchors: array<Anchor>;       // [A, N, K]
@group(0) @binding(6) var<storage, read> state_x: array<f32>;          // [S, K, H]
@group(0) @binding(7) var<storage, read_write> attended: array<f32>;   // [A, K, H]
@group(0) @binding(8) var<storage, read_write> edges: array<i32>;      // [S, I', N, K]


// `v` unchanged, behind an integer operation the compiler cannot fold (`params.fence` is 0):
// the f32 operation producing `v` is rounded on its own, never fused into an FMA.
fn rounded(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) ^ params.fence);
}

// |d| as the reference's `(dx * dx + dy * dy).sqrt()`, squares rounded on their own, so that a
// point at the radius is decided as the reference decides it.
fn distance(d: vec2<f32>) -> f32 {
    return sqrt(rounded(d.x * d.x) + rounded(d.y * d.y));
}

fn rotate_into(v: vec2<f32>, heading: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(heading.x * v.x + heading.y * v.y, -heading.y * v.x + heading.x * v.y);
}
