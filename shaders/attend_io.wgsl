// Shared by the two retrieval/attention kernels, attend.wgsl (tiles of neighbours, one
// invocation per channel) and attend_neighbours.wgsl (one invocation per neighbour): their
// params, the lane-point records, the bindings both read and write, and the steps both take the
// same way (folded keys, the per-anchor base, the retrieval test, the epilogue, the edge count).
// Needs geometry.wgsl and common.wgsl.

// MAX_HEADS: the generated prelude (src/gpu/prelude.rs).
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

@group(0) @binding(0) var<uniform> params: AttendParams;
@group(0) @binding(3) var<storage, read> lanes: array<Lane>;
@group(0) @binding(4) var<storage, read> scenes: array<Scene>;
@group(0) @binding(5) var<storage, read> anchors: array<Anchor>;       // [A, N, K]
@group(0) @binding(6) var<storage, read> state_x: array<f32>;          // [S, K, H]
@group(0) @binding(7) var<storage, read_write> attended: array<f32>;   // [A, K, H]
@group(0) @binding(8) var<storage, read_write> edges: array<i32>;      // [S, I', N, K]

var<workgroup> folded_key: array<vec4<f32>, 128>;   // [MAX_HEADS][H / 4]: kq_h = W_k_h^T q_h / sqrt(d)
// attend.wgsl: a tile's logits, then its softmax weights ([rows][MAX_HEADS / 4]); both
// kernels at the end: nbar ([MAX_HEADS][H / 4]).
var<workgroup> per_head: array<vec4<f32>, 128>;

// The anchor of (mode, active slot) for this block.
fn anchor_of(mode: u32, slot: u32) -> Anchor {
    return anchors[(slot * params.segments + params.segment) * params.modes + mode];
}

// Element i of every head's folded key, from the query staged by the caller (`staged_at`).
fn fold_key(h: u32, i: u32) {
    var key = 0.0;
    if (h < params.heads) {
        for (var c = h * params.head_dim; c < (h + 1u) * params.head_dim; c = c + 1u) {
            key += weights[params.lin_k.w + c * HIDDEN + i] * staged_at(c);
        }
    }
    folded_key[h * 16u + i / 4u][i % 4u] = key * params.key_scale;
}

// Channel c of the first layer of `lane_embed.module_list.2` at the anchor-frame origin f2.
fn origin_first(c: u32, f2: vec2<f32>) -> f32 {
    let m2 = params.origin_mlp;
    return weights[m2.first.b + c] + weights[m2.first.w + c] * f2.x
        + weights[m2.first.w + HIDDEN + c] * f2.y;
}

// Channel c of the per-anchor part of every z_j: the origin MLP's output u2 plus the other two
// input MLPs' second-layer biases (added in this order, as the reference sums them).
fn with_lane_biases(u2: f32, c: u32) -> f32 {
    return u2 + weights[params.lane_bias0 + c] + weights[params.lane_bias1 + c];
}

// Whether lane point `index` (below `end`) is retrieved: strictly within the anchor's radius.
fn is_hit(index: u32, end: u32, a: Anchor) -> bool {
    return index < end && distance(lanes[index].position - a.position) < a.radius;
}

// Channel c of the attention output m = W_v_h nbar_h + b_v_h, nbar in `per_head`.
fn attended_value(c: u32) -> f32 {
    let h = c / params.head_dim;
    let lv = params.lin_v;
    var m = weights[lv.b + c];
    let w_at = lv.w / 4u + c;
    for (var i4 = 0u; i4 < HIDDEN / 4u; i4 = i4 + 1u) {
        m += dot(weights4[w_at + i4 * HIDDEN], per_head[16u * h + i4]);
    }
    return m;
}

// The neighbour count of (scene, mode) for this iteration and block.
fn write_edges(scene: u32, mode: u32, total: u32) {
    let at = (scene * params.max_iterations + params.iteration) * params.segments + params.segment;
    edges[at * params.modes + mode] = i32(total);
}
