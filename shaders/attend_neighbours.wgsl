// Retrieval, context encoding and cross-attention for one segment block (docs/model.md iteration
// step 3), one invocation per neighbour: the kernel for adapters that run invocations as lanes
// of CPU vector registers (software adapters), where a load that differs per invocation costs
// more than the multiply-adds it feeds. One workgroup (= one subgroup of SUBGROUP_WIDTH invocations) per
// (mode, active scene) anchor.
//   1. Prologue (invocation = SUBGROUP_WIDTH channels): xn = norm1(x), q = lin_q(xn), the folded keys
//      kq_h = W_k_h^T q_h / sqrt(d) and base = u_2 + second-layer biases, as attend.wgsl, with
//      the row sums of its LayerNorms taken by subgroup sums.
//   2. Retrieval: the walk over the scene's box hierarchy (attend_io.wgsl, boxes tested
//      SUBGROUP_WIDTH at a time by one ballot) yields runs of lane points that may hold hits;
//      their points are tested SUBGROUP_WIDTH at a time (strict |p - a| < radius, the
//      reference's rounding), hits compacted in order into a queue held in registers, from one
//      subgroup ballot per step; exact count, the linear scan's order.
//   3. Each invocation encodes one queued neighbour with code whose weights are literals
//      (generated per segment block by src/gpu/neighbour_code.rs and spliced in at the
//      `// @` marker lines) and folds it into its own online softmax; no workgroup memory and
//      no barrier between the layers.
//   4. The invocations' running sums are merged into nbar_h; the epilogue
//      (invocation = SUBGROUP_WIDTH channels) writes m = W_v_h nbar_h + b_v_h, or 0 when nothing was
//      retrieved, and the neighbour count.
// Dispatcher: src/gpu/attend.rs. Params, records, bindings and geometry: attend_io.wgsl.

override SUBGROUP_WIDTH: u32 = 8u;

var<workgroup> base: array<vec4<f32>, 16>;          // per-anchor part of every z_j

// The walk's box test (attend_io.wgsl, `walk_advance`), one box per invocation, by one ballot
// (no barrier): the mask of box records first .. first + count that may hold a hit.
fn live_boxes(first: u32, count: u32, a: Anchor, lid: u32) -> u32 {
    return subgroupBallot(lid < count && box_may_hold(first + lid, a)).x;
}

// The LayerNorm of the H channels held SUBGROUP_WIDTH apart by the invocations (`v[t]` is channel
// lid + SUBGROUP_WIDTH t), staged as element c of `staged`.
fn stage_layer_norm(v: ptr<function, array<f32, 8>>, lid: u32, n: NormAt) {
    var part = 0.0;
    for (var t = 0u; t < HIDDEN / SUBGROUP_WIDTH; t = t + 1u) {
        part += (*v)[t];
    }
    let mean = subgroupAdd(part) / f32(HIDDEN);
    var squares = 0.0;
    for (var t = 0u; t < HIDDEN / SUBGROUP_WIDTH; t = t + 1u) {
        let d = (*v)[t] - mean;
        squares += d * d;
    }
    let inv = inverseSqrt(subgroupAdd(squares) / f32(HIDDEN) + LN_EPS);
    workgroupBarrier();
    for (var t = 0u; t < HIDDEN / SUBGROUP_WIDTH; t = t + 1u) {
        let c = lid + SUBGROUP_WIDTH * t;
        staged[c / 4u][c % 4u] = ((*v)[t] - mean) * inv * weights[n.g + c] + weights[n.b + c];
    }
    workgroupBarrier();
}

// Stages `v` (channel lid + SUBGROUP_WIDTH t in v[t]) as elements of `staged`.
fn stage_spread(v: ptr<function, array<f32, 8>>, lid: u32) {
    workgroupBarrier();
    for (var t = 0u; t < HIDDEN / SUBGROUP_WIDTH; t = t + 1u) {
        let c = lid + SUBGROUP_WIDTH * t;
        staged[c / 4u][c % 4u] = (*v)[t];
    }
    workgroupBarrier();
}

