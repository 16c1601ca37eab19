//! The units of GPU work a run dispatched, counted from its real outputs: the iterations each
//! scene ran, the neighbours each anchor retrieved (`RefineOutput::edges`) and the lane points
//! each scene holds. Everything is summed over the run's batches, so one `RunCounts` covers a
//! whole `bench` pass; each batch is assumed to run as one chunk (one `start`, one submission
//! per iteration), which holds whenever it fits the adapter's limits.

use crate::error::{Error, Result};
use crate::scene::{RefineOutput, SceneBatch};

/// Rows of a neighbour tile in `attend.wgsl` (one per invocation) where the adapter offers the
/// workgroup memory (29 KiB; every hardware GPU of the cost model's cards).
pub const TILE_ROWS: u64 = 64;
/// Rows of its tiles within WebGPU's default 16 KiB of workgroup memory (`tile_half.wgsl`).
pub const SMALL_TILE_ROWS: u64 = 32;
/// Invocations per workgroup of `anchors.wgsl` (`ELEMENTS`).
pub const ANCHOR_GROUP: u64 = 64;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RunCounts {
    pub batches: u64,
    pub scenes: u64,
    /// K (every batch of a run has the same).
    pub modes: u64,
    /// N.
    pub segments: u64,
    /// Iterations with at least one active scene, summed over batches: each is one submission
    /// of the iteration's ops (anchors, attend and update per block, head).
    pub iteration_dispatches: u64,
    /// (active scene, iteration) pairs: sum over iterations of the active count A.
    pub scene_iterations: u64,
    /// Workgroups of `anchors.wgsl`: sum over iterations of ceil(A K / 64).
    pub anchor_groups: u64,
    /// Neighbours retrieved, summed over every anchor (the model's edge count).
    pub neighbours: u64,
    /// Neighbours per tile of the attention kernel (`TILE_ROWS` or `SMALL_TILE_ROWS`).
    pub tile_rows: u64,
    /// Tiles of up to `tile_rows` neighbours the attention kernel encoded: sum of
    /// ceil(e / tile_rows).
    pub tiles: u64,
    /// Row quads of those tiles (the weighted sums run over ceil(rows / 4) quads).
    pub tile_quads: u64,
    /// Anchors that retrieved at least one neighbour (they apply `lin_v`).
    pub anchors_with_neighbours: u64,
    /// Sum over attention dispatches of the most tiles one anchor of the dispatch encoded (the
    /// dispatch's slowest workgroup).
    pub critical_tiles: u64,
    /// Lane points tested by the retrieval, at most: every point of the anchor's scene. The
    /// kernels walk a box hierarchy (`geometry::LaneBoxes`) and test only the points of chunks
    /// whose box may hold a hit, which depends on where the anchors are, and the counts do not
    /// hold the anchors: this is the linear scan's count, an upper bound (the box records the walk
    /// reads, at most 1/31 of the points, are left out).
    pub lanes_scanned: u64,
    /// Sum over attention dispatches of the lane points of the active scenes (each scene's
    /// points once per dispatch, however many of its anchors scan them; an upper bound, as
    /// `lanes_scanned`).
    pub lanes_per_dispatch: u64,
    /// Lane points uploaded.
    pub lane_points: u64,
    /// Slots of the `edges` output (S x I' x N x K), cleared at the start and read back.
    pub edge_slots: u64,
}

impl RunCounts {
    /// The counts of one refined batch, tiles of `TILE_ROWS`.
    pub fn of(batch: &SceneBatch, out: &RefineOutput) -> Result<Self> {
        Self::with_tiles(batch, out, TILE_ROWS)
    }

