// Retrieval, context encoding and cross-attention for one segment block (MODEL.md iteration
// step 3, up to `m`), fused: one workgroup per (mode, active scene) anchor.
//   1. Prologue (lane = channel): xn = norm1(x), q = lin_q(xn), the per-head folded key
//      kq_h = W_k_h^T q_h / sqrt(d) (so keys are never formed: q.(W_k n + b_k) differs from
//      kq.n by a per-head constant, which softmax ignores), and the per-anchor part of the edge
//      embedding, base = u_2 + second-layer biases of the two lane-point MLPs.
//   2. Retrieval: the scene's lane points are tested CHANNELS at a time (f32, strict
//      |p - a| < radius); hits are compacted in order into a queue (prefix sum in workgroup
//      memory). Every point is tested once, nothing is capped: the count is exact.
//   3. Each full tile of queued neighbours (lane = neighbour): n_j in registers, written only to
//      workgroup memory with its per-head logits; an online softmax per head folds the tile into
//      running sums nbar_h = sum_j alpha_j n_j.
//   4. Epilogue (lane = channel): m = W_v_h nbar_h + b_v_h per head (sum alpha = 1), or 0 when
//      nothing was retrieved. Writes m and the neighbour count (the `edges` output).
// Dispatcher: src/gpu/attend.rs. Per-neighbour weights come from a uniform region laid out by
// src/gpu/weights.rs (`neighbour_region`).

const MAX_HEADS: u32 = 8u;
const PAD_STRIDE: u32 = 65u;  // CHANNELS + 1: rows of the neighbour tile, padded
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
    pad0: u32,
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

// vec4 offsets of the neighbour region (weights.rs, NEIGHBOUR_WORDS = 3424 vec4).
const IN0: u32 = 0u;       // module_list.0 first layer: W^T rows x, y; bias; LN gamma; LN beta
const IN1: u32 = 80u;      // module_list.1, same layout
const SECOND0: u32 = 160u; // module_list.0 second layer W^T [64][64]
const SECOND1: u32 = 1184u;
const E_INT: u32 = 2208u;  // [2][64]
const E_TURN: u32 = 2240u; // [3][64]
const E_TC: u32 = 2288u;   // [2][64]
const AGG_G: u32 = 2320u;
const AGG_B: u32 = 2336u;
const AGG_W: u32 = 2352u;  // W^T [64][64]
const AGG_BIAS: u32 = 3376u;
const OUT_G: u32 = 3392u;
const OUT_B: u32 = 3408u;

struct NeighbourWeights { v: array<vec4<f32>, 3424> }

@group(0) @binding(0) var<uniform> params: AttendParams;
@group(0) @binding(2) var<uniform> nw: NeighbourWeights;
@group(0) @binding(3) var<storage, read> lanes: array<Lane>;
@group(0) @binding(4) var<storage, read> scenes: array<Scene>;
@group(0) @binding(5) var<storage, read> anchors: array<Anchor>;       // [A, N, K]
@group(0) @binding(6) var<storage, read> state_x: array<f32>;          // [S, K, H]
@group(0) @binding(7) var<storage, read_write> attended: array<f32>;   // [A, K, H]
@group(0) @binding(8) var<storage, read_write> edges: array<i32>;      // [S, I', N, K]

var<workgroup> tile_n: array<f32, 4160>;            // [H][PAD_STRIDE] neighbour embeddings
var<workgroup> tile_w: array<f32, 512>;             // [MAX_HEADS][CHANNELS] logits, then weights
var<workgroup> folded_key: array<vec4<f32>, 128>;   // [MAX_HEADS][H / 4]
var<workgroup> base: array<vec4<f32>, 16>;          // [H / 4]
var<workgroup> queue: array<u32, 128>;              // 2 x CHANNELS lane-point indices
var<workgroup> scan: array<u32, CHANNELS>;
var<workgroup> run_max: array<f32, MAX_HEADS>;
var<workgroup> run_sum: array<f32, MAX_HEADS>;
var<workgroup> run_fix: array<f32, MAX_HEADS>;
var<workgroup> lane_range: vec2<u32>;
var<workgroup> found_now: u32;

fn rotate_into(v: vec2<f32>, heading: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(heading.x * v.x + heading.y * v.y, -heading.y * v.x + heading.x * v.y);
}

// ReLU(LayerNorm(W f + b)) of a 2-input layer, into `out`.
fn input_layer(at: u32, f: vec2<f32>, out: ptr<function, array<vec4<f32>, 16>>) {
    var sum = 0.0;
    for (var o = 0u; o < 16u; o = o + 1u) {
        let v = nw.v[at + o] * f.x + nw.v[at + 16u + o] * f.y + nw.v[at + 32u + o];
        (*out)[o] = v;
        sum += v.x + v.y + v.z + v.w;
    }
    let mean = sum / 64.0;
    var sq = 0.0;
    for (var o = 0u; o < 16u; o = o + 1u) {
        let d = (*out)[o] - vec4<f32>(mean);
        sq += dot(d, d);
    }
    let inv = inverseSqrt(sq / 64.0 + LN_EPS);
    for (var o = 0u; o < 16u; o = o + 1u) {
        let v = ((*out)[o] - vec4<f32>(mean)) * inv * nw.v[at + 48u + o] + nw.v[at + 64u + o];
        (*out)[o] = max(v, vec4<f32>(0.0));
    }
}

