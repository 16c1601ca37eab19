// Register tiles for attend.wgsl, 64 neighbours per tile: each invocation holds an 8 x 8 block
// of a 64 x 64 activation tile (8 neighbours, rows rg*8..rg*8+8; 8 channels, columns
// cg*8..cg*8+8) as 16 named vec4 values (never an indexed array, so every access stays in
// registers), and the helpers that multiply, normalise and store such blocks, read the tile's
// edge inputs and flag combinations, and form its logits. `Rows` holds one scalar per row of a
// block. Row-wise LayerNorm sums cross the 8 invocations of a row group with
// `rows_across_group`, defined by tile_rows.wgsl (workgroup memory) or tile_rows_subgroup.wgsl
// (subgroup sums). tile_half.wgsl is the same for 32-neighbour tiles (WebGPU's default 16 KiB
// of workgroup memory); attend.wgsl is written against either.

const TILE_ROWS: u32 = 64u;   // neighbours per tile
const TILE_QUADS: u32 = 16u;  // TILE_ROWS / 4: vec4s of one feature over the tile's rows

var<workgroup> combos: array<vec4<f32>, 192>;  // [12 flag combinations][H / 4]: base + tables

struct Block {
    r0a: vec4<f32>,  // row 0, columns 0-3
    r0b: vec4<f32>,  // row 0, columns 4-7
    r1a: vec4<f32>,  // row 1, columns 0-3
    r1b: vec4<f32>,  // row 1, columns 4-7
    r2a: vec4<f32>,  // row 2, columns 0-3
    r2b: vec4<f32>,  // row 2, columns 4-7
    r3a: vec4<f32>,  // row 3, columns 0-3
    r3b: vec4<f32>,  // row 3, columns 4-7
    r4a: vec4<f32>,  // row 4, columns 0-3
    r4b: vec4<f32>,  // row 4, columns 4-7
    r5a: vec4<f32>,  // row 5, columns 0-3
    r5b: vec4<f32>,  // row 5, columns 4-7
    r6a: vec4<f32>,  // row 6, columns 0-3
    r6b: vec4<f32>,  // row 6, columns 4-7
    r7a: vec4<f32>,  // row 7, columns 0-3
    r7b: vec4<f32>,  // row 7, columns 4-7
}

struct Rows {
    lo: vec4<f32>,  // rows 0-3
    hi: vec4<f32>,  // rows 4-7
}

// Every row equal to the columns (a, b).
fn block_splat(a: vec4<f32>, b: vec4<f32>) -> Block {
    return Block(a, b, a, b, a, b, a, b, a, b, a, b, a, b, a, b);
}

// This block's rows of input plane `plane` of `in_plane` ([plane][TILE_QUADS]).
fn plane_rows(plane: u32, rg: u32) -> Rows {
    let x = plane * TILE_QUADS + rg * 2u;
    return Rows(in_plane[x], in_plane[x + 1u]);
}

// x + h_r * (wa, wb) for every row r, h one scalar per row (the 2-input layers).
fn block_fma(x: Block, h: Rows, wa: vec4<f32>, wb: vec4<f32>) -> Block {
    let lo = h.lo;
    let hi = h.hi;
    var y: Block;
    y.r0a = fma(vec4<f32>(lo.x), wa, x.r0a);
    y.r0b = fma(vec4<f32>(lo.x), wb, x.r0b);
    y.r1a = fma(vec4<f32>(lo.y), wa, x.r1a);
    y.r1b = fma(vec4<f32>(lo.y), wb, x.r1b);
    y.r2a = fma(vec4<f32>(lo.z), wa, x.r2a);
    y.r2b = fma(vec4<f32>(lo.z), wb, x.r2b);
    y.r3a = fma(vec4<f32>(lo.w), wa, x.r3a);
    y.r3b = fma(vec4<f32>(lo.w), wb, x.r3b);
    y.r4a = fma(vec4<f32>(hi.x), wa, x.r4a);
    y.r4b = fma(vec4<f32>(hi.x), wb, x.r4b);
    y.r5a = fma(vec4<f32>(hi.y), wa, x.r5a);
    y.r5b = fma(vec4<f32>(hi.y), wb, x.r5b);
    y.r6a = fma(vec4<f32>(hi.z), wa, x.r6a);
    y.r6b = fma(vec4<f32>(hi.z), wb, x.r6b);
    y.r7a = fma(vec4<f32>(hi.w), wa, x.r7a);
    y.r7b = fma(vec4<f32>(hi.w), wb, x.r7b);
    return y;
}

