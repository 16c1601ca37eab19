//! Hand-computed small cases of the cost model.

use super::*;
use crate::flops::Work;
use crate::scene::{RefineOutput, SceneBatch};

/// A batch of `lanes.len()` scenes with `lanes[s]` lane points each.
fn batch(modes: usize, lanes: &[usize]) -> SceneBatch {
    let mut b = SceneBatch::empty(modes, 30, 128);
    b.agent_heading = vec![0.0; lanes.len()];
    for &l in lanes {
        let last = *b.lane_offsets.last().unwrap_or(&0);
        b.lane_offsets.push(last + l);
    }
    b
}

fn output(
    modes: usize,
    segments: usize,
    max_iterations: usize,
    iterations: &[i32],
    edges: &[i32],
) -> RefineOutput {
    let mut out = RefineOutput::new(iterations.len(), modes, 30, segments, max_iterations);
    out.iterations = iterations.to_vec();
    out.edges = edges.to_vec();
    out
}

#[test]
fn counts_follow_the_active_scenes_and_the_tiles() {
    // 2 scenes (10 and 3 lane points), K = 2, N = 2, I' = 3; scene 0 ran 2 iterations, scene 1
    // one. Edges [S, I', N, K].
    #[rustfmt::skip]
    let edges = [
        70, 0, 64, 1,   130, 0, 0, 5,   0, 0, 0, 0,  // scene 0: iterations 0, 1, 2
        3, 4, 0, 0,     0, 0, 0, 0,     0, 0, 0, 0,  // scene 1
    ];
    let c = RunCounts::of(&batch(2, &[10, 3]), &output(2, 2, 3, &[2, 1], &edges)).unwrap();
    assert_eq!(c.iteration_dispatches, 2);
    assert_eq!(c.scene_iterations, 3);
    assert_eq!(c.anchor_groups, 2);
    assert_eq!(c.anchors(), 12);
    assert_eq!(c.neighbours, 277);
    // 70 -> 2, 64 -> 1, 1 -> 1, 130 -> 3, 5 -> 1, 3 -> 1, 4 -> 1.
    assert_eq!(c.tiles, 10);
    // 70: 16 + 2; 64: 16; 1: 1; 130: 32 + 1; 5: 2; 3: 1; 4: 1.
    assert_eq!(c.tile_quads, 72);
    assert_eq!(c.anchors_with_neighbours, 7);
    // Most tiles per dispatch: 2 (iteration 0, segment 0), 1, 3, 1.
    assert_eq!(c.critical_tiles, 7);
    // Iteration 0: 4 anchors x 10 + 4 x 3; iteration 1: 4 x 10.
    assert_eq!(c.lanes_scanned, 92);
    assert_eq!(c.lanes_per_dispatch, 2 * 13 + 2 * 10);
    assert_eq!(c.lane_points, 13);
    assert_eq!(c.edge_slots, 24);
    assert_eq!(c.submissions(), 4);
    let mut twice = c;
    twice.add(&c);
    assert_eq!(twice.neighbours, 554);
    assert_eq!(twice.submissions(), 8);
}

#[test]
fn a_misshapen_output_is_an_error() {
    let out = output(2, 2, 3, &[2, 1], &[0; 23]);
    assert!(RunCounts::of(&batch(2, &[10, 3]), &out).is_err());
}

/// One scene, K = 2, N = 2, one iteration; segment 0 retrieves 65 and 3 points (tiles of 64 + 1
/// and 3), segment 1 nothing; 100 lane points. H = 64, D = 128, T = 30, 8 heads.
fn small() -> (ModelConfig, RunCounts) {
    let config = ModelConfig::for_tests(30, 2);
    let counts = RunCounts::of(&batch(2, &[100]), &output(2, 2, 1, &[1], &[65, 3, 0, 0])).unwrap();
    (config, counts)
}

