// Row sums of tile_half.wgsl's register blocks across the 8 invocations of a row group, on
// adapters whose subgroups are exactly those 8 invocations (as tile_rows_subgroup.wgsl).

fn rows_across_group(p: Rows, rg: u32, cg: u32) -> Rows {
    return Rows(subgroupAdd(p.lo));
}