// Per-row sums of the block's 8 columns.
fn block_row_sums(x: Block) -> Rows {
    let one = vec4<f32>(1.0);
    return Rows(
        vec4<f32>(dot(x.r0a, one) + dot(x.r0b, one), dot(x.r1a, one) + dot(x.r1b, one), dot(x.r2a, one) + dot(x.r2b, one), dot(x.r3a, one) + dot(x.r3b, one)),
        vec4<f32>(dot(x.r4a, one) + dot(x.r4b, one), dot(x.r5a, one) + dot(x.r5b, one), dot(x.r6a, one) + dot(x.r6b, one), dot(x.r7a, one) + dot(x.r7b, one)),
    );
}

// Per-row sums of squares.
fn block_row_squares(x: Block) -> Rows {
    return Rows(
        vec4<f32>(dot(x.r0a, x.r0a) + dot(x.r0b, x.r0b), dot(x.r1a, x.r1a) + dot(x.r1b, x.r1b), dot(x.r2a, x.r2a) + dot(x.r2b, x.r2b), dot(x.r3a, x.r3a) + dot(x.r3b, x.r3b)),
        vec4<f32>(dot(x.r4a, x.r4a) + dot(x.r4b, x.r4b), dot(x.r5a, x.r5a) + dot(x.r5b, x.r5b), dot(x.r6a, x.r6a) + dot(x.r6b, x.r6b), dot(x.r7a, x.r7a) + dot(x.r7b, x.r7b)),
    );
}

// x_r - m_r for every row.
fn block_sub_rows(x: Block, m: Rows) -> Block {
    var y: Block;
    y.r0a = x.r0a - vec4<f32>(m.lo.x);
    y.r0b = x.r0b - vec4<f32>(m.lo.x);
    y.r1a = x.r1a - vec4<f32>(m.lo.y);
    y.r1b = x.r1b - vec4<f32>(m.lo.y);
    y.r2a = x.r2a - vec4<f32>(m.lo.z);
    y.r2b = x.r2b - vec4<f32>(m.lo.z);
    y.r3a = x.r3a - vec4<f32>(m.lo.w);
    y.r3b = x.r3b - vec4<f32>(m.lo.w);
    y.r4a = x.r4a - vec4<f32>(m.hi.x);
    y.r4b = x.r4b - vec4<f32>(m.hi.x);
    y.r5a = x.r5a - vec4<f32>(m.hi.y);
    y.r5b = x.r5b - vec4<f32>(m.hi.y);
    y.r6a = x.r6a - vec4<f32>(m.hi.z);
    y.r6b = x.r6b - vec4<f32>(m.hi.z);
    y.r7a = x.r7a - vec4<f32>(m.hi.w);
    y.r7b = x.r7b - vec4<f32>(m.hi.w);
    return y;
}

