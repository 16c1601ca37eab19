// Retrieval, context encoding and cross-attention for one segment block (docs/model.md iteration
// step 3, up to `m`), fused: one workgroup per (mode, active scene) anchor.
//   1. Prologue (lane = channel): xn = norm1(x), q = lin_q(xn), the per-head folded key
//      kq_h = W_k_h^T q_h / sqrt(d) (so keys are never formed: q.(W_k n + b_k) differs from
//      kq.n by a per-head constant, which softmax ignores), and the per-anchor part of the edge
//      embedding, base = u_2 + second-layer biases of the two lane-point MLPs.
//   2. Retrieval: the walk over the scene's box hierarchy (attend_io.wgsl, boxes tested 32 at
//      a time) yields runs of lane points that may hold hits; their points are tested CHANNELS
//      at a time (f32, strict |p - a| < radius) and hits compacted in order into a queue
//      (prefix sum in workgroup memory). Only boxes that hold no hit are skipped, nothing is
//      capped: the count and the order are the linear scan's.
//   3. Each tile of up to TILE_ROWS queued neighbours is encoded as a TILE_ROWS x 64 activation
//      tile: every invocation owns a register block of each layer's output (tile.wgsl: 64 rows,
//      8 x 8 blocks; tile_half.wgsl: 32 rows, 4 x 8 blocks, within WebGPU's default 16 KiB of
//      workgroup memory), the products read the previous layer from workgroup memory and the
//      weights from a uniform region; n_j never leaves workgroup memory. Per-head logits
//      kq_h . n_j, then an online softmax per head folds the tile into running sums
//      nbar_h = sum_j alpha_j n_j.
//   4. Epilogue (lane = channel): m = W_v_h nbar_h + b_v_h per head (sum alpha = 1), or 0 when
//      nothing was retrieved. Writes m and the neighbour count (the `edges` output).
// Dispatcher: src/gpu/attend.rs. Per-neighbour weights come from a uniform region laid out by
// src/gpu/weights.rs (`neighbour_region`). Params, records, bindings and geometry: attend_io.wgsl.

// The vec4 offsets of the neighbour region's parts (IN0, IN1: the lane-point MLPs' first
// layers; SECOND0, SECOND1: their second layers, W^T; E_INT, E_TURN, E_TC: the categorical
// tables; AGG_G, AGG_B, AGG_W, AGG_BIAS, OUT_G, OUT_B: the aggregation) and its size
// NEIGHBOUR_VEC4 are the generated prelude's (src/gpu/prelude.rs, from weights.rs).

struct NeighbourWeights { v: array<vec4<f32>, NEIGHBOUR_VEC4> }

@group(0) @binding(2) var<uniform> nw: NeighbourWeights;

// TILE_ROWS, TILE_QUADS and the flag combinations' storage: the tile file (tile.wgsl or
// tile_half.wgsl).
var<workgroup> act: array<vec4<f32>, 64u * TILE_QUADS>;  // [H features][TILE_ROWS / 4] activation tile
var<workgroup> in_plane: array<vec4<f32>, TILE_ROWS>;    // [4 inputs: f0.x, f0.y, f1.x, f1.y][rows / 4]
var<workgroup> in_combo: array<u32, TILE_ROWS>;          // flag combination of each row
var<workgroup> queue: array<u32, TILE_ROWS + CHANNELS>;  // a tile and one retrieval step
var<workgroup> scan: array<u32, CHANNELS>;
var<workgroup> run_max: array<f32, MAX_HEADS>;
var<workgroup> run_sum: array<f32, MAX_HEADS>;
var<workgroup> run_fix: array<f32, MAX_HEADS>;
var<workgroup> lane_range: vec4<u32>;             // the scene's lane points [x, y), its first box z
var<workgroup> found_now: u32;
var<workgroup> box_bits: atomic<u32>;
var<workgroup> box_live: u32;

// The walk's box test (attend_io.wgsl, `walk_advance`), one box per invocation: the mask of
// box records first .. first + count (count <= 32) that may hold a hit, in every invocation.
fn live_boxes(first: u32, count: u32, a: Anchor, lid: u32) -> u32 {
    if (lid == 0u) {
        atomicStore(&box_bits, 0u);
    }
    workgroupBarrier();
    if (lid < count && box_may_hold(first + lid, a)) {
        atomicOr(&box_bits, 1u << lid);
    }
    workgroupBarrier();
    if (lid == 0u) {
        box_live = atomicLoad(&box_bits);
    }
    return workgroupUniformLoad(&box_live);
}