@compute @workgroup_size(SUBGROUP_WIDTH)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let a = anchor_of(mode, slot);
    let scene = a.scene;
    let spread = HIDDEN / SUBGROUP_WIDTH;

    // 1. Prologue.
    var v: array<f32, 8>;
    let row = (scene * params.modes + mode) * HIDDEN;
    for (var t = 0u; t < spread; t = t + 1u) {
        v[t] = state_x[row + lid + SUBGROUP_WIDTH * t];
    }
    stage_layer_norm(&v, lid, params.norm1);
    for (var t = 0u; t < spread; t = t + 1u) {
        v[t] = linear_out(params.lin_q, lid + SUBGROUP_WIDTH * t);
    }
    stage_spread(&v, lid);
    for (var h = 0u; h < MAX_HEADS; h = h + 1u) {
        for (var t = 0u; t < spread; t = t + 1u) {
            fold_key(h, lid + SUBGROUP_WIDTH * t);
        }
    }
    let f2 = rotate_into(scenes[scene].origin - a.position, a.heading);
    for (var t = 0u; t < spread; t = t + 1u) {
        v[t] = origin_first(lid + SUBGROUP_WIDTH * t, f2);
    }
    workgroupBarrier();
    stage_layer_norm(&v, lid, params.origin_mlp.norm);
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + SUBGROUP_WIDTH * t;
        staged[c / 4u][c % 4u] = max(staged_at(c), 0.0);
    }
    workgroupBarrier();
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + SUBGROUP_WIDTH * t;
        base[c / 4u][c % 4u] = with_lane_biases(linear_out(params.origin_mlp.second, c), c);
    }
    workgroupBarrier();
    // Generated (src/gpu/neighbour_code.rs): kq{a}, base{i} and the running sums.
    // @before

    // The queue of hits not yet encoded lives in registers: entry l in invocation l's
    // `queue_lo`, entry SUBGROUP_WIDTH + l in its `queue_hi`. No barrier inside the loop (a barrier
    // would make every running value a saved coroutine value on a software adapter).
    var walk = walk_start(scenes[scene].lanes, scenes[scene].boxes);
    var queue_lo = 0u;
    var queue_hi = 0u;
    var queued = 0u;
    var total = 0u;
    loop {
        // 2. Retrieval: fill the queue up to one neighbour per invocation.
        loop {
            if (queued >= SUBGROUP_WIDTH) {
                break;
            }
            if (walk.next >= walk.stop) {
                if (!walk_advance(&walk, a, lid, SUBGROUP_WIDTH)) {
                    break;
                }
            }
            let next = walk.next;
            let index = next + lid;
            let hit = select(0u, 1u, is_hit(index, walk.stop, a));
            // The hits of this step in lane order; invocation l takes the hit that lands at
            // queue entry l (or SUBGROUP_WIDTH + l): the (l - queued)-th set bit.
            let mask = subgroupBallot(hit == 1u).x;
            let found = countOneBits(mask);
            let want = (lid + SUBGROUP_WIDTH - queued) % SUBGROUP_WIDTH;
            var rest = mask;
            for (var skip = 0u; skip < want; skip = skip + 1u) {
                rest &= rest - 1u;
            }
            if (rest != 0u) {
                let taken = next + countTrailingZeros(rest);
                if (lid >= queued) {
                    queue_lo = taken;
                } else if (lid + SUBGROUP_WIDTH < queued + found) {
                    queue_hi = taken;
                }
            }
            queued += found;
            total += found;
            walk.next += SUBGROUP_WIDTH;
        }
        if (queued == 0u) {
            break;
        }
        let tile = min(queued, SUBGROUP_WIDTH);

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
    for (var t = 0u; t < spread; t = t + 1u) {
        let c = lid + SUBGROUP_WIDTH * t;
        var m = 0.0;
        if (total > 0u) {
            m = attended_value(c);
        }
        attended[(slot * params.modes + mode) * HIDDEN + c] = m;
    }
    if (lid == 0u) {
        write_edges(a, mode, total);
    }
}