// LayerNorm of `x` in place with gamma at `g`, beta at `b` (vec4 offsets).
fn norm_in_place(x: ptr<function, array<vec4<f32>, 16>>, g: u32, b: u32) {
    var sum = 0.0;
    for (var o = 0u; o < 16u; o = o + 1u) {
        let v = (*x)[o];
        sum += v.x + v.y + v.z + v.w;
    }
    let mean = sum / 64.0;
    var sq = 0.0;
    for (var o = 0u; o < 16u; o = o + 1u) {
        let d = (*x)[o] - vec4<f32>(mean);
        sq += dot(d, d);
    }
    let inv = inverseSqrt(sq / 64.0 + LN_EPS);
    for (var o = 0u; o < 16u; o = o + 1u) {
        (*x)[o] = ((*x)[o] - vec4<f32>(mean)) * inv * nw.v[g + o] + nw.v[b + o];
    }
}

// Row `o` (of 16 vec4 outputs) of W^T x for a [64][64] W^T at `at`.
fn product_row(at: u32, o: u32, x: ptr<function, array<vec4<f32>, 16>>) -> vec4<f32> {
    var acc = vec4<f32>(0.0);
    for (var i = 0u; i < 16u; i = i + 1u) {
        let xi = (*x)[i];
        let r = at + i * 64u + o;
        acc += nw.v[r] * xi.x + nw.v[r + 16u] * xi.y + nw.v[r + 32u] * xi.z + nw.v[r + 48u] * xi.w;
    }
    return acc;
}