// x_r * s_r * (ga, gb) + (ba, bb): the scale and affine part of a LayerNorm.
fn block_norm_affine(x: Block, s: Rows, ga: vec4<f32>, gb: vec4<f32>, ba: vec4<f32>, bb: vec4<f32>) -> Block {
    var y: Block;
    y.r0a = fma(x.r0a * s.lo.x, ga, ba);
    y.r0b = fma(x.r0b * s.lo.x, gb, bb);
    y.r1a = fma(x.r1a * s.lo.y, ga, ba);
    y.r1b = fma(x.r1b * s.lo.y, gb, bb);
    y.r2a = fma(x.r2a * s.lo.z, ga, ba);
    y.r2b = fma(x.r2b * s.lo.z, gb, bb);
    y.r3a = fma(x.r3a * s.lo.w, ga, ba);
    y.r3b = fma(x.r3b * s.lo.w, gb, bb);
    y.r4a = fma(x.r4a * s.hi.x, ga, ba);
    y.r4b = fma(x.r4b * s.hi.x, gb, bb);
    y.r5a = fma(x.r5a * s.hi.y, ga, ba);
    y.r5b = fma(x.r5b * s.hi.y, gb, bb);
    y.r6a = fma(x.r6a * s.hi.z, ga, ba);
    y.r6b = fma(x.r6b * s.hi.z, gb, bb);
    y.r7a = fma(x.r7a * s.hi.w, ga, ba);
    y.r7b = fma(x.r7b * s.hi.w, gb, bb);
    return y;
}

fn block_relu(x: Block) -> Block {
    let z = vec4<f32>(0.0);
    var y: Block;
    y.r0a = max(x.r0a, z);
    y.r0b = max(x.r0b, z);
    y.r1a = max(x.r1a, z);
    y.r1b = max(x.r1b, z);
    y.r2a = max(x.r2a, z);
    y.r2b = max(x.r2b, z);
    y.r3a = max(x.r3a, z);
    y.r3b = max(x.r3b, z);
    y.r4a = max(x.r4a, z);
    y.r4b = max(x.r4b, z);
    y.r5a = max(x.r5a, z);
    y.r5b = max(x.r5b, z);
    y.r6a = max(x.r6a, z);
    y.r6b = max(x.r6b, z);
    y.r7a = max(x.r7a, z);
    y.r7b = max(x.r7b, z);
    return y;
}

// LayerNorm of every row of the 64 x 64 tile this block belongs to (biased variance).
fn block_layer_norm(x: Block, rg: u32, cg: u32, ga: vec4<f32>, gb: vec4<f32>, ba: vec4<f32>, bb: vec4<f32>) -> Block {
    let mean = rows_across_group(block_row_sums(x), rg, cg);
    let d = block_sub_rows(x, Rows(mean.lo / 64.0, mean.hi / 64.0));
    let sq = rows_across_group(block_row_squares(d), rg, cg);
    let inv = Rows(inverseSqrt(sq.lo / 64.0 + vec4<f32>(LN_EPS)), inverseSqrt(sq.hi / 64.0 + vec4<f32>(LN_EPS)));
    return block_norm_affine(d, inv, ga, gb, ba, bb);
}

