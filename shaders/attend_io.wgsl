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
    pad0: u32,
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

// A lane point, or a box record of the retrieval's hierarchy (position: smallest corner,
// vector: largest, flags 0; see `Walk`).
struct Lane {
    position: vec2<f32>,  // scene frame, metres
    vector: vec2<f32>,    // next point minus this one, metres
    flags: u32,           // bit 0 intersection, bits 1-2 turn direction, bit 3 traffic control
    pad: u32,
}

@group(0) @binding(0) var<uniform> params: AttendParams;
@group(0) @binding(3) var<storage, read> lanes: array<Lane>;         // [P] lane points, then boxes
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

// The retrieval walks its scene's box hierarchy (src/geometry/lane_boxes.rs, whose
// `neighbours_into` is the CPU twin of this walk): chunks of BOX_CHUNK consecutive lane points
// and super-chunks of BOX_CHUNK consecutive chunks, each with its bounding box. The box records
// are `Lane`s in `lanes` after every lane point (position: smallest corner, vector: largest),
// a scene's chunk boxes from `scenes[s].boxes` on, its super-chunk boxes after them. Boxes are
// tested a window at a time, in ascending order; the points of each run of consecutive chunks
// whose box may hold a hit are tested in ascending order, so the hits are the linear scan's, in
// its order. BOX_CHUNK, BOX_SLACK, BOX_MARGIN: the generated prelude.
struct Walk {
    next: u32,        // next lane point to test
    stop: u32,        // end of the run of points being tested
    begin: u32,       // the scene's lane points [begin, end)
    end: u32,
    boxes: u32,       // its first chunk box in `lanes`
    chunks: u32,      // its chunk boxes (super-chunk boxes follow them)
    supers: u32,      // its super-chunk boxes
    chunk: u32,       // first chunk of the window in `chunk_mask`
    chunk_mask: u32,  // that window's chunks that may hold hits, not yet scanned (bit i: chunk + i)
    chunk_next: u32,  // next chunk window of the current super-chunk
    chunk_end: u32,   // end of the current super-chunk's chunks
    sup: u32,         // first super-chunk of the window in `sup_mask`
    sup_mask: u32,    // that window's super-chunks that may hold hits, not yet walked
    sup_next: u32,    // next super-chunk window
}

// The walk over lane points `range` [begin, end) whose first box record is `boxes`.
fn walk_start(range: vec2<u32>, boxes: u32) -> Walk {
    let chunks = (range.y - range.x + BOX_CHUNK - 1u) / BOX_CHUNK;
    let supers = (chunks + BOX_CHUNK - 1u) / BOX_CHUNK;
    return Walk(range.x, range.x, range.x, range.y, boxes, chunks, supers, 0u, 0u, 0u, 0u, 0u, 0u, 0u);
}

// Whether a point of box record `at` may pass the anchor's retrieval test: false only when none
// can (src/geometry/lane_boxes.rs, `box_may_hold`, says why): the per-axis gap from the anchor
// to the box is formed by the point test's own subtraction and squared as it squares, so it
// bounds every point's sum of squares from below, and the box is grown by 2^-10 of the radius
// plus 1 mm, far more than a square root's rounding can move a distance.
fn box_may_hold(at: u32, a: Anchor) -> bool {
    let b = lanes[at];
    let gap = max(max(b.position - a.position, a.position - b.vector), vec2<f32>(0.0));
    let reach = rounded(a.radius + rounded(a.radius * BOX_SLACK)) + BOX_MARGIN;
    return rounded(gap.x * gap.x) + rounded(gap.y * gap.y) < rounded(reach * reach);
}

// Moves the walk to its next run of lane points that may hold hits (`next < stop` after it);
// false when none is left. Boxes are tested `window` (at most 32) at a time by the kernel's
// `live_boxes(first, count, a, lid)`: the mask of box records first .. first + count that may
// hold a hit, the same in every invocation.
fn walk_advance(w: ptr<function, Walk>, a: Anchor, lid: u32, window: u32) -> bool {
    loop {
        if ((*w).chunk_mask != 0u) {
            // The first live chunk of the window and the live ones right after it: one run.
            let lo = countTrailingZeros((*w).chunk_mask);
            let run = countTrailingZeros(~((*w).chunk_mask >> lo));
            let first = (*w).chunk + lo;
            (*w).next = (*w).begin + first * BOX_CHUNK;
            (*w).stop = min((*w).begin + (first + run) * BOX_CHUNK, (*w).end);
            if (lo + run >= 32u) {
                (*w).chunk_mask = 0u;
            } else {
                (*w).chunk_mask &= ~0u << (lo + run);
            }
            return true;
        }
        if ((*w).chunk_next < (*w).chunk_end) {
            (*w).chunk = (*w).chunk_next;
            let count = min(window, (*w).chunk_end - (*w).chunk);
            (*w).chunk_mask = live_boxes((*w).boxes + (*w).chunk, count, a, lid);
            (*w).chunk_next += window;
            continue;
        }
        if ((*w).sup_mask != 0u) {
            let s = (*w).sup + countTrailingZeros((*w).sup_mask);
            (*w).sup_mask &= (*w).sup_mask - 1u;
            (*w).chunk_next = s * BOX_CHUNK;
            (*w).chunk_end = min((*w).chunk_next + BOX_CHUNK, (*w).chunks);
            continue;
        }
        if ((*w).sup_next < (*w).supers) {
            (*w).sup = (*w).sup_next;
            let count = min(window, (*w).supers - (*w).sup);
            (*w).sup_mask = live_boxes((*w).boxes + (*w).chunks + (*w).sup, count, a, lid);
            (*w).sup_next += window;
            continue;
        }
        break;
    }
    return false;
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

// The neighbour count of anchor `a` (its scene, at its row's iteration) of `mode` for this block.
fn write_edges(a: Anchor, mode: u32, total: u32) {
    let at = (a.scene * params.max_iterations + a.iteration) * params.segments + params.segment;
    edges[at * params.modes + mode] = i32(total);
}