// ReLU(LayerNorm(W f + b)) of a 2-input layer (region at vec4 offset `at`) for this block's
// rows; the inputs are planes `plane` (x) and `plane + 1` (y) of `in_plane`.
fn first_layer(at: u32, plane: u32, rg: u32, cg: u32) -> Block {
    let c = cg * 2u;
    var b = block_splat(nw.v[at + 32u + c], nw.v[at + 33u + c]);
    b = block_fma(b, plane_rows(plane, rg), nw.v[at + c], nw.v[at + 1u + c]);
    b = block_fma(b, plane_rows(plane + 1u, rg), nw.v[at + 16u + c], nw.v[at + 17u + c]);
    b = block_layer_norm(b, rg, cg, nw.v[at + 48u + c], nw.v[at + 49u + c], nw.v[at + 64u + c], nw.v[at + 65u + c]);
    return block_relu(b);
}

// n_j for every queued row of the tile, left in `act` ([feature][row]).
fn encode_tile(rg: u32, cg: u32) {
    let h0 = first_layer(IN0, 0u, rg, cg);
    block_store(h0, rg, cg);
    workgroupBarrier();
    var z = block_product(combo_block(rg, cg), rg, cg, SECOND0);
    workgroupBarrier();
    let h1 = first_layer(IN1, 2u, rg, cg);
    block_store(h1, rg, cg);
    workgroupBarrier();
    z = block_product(z, rg, cg, SECOND1);
    let c = cg * 2u;
    z = block_relu(block_layer_norm(z, rg, cg, nw.v[AGG_G + c], nw.v[AGG_G + 1u + c], nw.v[AGG_B + c], nw.v[AGG_B + 1u + c]));
    workgroupBarrier();
    block_store(z, rg, cg);
    workgroupBarrier();
    var n = block_product(block_splat(nw.v[AGG_BIAS + c], nw.v[AGG_BIAS + 1u + c]), rg, cg, AGG_W);
    n = block_layer_norm(n, rg, cg, nw.v[OUT_G + c], nw.v[OUT_G + 1u + c], nw.v[OUT_B + c], nw.v[OUT_B + 1u + c]);
    workgroupBarrier();
    block_store(n, rg, cg);
    workgroupBarrier();
}