    /// The counts of one refined batch with tiles of `tile_rows` (at least 4, a multiple of 4).
    pub fn with_tiles(batch: &SceneBatch, out: &RefineOutput, tile_rows: u64) -> Result<Self> {
        if tile_rows < 4 || !tile_rows.is_multiple_of(4) {
            return Err(Error::Input(format!(
                "cost model: tiles of {tile_rows} rows; the kernel's are a multiple of 4"
            )));
        }
        // Rows are agents; lane points are per scene, held once for all of its agents.
        let s = out.agents();
        let (k, n, i_max) = (out.modes, out.segments, out.max_iterations);
        let scenes = batch.scenes();
        if batch.agents() != s
            || batch.lane_offsets.len() != scenes + 1
            || out.iterations.len() != s
            || out.edges.len() != s * i_max * n * k
        {
            return Err(Error::Input(
                "cost model: the output is not shaped like the batch it was refined from".into(),
            ));
        }
        let ran: Vec<usize> = out
            .iterations
            .iter()
            .map(|&i| (i.max(0) as usize).min(i_max))
            .collect();
        let lanes = |agent: usize| {
            let scene = batch.scene_of(agent).min(scenes.saturating_sub(1));
            batch.lane_offsets[scene + 1].saturating_sub(batch.lane_offsets[scene]) as u64
        };
        let mut c = Self {
            batches: 1,
            scenes: s as u64,
            modes: k as u64,
            segments: n as u64,
            lane_points: batch.lane_offsets[scenes].saturating_sub(batch.lane_offsets[0]) as u64,
            edge_slots: out.edges.len() as u64,
            tile_rows,
            ..Self::default()
        };
        let iterations = ran.iter().copied().max().unwrap_or(0);
        for i in 0..iterations {
            let active: Vec<usize> = (0..s).filter(|&scene| ran[scene] > i).collect();
            let a = active.len() as u64;
            c.iteration_dispatches += 1;
            c.scene_iterations += a;
            c.anchor_groups += (a * k as u64).div_ceil(ANCHOR_GROUP);
            for segment in 0..n {
                let mut most = 0;
                // A scene's points once per dispatch, however many of its agents are active
                // (they are in ascending order, a scene's together).
                let mut last_scene = None;
                for &scene in &active {
                    if last_scene != Some(batch.scene_of(scene)) {
                        last_scene = Some(batch.scene_of(scene));
                        c.lanes_per_dispatch += lanes(scene);
                    }
                    for mode in 0..k {
                        let e =
                            out.edges[((scene * i_max + i) * n + segment) * k + mode].max(0) as u64;
                        let tiles = e.div_ceil(tile_rows);
                        c.neighbours += e;
                        c.tiles += tiles;
                        if tiles > 0 {
                            let last = e - (tiles - 1) * tile_rows;
                            c.tile_quads += (tiles - 1) * (tile_rows / 4) + last.div_ceil(4);
                            c.anchors_with_neighbours += 1;
                        }
                        c.lanes_scanned += lanes(scene);
                        most = most.max(tiles);
                    }
                }
                c.critical_tiles += most;
            }
        }
        Ok(c)
    }

    /// Adds another batch's counts (same K and N).
    pub fn add(&mut self, other: &Self) {
        self.batches += other.batches;
        self.scenes += other.scenes;
        self.modes = self.modes.max(other.modes);
        self.segments = self.segments.max(other.segments);
        self.iteration_dispatches += other.iteration_dispatches;
        self.scene_iterations += other.scene_iterations;
        self.anchor_groups += other.anchor_groups;
        self.neighbours += other.neighbours;
        self.tile_rows = self.tile_rows.max(other.tile_rows);
        self.tiles += other.tiles;
        self.tile_quads += other.tile_quads;
        self.anchors_with_neighbours += other.anchors_with_neighbours;
        self.critical_tiles += other.critical_tiles;
        self.lanes_scanned += other.lanes_scanned;
        self.lanes_per_dispatch += other.lanes_per_dispatch;
        self.lane_points += other.lane_points;
        self.edge_slots += other.edge_slots;
    }

    /// (active scene, mode, segment) anchors: the workgroups of `attend` and `update`.
    pub fn anchors(&self) -> u64 {
        self.scene_iterations * self.modes * self.segments
    }

    /// Queue submissions: `start`, one per iteration, `finish`.
    pub fn submissions(&self) -> u64 {
        2 * self.batches + self.iteration_dispatches
    }
}