// The edge embedding n_j of lane point `index` seen from `a`, into `n`.
fn embed_neighbour(index: u32, a: Anchor, n: ptr<function, array<vec4<f32>, 16>>) {
    let lane = lanes[index];
    var h0: array<vec4<f32>, 16>;
    var h1: array<vec4<f32>, 16>;
    input_layer(IN0, rotate_into(lane.vector, a.heading), &h0);
    input_layer(IN1, rotate_into(lane.position - a.position, a.heading), &h1);
    let is_int = (lane.flags & 1u) == 1u;
    let turn = (lane.flags >> 1u) & 3u;
    let is_tc = ((lane.flags >> 3u) & 1u) == 1u;
    var z: array<vec4<f32>, 16>;
    for (var o = 0u; o < 16u; o = o + 1u) {
        var acc = base[o];
        acc += select(nw.v[E_INT + o], nw.v[E_INT + 16u + o], is_int);
        acc += select(select(nw.v[E_TURN + o], nw.v[E_TURN + 16u + o], turn == 1u),
                      nw.v[E_TURN + 32u + o], turn == 2u);
        acc += select(nw.v[E_TC + o], nw.v[E_TC + 16u + o], is_tc);
        acc += product_row(SECOND0, o, &h0) + product_row(SECOND1, o, &h1);
        z[o] = acc;
    }
    norm_in_place(&z, AGG_G, AGG_B);
    for (var o = 0u; o < 16u; o = o + 1u) {
        z[o] = max(z[o], vec4<f32>(0.0));
    }
    for (var o = 0u; o < 16u; o = o + 1u) {
        (*n)[o] = nw.v[AGG_BIAS + o] + product_row(AGG_W, o, &z);
    }
    norm_in_place(n, OUT_G, OUT_B);
}

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let a = anchors[(slot * params.segments + params.segment) * params.modes + mode];
    let scene = a.scene;
    let heads = params.heads;
    let hd = params.head_dim;

    // 1. Prologue.
    if (lid == 0u) {
        lane_range = scenes[scene].lanes;
    }
    let xn = layer_norm(state_x[(scene * params.modes + mode) * HIDDEN + lid], lid, params.norm1);
    stage(xn, lid);
    let q = linear_out(params.lin_q, lid);
    stage(q, lid);
    for (var h = 0u; h < heads; h = h + 1u) {
        var acc = 0.0;
        for (var c = h * hd; c < (h + 1u) * hd; c = c + 1u) {
            acc += weights[params.lin_k.w + c * HIDDEN + lid] * staged[c];
        }
        folded_key[h * 16u + lid / 4u][lid % 4u] = acc * params.key_scale;
    }
    let m2 = params.origin_mlp;
    let f2 = rotate_into(scenes[scene].origin - a.position, a.heading);
    let first = weights[m2.first.b + lid] + weights[m2.first.w + lid] * f2.x
        + weights[m2.first.w + HIDDEN + lid] * f2.y;
    let hidden = max(layer_norm(first, lid, m2.norm), 0.0);
    stage(hidden, lid);
    let u2 = linear_out(m2.second, lid);
    base[lid / 4u][lid % 4u] = u2 + weights[params.lane_bias0 + lid] + weights[params.lane_bias1 + lid];
    if (lid < MAX_HEADS) {
        run_max[lid] = NEG_BIG;
        run_sum[lid] = 0.0;
    }
    var acc: array<f32, MAX_HEADS>;
    for (var h = 0u; h < MAX_HEADS; h = h + 1u) {
        acc[h] = 0.0;
    }
    let range = workgroupUniformLoad(&lane_range);

    var queued = 0u;
    var next = range.x;
    var total = 0u;
    loop {
        // 2. Retrieval: fill the queue up to a full tile.
        loop {
            if (queued >= CHANNELS || next >= range.y) {
                break;
            }
            let index = next + lid;
            var hit = 0u;
            if (index < range.y) {
                let d = lanes[index].position - a.position;
                if (sqrt(d.x * d.x + d.y * d.y) < a.radius) {
                    hit = 1u;
                }
            }
            scan[lid] = hit;
            workgroupBarrier();
            for (var off = 1u; off < CHANNELS; off = off << 1u) {
                var add = 0u;
                if (lid >= off) {
                    add = scan[lid - off];
                }
                workgroupBarrier();
                scan[lid] += add;
                workgroupBarrier();
            }
            if (hit == 1u) {
                queue[queued + scan[lid] - 1u] = index;
            }
            if (lid == CHANNELS - 1u) {
                found_now = scan[lid];
            }
            let found = workgroupUniformLoad(&found_now);
            queued += found;
            total += found;
            next += CHANNELS;
        }
        if (queued == 0u) {
            break;
        }
        let tile = min(queued, CHANNELS);
        workgroupBarrier();

        // 3a. Encode (lane = neighbour).
        if (lid < tile) {
            var n: array<vec4<f32>, 16>;
            embed_neighbour(queue[lid], a, &n);
            for (var o = 0u; o < 16u; o = o + 1u) {
                let v = n[o];
                tile_n[(4u * o) * PAD_STRIDE + lid] = v.x;
                tile_n[(4u * o + 1u) * PAD_STRIDE + lid] = v.y;
                tile_n[(4u * o + 2u) * PAD_STRIDE + lid] = v.z;
                tile_n[(4u * o + 3u) * PAD_STRIDE + lid] = v.w;
            }
            for (var h = 0u; h < heads; h = h + 1u) {
                var l = 0.0;
                for (var o = 0u; o < 16u; o = o + 1u) {
                    l += dot(folded_key[h * 16u + o], n[o]);
                }
                tile_w[h * CHANNELS + lid] = l;
            }
        }
        workgroupBarrier();

        // 3b. Online softmax bookkeeping (lane = head).
        if (lid < heads) {
            var tile_max = NEG_BIG;
            for (var j = 0u; j < tile; j = j + 1u) {
                tile_max = max(tile_max, tile_w[lid * CHANNELS + j]);
            }
            let old_max = run_max[lid];
            let new_max = max(old_max, tile_max);
            let fix = exp(old_max - new_max);
            var sum = run_sum[lid] * fix;
            for (var j = 0u; j < tile; j = j + 1u) {
                let p = exp(tile_w[lid * CHANNELS + j] - new_max);
                tile_w[lid * CHANNELS + j] = p;
                sum += p;
            }
            run_max[lid] = new_max;
            run_sum[lid] = sum;
            run_fix[lid] = fix;
        }
        workgroupBarrier();

        // 3c. Weighted sums (lane = channel).
        for (var h = 0u; h < heads; h = h + 1u) {
            acc[h] *= run_fix[h];
        }
        for (var j = 0u; j < tile; j = j + 1u) {
            let v = tile_n[lid * PAD_STRIDE + j];
            for (var h = 0u; h < heads; h = h + 1u) {
                acc[h] += tile_w[h * CHANNELS + j] * v;
            }
        }
        workgroupBarrier();
        let rest = queued - tile;
        if (lid < rest) {
            queue[lid] = queue[CHANNELS + lid];
        }
        workgroupBarrier();
        queued = rest;
    }

    // 4. Epilogue (lane = channel).
    var m = 0.0;
    if (total > 0u) {
        for (var h = 0u; h < heads; h = h + 1u) {
            tile_w[h * CHANNELS + lid] = acc[h] / run_sum[h];
        }
        workgroupBarrier();
        let h = lid / hd;
        let lv = params.lin_v;
        m = weights[lv.b + lid];
        for (var i = 0u; i < HIDDEN; i = i + 1u) {
            m += weights[lv.w + i * HIDDEN + lid] * tile_w[h * CHANNELS + i];
        }
    }
    attended[(slot * params.modes + mode) * HIDDEN + lid] = m;
    if (lid == 0u) {
        let row = (scene * params.max_iterations + params.iteration) * params.segments + params.segment;
        edges[row * params.modes + mode] = i32(total);
    }
}
