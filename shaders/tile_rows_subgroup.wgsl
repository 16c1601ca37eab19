// Row sums of register blocks (tile.wgsl) across the 8 invocations of a row group, on adapters
// whose subgroups are exactly those 8 invocations (8 wide, invocations 8 rg .. 8 rg + 7): one
// subgroup sum per component, every invocation of the group getting the same total; no
// workgroup memory, no barrier.

fn rows_across_group(p: Rows, rg: u32, cg: u32) -> Rows {
    return Rows(subgroupAdd(p.lo), subgroupAdd(p.hi));
}
