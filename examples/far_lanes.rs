//! A scene batch whose maps are grown far away: `cargo run --release --example far_lanes -- IN
//! OUT POINTS` copies IN and gives every scene at least POINTS lane points by appending copies of
//! its own lanes, 2 km apart on a grid from 10 km east of its map (lane by lane, as a map stores them).
//! No anchor comes near them, so the refined outputs are those of IN, bit for bit, and the time
//! a path spends beyond IN's is what its retrieval pays for lane points it does not retrieve
//! (docs/gpu.md, "Retrieval index").

use std::path::PathBuf;

use smartrefine::scene::{LanePoints, read_batch, write_batch};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [input, output, points] = args.as_slice() else {
        return Err("usage: far_lanes IN OUT POINTS".into());
    };
    let points: usize = points.parse()?;
    let batch = read_batch(&PathBuf::from(input))?;
    let mut grown = batch.clone();
    let mut lanes = LanePoints::default();
    let mut offsets = vec![0];
    for s in 0..batch.scenes() {
        let range = batch.lane_range(s);
        lanes.extend_from(&batch.lanes, range.clone());
        let own = range.len();
        let mut copy = 1;
        while own > 0 && lanes.len() - offsets[s] < points {
            // Copies 2 km apart on a grid from 10 km east of the map on.
            let shift = [
                10_000.0 + 2_000.0 * (copy % 16) as f32,
                2_000.0 * (copy / 16) as f32,
            ];
            let at = lanes.len();
            let take = own.min(points - (at - offsets[s]));
            lanes.extend_from(&batch.lanes, range.start..range.start + take);
            for p in &mut lanes.positions[at..] {
                p[0] += shift[0];
                p[1] += shift[1];
            }
            copy += 1;
        }
        offsets.push(lanes.len());
    }
    grown.lanes = lanes;
    grown.lane_offsets = offsets;
    write_batch(&grown, &PathBuf::from(output))?;
    println!(
        "{} scenes, {} agents, {} lane points ({} per scene on average)",
        grown.scenes(),
        grown.agents(),
        grown.lanes.len(),
        grown.lanes.len() / grown.scenes().max(1)
    );
    Ok(())
}
