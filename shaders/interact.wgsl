// The joint model's interaction step of segment block s (docs/joint.md, "The interaction step"),
// before the lane attention: one workgroup per (mode k, active slot of query agent a), one
// invocation per hidden channel. Over the other agents b of a's scene (ascending), in world k:
// the closest step t* of the two trajectories in the segment (decided in f32 as
// src/geometry/pairs.rs decides it), the 8-number pair feature in a's anchor frame, the pair
// vector h_ab = edge_norm(edge_embed(f_ab) + lin_src(norm(x_b))), and per head an online softmax
// of (K_h^T q_h) . h_ab (the key's bias cancels) with the alpha-weighted mean of the pair vectors;
// then m = lin_v applied per head to those means, g = sigmoid(lin_ih(m) + lin_hh(xn_a)) and
// x_a + out_proj(g * m), written to `attended` (row a's slot): every workgroup reads the states
// of the iteration's snapshot, so none is written here; `interact_apply.wgsl` copies the new
// states into `state_x` before the lane attention runs. A scene of one agent keeps x_a.
// Dispatcher: src/gpu/interact.rs.
//
// The trajectories are the iteration's start (the segment's own steps are not updated before
// its update kernel runs; the step before the segment is the previous segment's anchor, which
// the anchors kernel formed from the iteration's start). Every product and sum of the frame
// transform and of the squared distances is rounded on its own (geometry.wgsl: `rounded`), so
// t* is the CPU paths' decision on the same trajectories.

struct InteractParams {
    modes: u32,              // K
    steps: u32,              // T
    segments: u32,           // N
    segment: u32,            // s
    steps_per_segment: u32,  // T / N
    heads: u32,              // attention heads (HIDDEN / heads channels each)
    fence: u32,              // 0 at run time, unknown to the compiler: see `rounded`
    pad0: u32,
    norm: NormAt,
    lin_src: LinearAt,
    edge: MlpAt,
    edge_norm: NormAt,
    lin_q: LinearAt,
    lin_k: LinearAt,         // row-major [out][in]
    lin_v: LinearAt,
    lin_ih: LinearAt,
    lin_hh: LinearAt,
    out_proj: LinearAt,
}

// Per active slot: its agent's row, the first slot and first row of its scene's agents (in
// agent order, consecutive in both), and the scene's agent count.
struct JointSlot {
    row: u32,
    first_slot: u32,
    first_row: u32,
    agents: u32,
}

@group(0) @binding(0) var<uniform> params: InteractParams;
@group(0) @binding(2) var<storage, read> joint_slots: array<JointSlot>;  // [A]
@group(0) @binding(3) var<storage, read> traj: array<f32>;               // [S, K, T, 2] agent frame
@group(0) @binding(4) var<storage, read> scenes: array<Scene>;           // [S]
@group(0) @binding(5) var<storage, read> anchors: array<Anchor>;         // [A, N, K]
@group(0) @binding(6) var<storage, read> state_x: array<f32>;            // [S, K, H]
@group(0) @binding(7) var<storage, read_write> attended: array<f32>;     // [A, K, H]

// Per head the products (K_h^T q_h)_c h_c of one pair, then the heads' weighted means.
var<workgroup> per_head: array<vec4<f32>, MAX_HEADS * HIDDEN / 4u>;
var<workgroup> logits: array<f32, MAX_HEADS>;

// Ys[row, mode, t], scene frame: R(phi) p + o with every operation rounded to f32 as the
// reference's `to_scene_frame` evaluates `p.x c - p.y s + o.x`, `p.x s + p.y c + o.y` (the
// anchors kernel's `to_scene`).
fn scene_point(row: u32, mode: u32, t: u32) -> vec2<f32> {
    let s = scenes[row];
    let at = ((row * params.modes + mode) * params.steps + t) * 2u;
    let p = vec2<f32>(traj[at], traj[at + 1u]);
    let c = s.rotation.x;
    let sn = s.rotation.y;
    let x = rounded(rounded(p.x * c) - rounded(p.y * sn)) + s.origin.x;
    let y = rounded(rounded(p.x * sn) + rounded(p.y * c)) + s.origin.y;
    return vec2<f32>(x, y);
}

// Ys[row, mode, t - 1], with Ys[-1] the agent's position now; the step before the segment is
// the previous segment's anchor (formed from the iteration's start, like the segment's steps).
fn point_before(slot: u32, row: u32, mode: u32, t: u32) -> vec2<f32> {
    if (t == 0u) {
        return scenes[row].origin;
    }
    if (t == params.segment * params.steps_per_segment) {
        return anchors[(slot * params.segments + params.segment - 1u) * params.modes + mode].position;
    }
    return scene_point(row, mode, t - 1u);
}

