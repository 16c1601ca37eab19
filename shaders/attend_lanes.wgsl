// Retrieval, context encoding and cross-attention for one segment block (MODEL.md iteration
// step 3), one invocation per neighbour: the kernel for adapters that run invocations as lanes
// of CPU vector registers (software adapters), where a load that differs per invocation costs
// more than the multiply-adds it feeds. One workgroup (= one subgroup of LANES invocations) per
// (mode, active scene) anchor.
//   1. Prologue (invocation = LANES channels): xn = norm1(x), q = lin_q(xn), the folded keys
//      kq_h = W_k_h^T q_h / sqrt(d) and base = u_2 + second-layer biases, as attend.wgsl, with
//      the row sums of its LayerNorms taken by subgroup sums.
//   2. Retrieval: lane points tested LANES at a time (strict |p - a| < radius, the reference's
//      rounding), hits compacted in order into a queue held in registers, from one subgroup
//      ballot per step; exact count.
//   3. Each invocation encodes one queued neighbour with code whose weights are literals
//      (generated per segment block by src/gpu/neighbour_code.rs and spliced in at the
//      `// @` marker lines) and folds it into its own online softmax; no workgroup memory and
//      no barrier between the layers.
//   4. The invocations' running sums are merged into nbar_h; the epilogue
//      (invocation = LANES channels) writes m = W_v_h nbar_h + b_v_h, or 0 when nothing was
//      retrieved, and the neighbour count.
// Dispatcher: src/gpu/attend.rs. Params, records, bindings and geometry: attend_io.wgsl.

override LANES: u32 = 8u;

var<workgroup> folded_key: array<vec4<f32>, 128>;   // [MAX_HEADS][H / 4]
var<workgroup> base: array<vec4<f32>, 16>;          // per-anchor part of every z_j
var<workgroup> nbar: array<vec4<f32>, 128>;         // [MAX_HEADS][H / 4]

// The LayerNorm of the H channels held LANES apart by the invocations (`v[t]` is channel
// lid + LANES t), staged as element c of `staged`.
fn stage_layer_norm(v: ptr<function, array<f32, 8>>, lid: u32, n: NormAt) {
    var part = 0.0;
    for (var t = 0u; t < HIDDEN / LANES; t = t + 1u) {
        part += (*v)[t];
    }
    let mean = subgroupAdd(part) / f32(HIDDEN);
    var squares = 0.0;
    for (var t = 0u; t < HIDDEN / LANES; t = t + 1u) {
        let d = (*v)[t] - mean;
        squares += d * d;
    }
    let inv = inverseSqrt(subgroupAdd(squares) / f32(HIDDEN) + LN_EPS);
    workgroupBarrier();
    for (var t = 0u; t < HIDDEN / LANES; t = t + 1u) {
        let c = lid + LANES * t;
        staged[c / 4u][c % 4u] = ((*v)[t] - mean) * inv * weights[n.g + c] + weights[n.b + c];
    }
    workgroupBarrier();
}

// Stages `v` (channel lid + LANES t in v[t]) as elements of `staged`.
fn stage_spread(v: ptr<function, array<f32, 8>>, lid: u32) {
    workgroupBarrier();
    for (var t = 0u; t < HIDDEN / LANES; t = t + 1u) {
        let c = lid + LANES * t;
        staged[c / 4u][c % 4u] = (*v)[t];
    }
    workgroupBarrier();
}