@compute @workgroup_size(CHANNELS)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let mode = wg.x;
    let slot = wg.y;
    let a = anchor_of(mode, slot);
    let scene = a.scene;
    let heads = params.heads;
    // Block coordinates of this invocation in the tile.
    let rg = lid / 8u;
    let cg = lid % 8u;

    // 1. Prologue (lane = channel).
    if (lid == 0u) {
        lane_range = vec4<u32>(scenes[scene].lanes, scenes[scene].boxes, 0u);
    }
    let xn = layer_norm(state_x[(scene * params.modes + mode) * HIDDEN + lid], lid, params.norm1);
    stage(xn, lid);
    let q = linear_out(params.lin_q, lid);
    stage(q, lid);
    for (var h = 0u; h < MAX_HEADS; h = h + 1u) {
        fold_key(h, lid);
    }
    let f2 = rotate_into(scenes[scene].origin - a.position, a.heading);
    let first = origin_first(lid, f2);
    let hidden = max(layer_norm(first, lid, params.origin_mlp.norm), 0.0);
    stage(hidden, lid);
    let base = with_lane_biases(linear_out(params.origin_mlp.second, lid), lid);
    combos_prepare(base, lid);
    if (lid < MAX_HEADS) {
        run_max[lid] = NEG_BIG;
        run_sum[lid] = 1.0;
        run_fix[lid] = 1.0;
        if (lid < heads) {
            run_sum[lid] = 0.0;
        }
    }
    var acc_lo = vec4<f32>(0.0);  // heads 0-3 of channel lid: sum_j alpha_j n_j
    var acc_hi = vec4<f32>(0.0);  // heads 4-7
    let range = workgroupUniformLoad(&lane_range);

    var queued = 0u;
    var walk = walk_start(range.xy, range.z);
    var total = 0u;
    loop {
        // 2. Retrieval: fill the queue up to a full tile.
        loop {
            if (queued >= TILE_ROWS) {
                break;
            }
            if (walk.next >= walk.stop) {
                if (!walk_advance(&walk, a, lid, 32u)) {
                    break;
                }
            }
            let index = walk.next + lid;
            let hit = select(0u, 1u, is_hit(index, walk.stop, a));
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
            walk.next += CHANNELS;
        }
        if (queued == 0u) {
            break;
        }
        let tile = min(queued, TILE_ROWS);
        workgroupBarrier();

        // 3a. Edge inputs of row lid, then the tile's embeddings n_j into `act`.
        var f0 = vec2<f32>(0.0);
        var f1 = vec2<f32>(0.0);
        var combo = 0u;
        if (lid < tile) {
            let lane = lanes[queue[lid]];
            f0 = rotate_into(lane.vector, a.heading);
            f1 = rotate_into(lane.position - a.position, a.heading);
            let turn = (lane.flags >> 1u) & 3u;
            combo = (lane.flags & 1u) * 6u + turn * 2u + ((lane.flags >> 3u) & 1u);
        }
        if (lid < TILE_ROWS) {
            in_plane[lid / 4u][lid % 4u] = f0.x;
            in_plane[TILE_QUADS + lid / 4u][lid % 4u] = f0.y;
            in_plane[2u * TILE_QUADS + lid / 4u][lid % 4u] = f1.x;
            in_plane[3u * TILE_QUADS + lid / 4u][lid % 4u] = f1.y;
            in_combo[lid] = combo;
        }
        workgroupBarrier();
        encode_tile(rg, cg);

        // 3b. Logits: this block's rows for head cg (lane), l = kq_h . n_j.
        block_logits(rg, cg, heads);
        workgroupBarrier();

        // 3c. Online softmax bookkeeping (lane = head): logits become weights exp(l - max).
        if (lid < heads) {
            let at = lid / 4u;
            let c = lid % 4u;
            var tile_max = NEG_BIG;
            for (var j = 0u; j < tile; j = j + 1u) {
                tile_max = max(tile_max, per_head[2u * j + at][c]);
            }
            let old_max = run_max[lid];
            let new_max = max(old_max, tile_max);
            let fix = exp(old_max - new_max);
            var sum = run_sum[lid] * fix;
            for (var j = 0u; j < TILE_ROWS; j = j + 1u) {
                var p = 0.0;
                if (j < tile) {
                    p = exp(per_head[2u * j + at][c] - new_max);
                }
                per_head[2u * j + at][c] = p;
                sum += p;
            }
            run_max[lid] = new_max;
            run_sum[lid] = sum;
            run_fix[lid] = fix;
        }
        workgroupBarrier();

        // 3d. Weighted sums (lane = channel): acc_h += sum_j p_hj n_j.
        acc_lo *= vec4<f32>(run_fix[0], run_fix[1], run_fix[2], run_fix[3]);
        acc_hi *= vec4<f32>(run_fix[4], run_fix[5], run_fix[6], run_fix[7]);
        for (var j4 = 0u; j4 < (tile + 3u) / 4u; j4 = j4 + 1u) {
            let v = act[lid * TILE_QUADS + j4];
            let w = 8u * j4;
            acc_lo = fma(vec4<f32>(v.x), per_head[w], acc_lo);
            acc_hi = fma(vec4<f32>(v.x), per_head[w + 1u], acc_hi);
            acc_lo = fma(vec4<f32>(v.y), per_head[w + 2u], acc_lo);
            acc_hi = fma(vec4<f32>(v.y), per_head[w + 3u], acc_hi);
            acc_lo = fma(vec4<f32>(v.z), per_head[w + 4u], acc_lo);
            acc_hi = fma(vec4<f32>(v.z), per_head[w + 5u], acc_hi);
            acc_lo = fma(vec4<f32>(v.w), per_head[w + 6u], acc_lo);
            acc_hi = fma(vec4<f32>(v.w), per_head[w + 7u], acc_hi);
        }
        // The rest of the queue moves to its front: read before the barrier, written after it
        // (with 32-row tiles the two ranges overlap).
        let rest = queued - tile;
        var moved = 0u;
        if (lid < rest) {
            moved = queue[TILE_ROWS + lid];
        }
        workgroupBarrier();
        if (lid < rest) {
            queue[lid] = moved;
        }
        workgroupBarrier();
        queued = rest;
    }

    // 4. Epilogue (lane = channel): m = W_v_h nbar_h + b_v_h.
    var m = 0.0;
    if (total > 0u) {
        let sums_lo = vec4<f32>(run_sum[0], run_sum[1], run_sum[2], run_sum[3]);
        let sums_hi = vec4<f32>(run_sum[4], run_sum[5], run_sum[6], run_sum[7]);
        let nbar_lo = acc_lo / sums_lo;
        let nbar_hi = acc_hi / sums_hi;
        // nbar[h][c] at per_head[16 h + c / 4][c % 4].
        let at = lid / 4u;
        let c = lid % 4u;
        per_head[at][c] = nbar_lo.x;
        per_head[16u + at][c] = nbar_lo.y;
        per_head[32u + at][c] = nbar_lo.z;
        per_head[48u + at][c] = nbar_lo.w;
        per_head[64u + at][c] = nbar_hi.x;
        per_head[80u + at][c] = nbar_hi.y;
        per_head[96u + at][c] = nbar_hi.z;
        per_head[112u + at][c] = nbar_hi.w;
        workgroupBarrier();
        m = attended_value(lid);
    }
    attended[(slot * params.modes + mode) * HIDDEN + lid] = m;
    if (lid == 0u) {
        write_edges(a, mode, total);
    }
}
