// Register tiles for attend.wgsl, 32 neighbours per tile (tile.wgsl's twin for adapters with
// WebGPU's default 16 KiB of workgroup memory): each invocation holds a 4 x 8 block of a
// 32 x 64 activation tile (4 neighbours, rows rg*4..rg*4+4; 8 channels, columns cg*8..cg*8+8) as
// 8 named vec4 values, with the same helpers as tile.wgsl. The flag combinations are not kept
// (3 KiB): each row's categorical embeddings are added to the per-anchor base as it is read, in
// the order tile.wgsl adds them. Row-wise LayerNorm sums cross the 8 invocations of a row group
// with `rows_across_group` (tile_half_rows.wgsl or tile_half_rows_subgroup.wgsl).

const TILE_ROWS: u32 = 32u;  // neighbours per tile
const TILE_QUADS: u32 = 8u;  // TILE_ROWS / 4: vec4s of one feature over the tile's rows

var<workgroup> combo_base: array<vec4<f32>, 16>;  // [H / 4]: the per-anchor base of z

struct Block {
    r0a: vec4<f32>,  // row 0, columns 0-3
    r0b: vec4<f32>,  // row 0, columns 4-7
    r1a: vec4<f32>,
    r1b: vec4<f32>,
    r2a: vec4<f32>,
    r2b: vec4<f32>,
    r3a: vec4<f32>,
    r3b: vec4<f32>,
}

struct Rows {
    lo: vec4<f32>,  // rows 0-3
}

fn block_splat(a: vec4<f32>, b: vec4<f32>) -> Block {
    return Block(a, b, a, b, a, b, a, b);
}

// This block's rows of input plane `plane` of `in_plane` ([plane][TILE_QUADS]).
fn plane_rows(plane: u32, rg: u32) -> Rows {
    return Rows(in_plane[plane * TILE_QUADS + rg]);
}

// x + h_r * (wa, wb) for every row r (the 2-input layers).
fn block_fma(x: Block, h: Rows, wa: vec4<f32>, wb: vec4<f32>) -> Block {
    let lo = h.lo;
    var y: Block;
    y.r0a = fma(vec4<f32>(lo.x), wa, x.r0a);
    y.r0b = fma(vec4<f32>(lo.x), wb, x.r0b);
    y.r1a = fma(vec4<f32>(lo.y), wa, x.r1a);
    y.r1b = fma(vec4<f32>(lo.y), wb, x.r1b);
    y.r2a = fma(vec4<f32>(lo.z), wa, x.r2a);
    y.r2b = fma(vec4<f32>(lo.z), wb, x.r2b);
    y.r3a = fma(vec4<f32>(lo.w), wa, x.r3a);
    y.r3b = fma(vec4<f32>(lo.w), wb, x.r3b);
    return y;
}

fn block_row_sums(x: Block) -> Rows {
    let one = vec4<f32>(1.0);
    return Rows(vec4<f32>(dot(x.r0a, one) + dot(x.r0b, one), dot(x.r1a, one) + dot(x.r1b, one), dot(x.r2a, one) + dot(x.r2b, one), dot(x.r3a, one) + dot(x.r3b, one)));
}

fn block_row_squares(x: Block) -> Rows {
    return Rows(vec4<f32>(dot(x.r0a, x.r0a) + dot(x.r0b, x.r0b), dot(x.r1a, x.r1a) + dot(x.r1b, x.r1b), dot(x.r2a, x.r2a) + dot(x.r2b, x.r2b), dot(x.r3a, x.r3a) + dot(x.r3b, x.r3b)));
}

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
    return y;
}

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
    return y;
}

fn block_relu(x: Block) -> Block {
    let z = vec4<f32>(0.0);
    return Block(max(x.r0a, z), max(x.r0b, z), max(x.r1a, z), max(x.r1b, z), max(x.r2a, z), max(x.r2b, z), max(x.r3a, z), max(x.r3b, z));
}

// LayerNorm of every row of the tile this block belongs to (biased variance).
fn block_layer_norm(x: Block, rg: u32, cg: u32, ga: vec4<f32>, gb: vec4<f32>, ba: vec4<f32>, bb: vec4<f32>) -> Block {
    let mean = rows_across_group(block_row_sums(x), rg, cg);
    let d = block_sub_rows(x, Rows(mean.lo / 64.0));
    let sq = rows_across_group(block_row_squares(d), rg, cg);
    let inv = Rows(inverseSqrt(sq.lo / 64.0 + vec4<f32>(LN_EPS)));
    return block_norm_affine(d, inv, ga, gb, ba, bb);
}