@compute @workgroup_size(LANES)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let a = anchors[(slot * params.segments + params.segment) * params.modes + mode];
    let scene = a.scene;
    let heads = params.heads;
    let hd = params.head_dim;
    let spread = HIDDEN / LANES;

    // 1. Prologue.
    var v: array<f32, 8>;
    let row = (scene * params.modes + mode) * HIDDEN;
    for (var t = 0u; t < spread; t = t + 1u) {
        v[t] = state_x[row + lid + LANES * t];
    }
    stage_layer_norm(&v, lid, params.norm1);
    for (var t = 0u; t < spread; t = t + 1u) {
        v[t] = linear_out(params.lin_q, lid + LANES * t);
    }
    stage_spread(&v, lid);
    for (var h = 0u; h < MAX_HEADS; h = h + 1u) {
        for (var t = 0u; t < spread; t = t + 1u) {
            let i = lid + LANES * t;
            var key = 0.0;
            if (h < heads) {
                for (var c = h * hd; c < (h + 1u) * hd; c = c + 1u) {
                    key += weights[params.lin_k.w + c * HIDDEN + i] * staged_at(c);
                }
            }
            folded_key[h * 16u + i / 4u][i % 4u] = key * params.key_scale;
        }
    }
    let m2 = params.origin_mlp;
    let f2 = rotate_into(scenes[scene].origin - a.position, a.heading);
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + LANES * t;
        v[t] = weights[m2.first.b + c] + weights[m2.first.w + c] * f2.x
            + weights[m2.first.w + HIDDEN + c] * f2.y;
    }
    workgroupBarrier();
    stage_layer_norm(&v, lid, m2.norm);
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + LANES * t;
        staged[c / 4u][c % 4u] = max(staged_at(c), 0.0);
    }
    workgroupBarrier();
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + LANES * t;
        let u2 = linear_out(m2.second, c);
        base[c / 4u][c % 4u] = u2 + weights[params.lane_bias0 + c] + weights[params.lane_bias1 + c];
    }
    workgroupBarrier();
    // Generated (src/gpu/neighbour_code.rs): kq{a}, base{i} and the running sums.
    // @before

    // The queue of hits not yet encoded lives in registers: entry l in invocation l's
    // `queue_lo`, entry LANES + l in its `queue_hi`. No barrier inside the loop (a barrier
    // would make every running value a saved coroutine value on a software adapter).
    let range = scenes[scene].lanes;
    var queue_lo = 0u;
    var queue_hi = 0u;
    var queued = 0u;
    var next = range.x;
    var total = 0u;
    loop {
        // 2. Retrieval: fill the queue up to one neighbour per invocation.
        loop {
            if (queued >= LANES || next >= range.y) {
                break;
            }
            let index = next + lid;
            var hit = 0u;
            if (index < range.y) {
                if (distance(lanes[index].position - a.position) < a.radius) {
                    hit = 1u;
                }
            }
            // The hits of this step in lane order; invocation l takes the hit that lands at
            // queue entry l (or LANES + l): the (l - queued)-th set bit.
            let mask = subgroupBallot(hit == 1u).x;
            let found = countOneBits(mask);
            let want = (lid + LANES - queued) % LANES;
            var rest = mask;
            for (var skip = 0u; skip < want; skip = skip + 1u) {
                rest &= rest - 1u;
            }
            if (rest != 0u) {
                let taken = next + countTrailingZeros(rest);
                if (lid >= queued) {
                    queue_lo = taken;
                } else if (lid + LANES < queued + found) {
                    queue_hi = taken;
                }
            }
            queued += found;
            total += found;
            next += LANES;
        }
        if (queued == 0u) {
            break;
        }
        let tile = min(queued, LANES);

        // 3. One neighbour per invocation, folded into this invocation's softmax.
        let live = lid < tile;
        let lane = lanes[select(subgroupShuffle(queue_lo, 0u), queue_lo, live)];
        let f0 = rotate_into(lane.vector, a.heading);
        let f1 = rotate_into(lane.position - a.position, a.heading);
        let flags = lane.flags;
        // Generated: encode the neighbour, fold it into this invocation's sums.
        // @step

        queue_lo = queue_hi;
        queued -= tile;
    }

    // 4. Merge and epilogue: m = W_v_h nbar_h + b_v_h.
    if (total > 0u) {
        // Generated: merge the invocations' sums into nbar.
        // @merge
    }
    workgroupBarrier();
    let lv = params.lin_v;
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + LANES * t;
        var m = 0.0;
        if (total > 0u) {
            let h = c / hd;
            m = weights[lv.b + c];
            let w_at = lv.w / 4u + c;
            for (var i4 = 0u; i4 < HIDDEN / 4u; i4 = i4 + 1u) {
                m += dot(weights4[w_at + i4 * HIDDEN], nbar[16u * h + i4]);
            }
        }
        attended[(slot * params.modes + mode) * HIDDEN + c] = m;
    }
    if (lid == 0u) {
        let at = (scene * params.max_iterations + params.iteration) * params.segments + params.segment;
        edges[at * params.modes + mode] = i32(total);
    }
}
