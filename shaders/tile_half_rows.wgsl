// Row sums of tile_half.wgsl's register blocks across the 8 invocations of a row group, for any
// adapter: through workgroup memory, two barriers (tile_rows.wgsl for 4-row blocks).

var<workgroup> row_partial: array<vec4<f32>, 64>;  // [32 rows][8 column groups]

// Sums `p` over the 8 invocations sharing row group `rg` (call from uniform control flow).
// Row j's 8 partial sums sit in row_partial[2 j] and [2 j + 1], read back as two vec4.
fn rows_across_group(p: Rows, rg: u32, cg: u32) -> Rows {
    let at = rg * 8u + cg / 4u;
    let c = cg % 4u;
    row_partial[at + 0u][c] = p.lo.x;
    row_partial[at + 2u][c] = p.lo.y;
    row_partial[at + 4u][c] = p.lo.z;
    row_partial[at + 6u][c] = p.lo.w;
    workgroupBarrier();
    let one = vec4<f32>(1.0);
    let b = rg * 8u;
    let lo = vec4<f32>(
        dot(row_partial[b + 0u] + row_partial[b + 1u], one),
        dot(row_partial[b + 2u] + row_partial[b + 3u], one),
        dot(row_partial[b + 4u] + row_partial[b + 5u], one),
        dot(row_partial[b + 6u] + row_partial[b + 7u], one),
    );
    workgroupBarrier();
    return Rows(lo);
}