// Writes the block into a [64 features][32 rows] tile stored as vec4 over rows:
// element (row j, feature f) at tile[f * 8 + j / 4][j % 4].
fn block_store(x: Block, rg: u32, cg: u32) {
    let at = cg * 8u * 8u + rg;
    act[at + 0u] = vec4<f32>(x.r0a.x, x.r1a.x, x.r2a.x, x.r3a.x);
    act[at + 8u] = vec4<f32>(x.r0a.y, x.r1a.y, x.r2a.y, x.r3a.y);
    act[at + 16u] = vec4<f32>(x.r0a.z, x.r1a.z, x.r2a.z, x.r3a.z);
    act[at + 24u] = vec4<f32>(x.r0a.w, x.r1a.w, x.r2a.w, x.r3a.w);
    act[at + 32u] = vec4<f32>(x.r0b.x, x.r1b.x, x.r2b.x, x.r3b.x);
    act[at + 40u] = vec4<f32>(x.r0b.y, x.r1b.y, x.r2b.y, x.r3b.y);
    act[at + 48u] = vec4<f32>(x.r0b.z, x.r1b.z, x.r2b.z, x.r3b.z);
    act[at + 56u] = vec4<f32>(x.r0b.w, x.r1b.w, x.r2b.w, x.r3b.w);
}

// x + A W over all 64 features k: A the tile in `act` (rows of this block), W^T at vec4
// offset `w` of the neighbour weights (row k at w + 16 k).
fn block_product(x: Block, rg: u32, cg: u32, w: u32) -> Block {
    var r0a = x.r0a;
    var r0b = x.r0b;
    var r1a = x.r1a;
    var r1b = x.r1b;
    var r2a = x.r2a;
    var r2b = x.r2b;
    var r3a = x.r3a;
    var r3b = x.r3b;
    for (var k = 0u; k < 64u; k = k + 1u) {
        let a = act[k * 8u + rg];
        let r = w + k * 16u + cg * 2u;
        let wa = nw.v[r];
        let wb = nw.v[r + 1u];
        r0a = fma(vec4<f32>(a.x), wa, r0a);
        r0b = fma(vec4<f32>(a.x), wb, r0b);
        r1a = fma(vec4<f32>(a.y), wa, r1a);
        r1b = fma(vec4<f32>(a.y), wb, r1b);
        r2a = fma(vec4<f32>(a.z), wa, r2a);
        r2b = fma(vec4<f32>(a.z), wb, r2b);
        r3a = fma(vec4<f32>(a.w), wa, r3a);
        r3b = fma(vec4<f32>(a.w), wb, r3b);
    }
    return Block(r0a, r0b, r1a, r1b, r2a, r2b, r3a, r3b);
}

// Keeps the per-anchor base of z (channel `lid`); the tables are added per row (`combo_row`).
fn combos_prepare(base: f32, lid: u32) {
    combo_base[lid / 4u][lid % 4u] = base;
}

// Columns 4 c .. 4 c + 3 of base + the categorical embeddings of flag combination f:
// base + ((e_int + e_turn) + e_tc), as tile.wgsl's `combos_prepare` adds them.
fn combo_row(f: u32, c: u32) -> vec4<f32> {
    let is_int = f / 6u;
    let turn = (f / 2u) % 3u;
    let is_tc = f % 2u;
    let e = nw.v[E_INT + is_int * 16u + c] + nw.v[E_TURN + turn * 16u + c] + nw.v[E_TC + is_tc * 16u + c];
    return combo_base[c] + e;
}

// The per-row starting value of z: base + the row's three categorical embeddings.
fn combo_block(rg: u32, cg: u32) -> Block {
    let j = rg * 4u;
    let c = cg * 2u;
    var b: Block;
    b.r0a = combo_row(in_combo[j + 0u], c);
    b.r0b = combo_row(in_combo[j + 0u], c + 1u);
    b.r1a = combo_row(in_combo[j + 1u], c);
    b.r1b = combo_row(in_combo[j + 1u], c + 1u);
    b.r2a = combo_row(in_combo[j + 2u], c);
    b.r2b = combo_row(in_combo[j + 2u], c + 1u);
    b.r3a = combo_row(in_combo[j + 3u], c);
    b.r3b = combo_row(in_combo[j + 3u], c + 1u);
    return b;
}

// Logits of this block's rows for head cg (where cg < heads): l = kq_h . n_j over the tile in
// `act`, into `per_head` ([rows][MAX_HEADS / 4]).
fn block_logits(rg: u32, cg: u32, heads: u32) {
    var l = vec4<f32>(0.0);
    if (cg < heads) {
        for (var i4 = 0u; i4 < 16u; i4 = i4 + 1u) {
            let k = folded_key[cg * 16u + i4];
            let at = i4 * 32u + rg;
            l = fma(vec4<f32>(k.x), act[at], l);
            l = fma(vec4<f32>(k.y), act[at + 8u], l);
            l = fma(vec4<f32>(k.z), act[at + 16u], l);
            l = fma(vec4<f32>(k.w), act[at + 24u], l);
        }
    }
    let w_at = rg * 8u + cg / 4u;
    let w_c = cg % 4u;
    per_head[w_at + 0u][w_c] = l.x;
    per_head[w_at + 2u][w_c] = l.y;
    per_head[w_at + 4u][w_c] = l.z;
    per_head[w_at + 6u][w_c] = l.w;
}