// Writes the block into a [64 features][64 rows] tile stored as vec4 over rows:
// element (row j, feature f) at tile[f * 16 + j / 4][j % 4].
fn block_store(x: Block, rg: u32, cg: u32) {
    let at = cg * 8u * 16u + rg * 2u;
    act[at + 0u] = vec4<f32>(x.r0a.x, x.r1a.x, x.r2a.x, x.r3a.x);
    act[at + 1u] = vec4<f32>(x.r4a.x, x.r5a.x, x.r6a.x, x.r7a.x);
    act[at + 16u] = vec4<f32>(x.r0a.y, x.r1a.y, x.r2a.y, x.r3a.y);
    act[at + 17u] = vec4<f32>(x.r4a.y, x.r5a.y, x.r6a.y, x.r7a.y);
    act[at + 32u] = vec4<f32>(x.r0a.z, x.r1a.z, x.r2a.z, x.r3a.z);
    act[at + 33u] = vec4<f32>(x.r4a.z, x.r5a.z, x.r6a.z, x.r7a.z);
    act[at + 48u] = vec4<f32>(x.r0a.w, x.r1a.w, x.r2a.w, x.r3a.w);
    act[at + 49u] = vec4<f32>(x.r4a.w, x.r5a.w, x.r6a.w, x.r7a.w);
    act[at + 64u] = vec4<f32>(x.r0b.x, x.r1b.x, x.r2b.x, x.r3b.x);
    act[at + 65u] = vec4<f32>(x.r4b.x, x.r5b.x, x.r6b.x, x.r7b.x);
    act[at + 80u] = vec4<f32>(x.r0b.y, x.r1b.y, x.r2b.y, x.r3b.y);
    act[at + 81u] = vec4<f32>(x.r4b.y, x.r5b.y, x.r6b.y, x.r7b.y);
    act[at + 96u] = vec4<f32>(x.r0b.z, x.r1b.z, x.r2b.z, x.r3b.z);
    act[at + 97u] = vec4<f32>(x.r4b.z, x.r5b.z, x.r6b.z, x.r7b.z);
    act[at + 112u] = vec4<f32>(x.r0b.w, x.r1b.w, x.r2b.w, x.r3b.w);
    act[at + 113u] = vec4<f32>(x.r4b.w, x.r5b.w, x.r6b.w, x.r7b.w);
}

// x + A W over all 64 features k: A the tile in `act` (rows of this block), W^T at vec4
// offset `w` of the neighbour weights (row k at w + 16 k). The accumulators are plain locals.
fn block_product(x: Block, rg: u32, cg: u32, w: u32) -> Block {
    var r0a = x.r0a;
    var r0b = x.r0b;
    var r1a = x.r1a;
    var r1b = x.r1b;
    var r2a = x.r2a;
    var r2b = x.r2b;
    var r3a = x.r3a;
    var r3b = x.r3b;
    var r4a = x.r4a;
    var r4b = x.r4b;
    var r5a = x.r5a;
    var r5b = x.r5b;
    var r6a = x.r6a;
    var r6b = x.r6b;
    var r7a = x.r7a;
    var r7b = x.r7b;
    for (var k = 0u; k < 64u; k = k + 1u) {
        let a = k * 16u + rg * 2u;
        let lo = act[a];
        let hi = act[a + 1u];
        let r = w + k * 16u + cg * 2u;
        let wa = nw.v[r];
        let wb = nw.v[r + 1u];
        r0a = fma(vec4<f32>(lo.x), wa, r0a);
        r0b = fma(vec4<f32>(lo.x), wb, r0b);
        r1a = fma(vec4<f32>(lo.y), wa, r1a);
        r1b = fma(vec4<f32>(lo.y), wb, r1b);
        r2a = fma(vec4<f32>(lo.z), wa, r2a);
        r2b = fma(vec4<f32>(lo.z), wb, r2b);
        r3a = fma(vec4<f32>(lo.w), wa, r3a);
        r3b = fma(vec4<f32>(lo.w), wb, r3b);
        r4a = fma(vec4<f32>(hi.x), wa, r4a);
        r4b = fma(vec4<f32>(hi.x), wb, r4b);
        r5a = fma(vec4<f32>(hi.y), wa, r5a);
        r5b = fma(vec4<f32>(hi.y), wb, r5b);
        r6a = fma(vec4<f32>(hi.z), wa, r6a);
        r6b = fma(vec4<f32>(hi.z), wb, r6b);
        r7a = fma(vec4<f32>(hi.w), wa, r7a);
        r7b = fma(vec4<f32>(hi.w), wb, r7b);
    }
    return Block(r0a, r0b, r1a, r1b, r2a, r2b, r3a, r3b, r4a, r4b, r5a, r5b, r6a, r6b, r7a, r7b);
}

