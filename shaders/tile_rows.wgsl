// Row sums of register blocks (tile.wgsl) across the 8 invocations of a row group, for any
// adapter: through workgroup memory, two barriers.

var<workgroup> row_partial: array<vec4<f32>, 128>;  // [64 rows][8 column groups]

// Sums `p` over the 8 invocations sharing row group `rg` (call from uniform control flow).
// Row j's 8 partial sums sit in row_partial[2 j] and [2 j + 1], read back as two vec4.
fn rows_across_group(p: Rows, rg: u32, cg: u32) -> Rows {
    let at = rg * 16u + cg / 4u;
    let c = cg % 4u;
    row_partial[at + 0u][c] = p.lo.x;
    row_partial[at + 2u][c] = p.lo.y;
    row_partial[at + 4u][c] = p.lo.z;
    row_partial[at + 6u][c] = p.lo.w;
    row_partial[at + 8u][c] = p.hi.x;
    row_partial[at + 10u][c] = p.hi.y;
    row_partial[at + 12u][c] = p.hi.z;
    row_partial[at + 14u][c] = p.hi.w;
    workgroupBarrier();
    let one = vec4<f32>(1.0);
    let b = rg * 16u;
    let lo = vec4<f32>(
        dot(row_partial[b + 0u] + row_partial[b + 1u], one),
        dot(row_partial[b + 2u] + row_partial[b + 3u], one),
        dot(row_partial[b + 4u] + row_partial[b + 5u], one),
        dot(row_partial[b + 6u] + row_partial[b + 7u], one),
    );
    let hi = vec4<f32>(
        dot(row_partial[b + 8u] + row_partial[b + 9u], one),
        dot(row_partial[b + 10u] + row_partial[b + 11u], one),
        dot(row_partial[b + 12u] + row_partial[b + 13u], one),
        dot(row_partial[b + 14u] + row_partial[b + 15u], one),
    );
    workgroupBarrier();
    return Rows(lo, hi);
}