// Output `o` of a Linear (input quads) applied to the vector in `per_head[base..base + 16]`.
fn linear_out_head(l: LinearAt, o: u32, base: u32) -> f32 {
    var acc = weights[l.b + o];
    let at = l.w / 4u + o;
    for (var i4 = 0u; i4 < l.inputs / 4u; i4 = i4 + 1u) {
        acc += dot(weights4[at + i4 * l.outputs], per_head[base + i4]);
    }
    return acc;
}

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let me = joint_slots[slot];
    let x = state_x[(me.row * params.modes + mode) * HIDDEN + lid];
    let out = (slot * params.modes + mode) * HIDDEN + lid;
    if (me.agents < 2u) {
        attended[out] = x;
        return;
    }
    let heads = params.heads;
    let width = HIDDEN / heads;

    // The query side: xn, q, lin_hh(xn), and per head the query folded into the keys.
    let xn = layer_norm(x, lid, params.norm);
    stage(xn, lid);
    let q = linear_out(params.lin_q, lid);
    let gate_x = linear_out(params.lin_hh, lid);
    stage(q, lid);
    let inv = 1.0 / sqrt(f32(width));
    var qk: array<f32, MAX_HEADS>;
    for (var h = 0u; h < MAX_HEADS; h = h + 1u) {
        qk[h] = 0.0;
    }
    for (var d = 0u; d < HIDDEN; d = d + 1u) {
        qk[d / width] += staged_at(d) * inv * weights[params.lin_k.w + d * HIDDEN + lid];
    }

    let first = params.segment * params.steps_per_segment;
    let heading = anchors[(slot * params.segments + params.segment) * params.modes + mode].heading;
    let infinity = bitcast<f32>(0x7f800000u ^ params.fence);
    var top: array<f32, MAX_HEADS>;
    var total: array<f32, MAX_HEADS>;
    var acc: array<f32, MAX_HEADS>;
    let me_index = me.row - me.first_row;
    let first_source = select(0u, 1u, me_index == 0u);
    for (var j = 0u; j < me.agents; j = j + 1u) {
        if (j == me_index) {
            continue;
        }
        let row_b = me.first_row + j;
        let slot_b = me.first_slot + j;

        // t*: the first step of the segment with the smallest squared distance (every
        // invocation decides it, from the same numbers in the same order).
        var best = infinity;
        var t_star = first;
        for (var t = first; t < first + params.steps_per_segment; t = t + 1u) {
            let d = scene_point(row_b, mode, t) - scene_point(me.row, mode, t);
            let d2 = rounded(d.x * d.x) + rounded(d.y * d.y);
            if (d2 < best) {
                best = d2;
                t_star = t;
            }
        }
        let pa = scene_point(me.row, mode, t_star);
        let pb = scene_point(row_b, mode, t_star);
        let va = pa - point_before(slot, me.row, mode, t_star);
        let vb = pb - point_before(slot_b, row_b, mode, t_star);
        let rel = rotate_into(pb - pa, heading);
        let ra = rotate_into(va, heading);
        let rb = rotate_into(vb, heading);
        var f = array<f32, 8>(
            rel.x, rel.y, ra.x, ra.y, rb.x, rb.y, sqrt(best),
            f32(t_star - first) / f32(params.steps_per_segment),
        );

        // The source's term lin_src(norm(x_b)), then the pair vector.
        let xb = state_x[(row_b * params.modes + mode) * HIDDEN + lid];
        stage(layer_norm(xb, lid, params.norm), lid);
        let src = linear_out(params.lin_src, lid);
        workgroupBarrier();
        if (lid < 8u) {
            staged[lid / 4u][lid % 4u] = f[lid];
        }
        workgroupBarrier();
        let hidden = mlp_hidden(params.edge, lid);
        stage(hidden, lid);
        let e = linear_out(params.edge.second, lid);
        let hv = layer_norm(e + src, lid, params.edge_norm);

        // Per head the logit (K_h^T q_h) . h_ab, summed by lane h.
        for (var h = 0u; h < heads; h = h + 1u) {
            per_head[h * (HIDDEN / 4u) + lid / 4u][lid % 4u] = qk[h] * hv;
        }
        workgroupBarrier();
        if (lid < heads) {
            var sum = vec4<f32>(0.0);
            for (var i = 0u; i < HIDDEN / 4u; i = i + 1u) {
                sum += per_head[lid * (HIDDEN / 4u) + i];
            }
            logits[lid] = sum.x + sum.y + sum.z + sum.w;
        }
        workgroupBarrier();
        // Online softmax per head: the running maximum, the sum of exponentials, and the
        // exponential-weighted sum of this channel of the pair vectors.
        let started = j != first_source;
        for (var h = 0u; h < heads; h = h + 1u) {
            let l = logits[h];
            if (!started) {
                top[h] = l;
                total[h] = 1.0;
                acc[h] = hv;
            } else {
                let m2 = max(top[h], l);
                let keep = exp(top[h] - m2);
                let w = exp(l - m2);
                total[h] = total[h] * keep + w;
                acc[h] = acc[h] * keep + w * hv;
                top[h] = m2;
            }
        }
        workgroupBarrier();
    }

    // m: per head the values of the weighted mean of the pair vectors.
    for (var h = 0u; h < heads; h = h + 1u) {
        per_head[h * (HIDDEN / 4u) + lid / 4u][lid % 4u] = acc[h] / total[h];
    }
    workgroupBarrier();
    let m = linear_out_head(params.lin_v, lid, (lid / width) * (HIDDEN / 4u));

    // Gated update: x + out_proj(sigmoid(lin_ih(m) + lin_hh(xn)) * m).
    stage(m, lid);
    let gate_m = linear_out(params.lin_ih, lid);
    stage(m * sigmoid(gate_m + gate_x), lid);
    attended[out] = x + linear_out(params.out_proj, lid);
}