// Keeps the per-anchor base z channel `lid` (`base`) with each of the 12 flag combinations'
// categorical embeddings added: (e_int + e_turn) + e_tc, then base + that.
fn combos_prepare(base: f32, lid: u32) {
    for (var f = 0u; f < 12u; f = f + 1u) {
        let is_int = f / 6u;
        let turn = (f / 2u) % 3u;
        let is_tc = f % 2u;
        let e = nw.v[E_INT + is_int * 16u + lid / 4u][lid % 4u]
            + nw.v[E_TURN + turn * 16u + lid / 4u][lid % 4u]
            + nw.v[E_TC + is_tc * 16u + lid / 4u][lid % 4u];
        combos[f * 16u + lid / 4u][lid % 4u] = base + e;
    }
}

// The per-row starting value of z: base + the row's three categorical embeddings.
fn combo_block(rg: u32, cg: u32) -> Block {
    let j = rg * 8u;
    let c = cg * 2u;
    var b: Block;
    let f0 = in_combo[j + 0u] * 16u + c;
    b.r0a = combos[f0];
    b.r0b = combos[f0 + 1u];
    let f1 = in_combo[j + 1u] * 16u + c;
    b.r1a = combos[f1];
    b.r1b = combos[f1 + 1u];
    let f2 = in_combo[j + 2u] * 16u + c;
    b.r2a = combos[f2];
    b.r2b = combos[f2 + 1u];
    let f3 = in_combo[j + 3u] * 16u + c;
    b.r3a = combos[f3];
    b.r3b = combos[f3 + 1u];
    let f4 = in_combo[j + 4u] * 16u + c;
    b.r4a = combos[f4];
    b.r4b = combos[f4 + 1u];
    let f5 = in_combo[j + 5u] * 16u + c;
    b.r5a = combos[f5];
    b.r5b = combos[f5 + 1u];
    let f6 = in_combo[j + 6u] * 16u + c;
    b.r6a = combos[f6];
    b.r6b = combos[f6 + 1u];
    let f7 = in_combo[j + 7u] * 16u + c;
    b.r7a = combos[f7];
    b.r7b = combos[f7 + 1u];
    return b;
}

// Logits of this block's rows for head cg (where cg < heads): l = kq_h . n_j over the tile in
// `act`, into `per_head` ([rows][MAX_HEADS / 4]).
fn block_logits(rg: u32, cg: u32, heads: u32) {
    var l_lo = vec4<f32>(0.0);
    var l_hi = vec4<f32>(0.0);
    if (cg < heads) {
        for (var i4 = 0u; i4 < 16u; i4 = i4 + 1u) {
            let k = folded_key[cg * 16u + i4];
            let at = i4 * 64u + rg * 2u;
            l_lo = fma(vec4<f32>(k.x), act[at], l_lo);
            l_hi = fma(vec4<f32>(k.x), act[at + 1u], l_hi);
            l_lo = fma(vec4<f32>(k.y), act[at + 16u], l_lo);
            l_hi = fma(vec4<f32>(k.y), act[at + 17u], l_hi);
            l_lo = fma(vec4<f32>(k.z), act[at + 32u], l_lo);
            l_hi = fma(vec4<f32>(k.z), act[at + 33u], l_hi);
            l_lo = fma(vec4<f32>(k.w), act[at + 48u], l_lo);
            l_hi = fma(vec4<f32>(k.w), act[at + 49u], l_hi);
        }
    }
    let w_at = rg * 16u + cg / 4u;
    let w_c = cg % 4u;
    per_head[w_at + 0u][w_c] = l_lo.x;
    per_head[w_at + 2u][w_c] = l_lo.y;
    per_head[w_at + 4u][w_c] = l_lo.z;
    per_head[w_at + 6u][w_c] = l_lo.w;
    per_head[w_at + 8u][w_c] = l_hi.x;
    per_head[w_at + 10u][w_c] = l_hi.y;
    per_head[w_at + 12u][w_c] = l_hi.z;
    per_head[w_at + 14u][w_c] = l_hi.w;
}
