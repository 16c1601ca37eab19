// Shared by the per-channel kernels (start, attend, update, head): one workgroup per
// (scene, mode), one invocation per hidden channel. Holds the parameter buffer, the offset
// structs mirrored from src/gpu/weights.rs, and the workgroup-wide helpers (sums, LayerNorm,
// Linear layers over a vector staged in workgroup memory, the GRU step and the score head).

// Invocations per workgroup of the per-channel kernels; set from Rust (src/gpu/pipelines.rs),
// must equal the hidden width.
override CHANNELS: u32 = 64u;
// HIDDEN (the hidden width) and LN_EPS: the generated prelude (src/gpu/prelude.rs).
// Widest vector a kernel stages at once (the feed-forward hidden layer, 4H).
const STAGE: u32 = 256u;

// Offsets in f32 words into `weights` (src/gpu/weights.rs).
struct LinearAt { w: u32, b: u32, inputs: u32, outputs: u32 }
struct NormAt { g: u32, b: u32, pad0: u32, pad1: u32 }
struct MlpAt { first: LinearAt, norm: NormAt, second: LinearAt }

// The same parameter buffer twice: scalars, and vec4s for Linears in input quads.
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(9) var<storage, read> weights4: array<vec4<f32>>;

var<workgroup> reduce_buf: array<vec4<f32>, CHANNELS / 4u>;
var<workgroup> staged: array<vec4<f32>, STAGE / 4u>;

// Sum of `v` over the workgroup (call from uniform control flow). Every invocation adds the
// same values in the same order, so all of them hold the same total; two barriers in all.
fn group_sum(v: f32, lid: u32) -> f32 {
    reduce_buf[lid / 4u][lid % 4u] = v;
    workgroupBarrier();
    var total = vec4<f32>(0.0);
    for (var i = 0u; i < CHANNELS / 4u; i = i + 1u) {
        total += reduce_buf[i];
    }
    workgroupBarrier();
    return total.x + total.y + total.z + total.w;
}

// LayerNorm over the H channels, lane `lid` holding channel `lid`.
fn layer_norm(v: f32, lid: u32, n: NormAt) -> f32 {
    let mean = group_sum(v, lid) / f32(HIDDEN);
    let d = v - mean;
    let variance = group_sum(d * d, lid) / f32(HIDDEN);
    return d * inverseSqrt(variance + LN_EPS) * weights[n.g + lid] + weights[n.b + lid];
}

// Element i of the staged vector.
fn staged_at(i: u32) -> f32 {
    return staged[i / 4u][i % 4u];
}

// Makes lane `lid`'s value element `lid` of `staged` (elements past H keep what they held).
fn stage(v: f32, lid: u32) {
    workgroupBarrier();
    staged[lid / 4u][lid % 4u] = v;
    workgroupBarrier();
}

// Output `o` of a Linear (input quads, inputs a multiple of 4) applied to the staged vector.
fn linear_out(l: LinearAt, o: u32) -> f32 {
    var acc = weights[l.b + o];
    let at = l.w / 4u + o;
    for (var i4 = 0u; i4 < l.inputs / 4u; i4 = i4 + 1u) {
        acc += dot(weights4[at + i4 * l.outputs], staged[i4]);
    }
    return acc;
}

// ReLU(LayerNorm(first(staged))) for channel `lid`: the hidden layer of an Mlp.
fn mlp_hidden(m: MlpAt, lid: u32) -> f32 {
    let first = linear_out(m.first, lid);
    workgroupBarrier();
    return max(layer_norm(first, lid, m.norm), 0.0);
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// tanh from exp(-2|x|), finite for every input.
fn tanh_safe(x: f32) -> f32 {
    let t = exp(-2.0 * abs(x));
    return sign(x) * (1.0 - t) / (1.0 + t);
}

// One GRU step (gates r, z, n) for channel `lid`: input `x`, state `h`.
fn gru_step(input: LinearAt, hidden: LinearAt, x: f32, h: f32, lid: u32) -> f32 {
    stage(x, lid);
    let ir = linear_out(input, lid);
    let iz = linear_out(input, HIDDEN + lid);
    let in_ = linear_out(input, 2u * HIDDEN + lid);
    stage(h, lid);
    let hr = linear_out(hidden, lid);
    let hz = linear_out(hidden, HIDDEN + lid);
    let hn = linear_out(hidden, 2u * HIDDEN + lid);
    let r = sigmoid(ir + hr);
    let z = sigmoid(iz + hz);
    let n = tanh_safe(in_ + r * hn);
    return (1.0 - z) * n + z * h;
}

// `(tanh(score(h + pos)) + 1) / 2`; the value is valid in lane 0.
fn quality(score: MlpAt, h: f32, pos: f32, lid: u32) -> f32 {
    stage(h + pos, lid);
    let hidden = mlp_hidden(score, lid);
    stage(hidden, lid);
    var out = 0.0;
    if (lid == 0u) {
        out = linear_out(score.second, 0u);
    }
    return (tanh_safe(out) + 1.0) * 0.5;
}