#[test]
fn kernel_costs_match_the_shaders_by_hand() {
    let (config, counts) = small();
    let k = kernel_costs(&config, 128, &counts);
    let start = &k[0];
    // 128*64 + 2*64*192 + 64*64 + 64 multiply-adds per (scene, mode).
    assert_eq!(start.flops, 2 * 2 * 36_928);
    // Weights 8,256 + 2 x 12,480 + 4,353 + 64 = 37,633 words; embed in, x, h, score out
    // (1,028 bytes); 4 edge slots cleared.
    assert_eq!(start.bytes_dram, 2 * (37_633 * 4 + 1_028) + 16);
    assert_eq!(start.bytes_l2, 37_633 * 4 + 2 * 1_028 + 16);

    let attend = &k[2];
    assert_eq!(attend.dispatches, 2);
    assert_eq!(attend.workgroups, 4);
    // Per anchor 3*4096 + 128 (query, folded key, origin MLP); lin_v 4096 on the 2 anchors with
    // neighbours; per tile 16,384 + 3 x 262,144 + 8 x 4,096 = 835,584; 18 row quads x 2,048.
    assert_eq!(
        attend.flops,
        2 * (4 * 12_416 + 2 * 4_096 + 3 * 835_584 + 18 * 2_048)
    );
    // The model: 25,088 per neighbour and the query per anchor.
    assert_eq!(attend.model_flops, 2 * (68 * 25_088 + 4 * 4_096));
    // Words per anchor 12,992 + 448 tables, lin_v 4,160 twice, 13,248 per tile; 580 bytes of
    // records and state per anchor; 4 x 100 points scanned and 68 re-read, 24 bytes each.
    assert_eq!(
        attend.bytes_dram,
        (4 * 13_440 + 2 * 4_160 + 3 * 13_248) * 4 + 4 * 580 + 468 * 24
    );
    // Each dispatch reads its 30,848 words once and the scene's 100 points once.
    assert_eq!(attend.bytes_l2, 2 * 30_848 * 4 + 4 * 580 + 200 * 24);
    // Slowest workgroups: the prologue and lin_v in both dispatches, 2 full tiles in one.
    assert_eq!(
        attend.critical_flops,
        2 * (2 * 16_512 + 2 * (835_584 + 16 * 2_048))
    );

    let update = &k[3];
    // 4 x 4096 + 2 x 16,384 + 2 x (4096 + 64 x 30) per anchor.
    assert_eq!(
        update.flops,
        4 * 2 * (16_384 + 32_768 + 2 * (4_096 + 1_920))
    );
    let head = &k[4];
    assert_eq!(head.flops, 2 * 2 * (4_160 + 24_576 + 4_160));
    assert_eq!(k[1].bytes_dram, 2 * (4 + 32 + 240 + 2 * 32));
}

/// `small` in the 32-row tiles of WebGPU's default limits: 65 neighbours are tiles of 32 + 32 +
/// 1, 3 one tile; the tables are read per tile.
#[test]
fn small_tiles_cost_what_their_shader_reads_and_runs() {
    let config = ModelConfig::for_tests(30, 2);
    let out = output(2, 2, 1, &[1], &[65, 3, 0, 0]);
    let counts = RunCounts::with_tiles(&batch(2, &[100]), &out, 32).unwrap();
    assert_eq!(
        (counts.tiles, counts.tile_quads, counts.critical_tiles),
        (4, 18, 3)
    );
    let attend = &kernel_costs(&config, 128, &counts)[2];
    // Per tile 8,192 + 3 x 131,072 + 8 x 2,048 = 417,792 multiply-adds.
    assert_eq!(
        attend.flops,
        2 * (4 * 12_416 + 2 * 4_096 + 4 * 417_792 + 18 * 2_048)
    );
    assert_eq!(attend.model_flops, 2 * (68 * 25_088 + 4 * 4_096));
    // Words per anchor 12,992, lin_v 4,160 twice, 13,248 + 448 per tile.
    assert_eq!(
        attend.bytes_dram,
        (4 * 12_992 + 2 * 4_160 + 4 * 13_696) * 4 + 4 * 580 + 468 * 24
    );
    assert_eq!(attend.bytes_l2, 2 * 30_848 * 4 + 4 * 580 + 200 * 24);
    assert_eq!(
        attend.critical_flops,
        2 * (2 * 16_512 + 3 * (417_792 + 8 * 2_048))
    );
    assert!(RunCounts::with_tiles(&batch(2, &[100]), &out, 30).is_err());
}

#[test]
fn the_model_flops_of_the_kernels_are_the_runs_flops() {
    let (config, counts) = small();
    let work = Work {
        scenes: 1,
        neighbours: 68,
        mode_iterations: 2,
        anchors: 4,
    };
    let model = CostModel::new(&config, 128, counts, H100_SXM);
    assert_eq!(model.model_flops(), work.flops(&config, 2));
}

#[test]
fn a_small_batch_waits_on_its_slowest_workgroup() {
    let (config, counts) = small();
    let model = CostModel::new(&config, 128, counts, H100_SXM);
    let (attend, p) = &model.kernels[2];
    assert_eq!(attend.kernel, "attend");
    // 3,539,456 FLOPs at 67e12 / 264 FLOP/s per workgroup, then 2 launches of 3 us.
    let workgroup = 3_539_456.0 * 264.0 / 67e12;
    assert!((p.workgroup - workgroup).abs() < 1e-12);
    assert!((p.best - (workgroup + 6e-6)).abs() < 1e-12);
    assert_eq!(p.bound, Bound::Workgroup);
    assert!(p.compute < 1e-7 && p.memory_l2 < 1e-7);
}

#[test]
fn cards_by_key_or_nvidia_smi_name() {
    assert_eq!(Card::named("h100-pcie").unwrap(), H100_PCIE);
    assert_eq!(Card::named("NVIDIA H100 PCIe").unwrap(), H100_PCIE);
    assert_eq!(Card::named("NVIDIA H100 80GB HBM3").unwrap(), H100_SXM);
    assert!(Card::named("a100").is_err());
}
