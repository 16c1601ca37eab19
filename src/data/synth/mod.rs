//! Synthetic driving scenes: procedural maps (`map`), a simulated driver (`simulated_driver`)
//! and the scene they make together (`scene`), for the two horizons the engine serves; the lane
//! graph a synthetic map gives the backbone (`map_graph`); scenes of several agents whose
//! drivers interact (`traffic` drives them, `traffic_scene` places and records them).
//!
//! Every scene is drawn from its own stream of a value-stable generator keyed by the set's seed,
//! so a set is the same on every platform, whatever the thread count, and scene `i` of a set does
//! not depend on how many scenes the set has.

mod geometry;
pub mod map;
mod map_graph;
mod scene;
pub mod set;
mod simulated_driver;
mod traffic;
mod traffic_scene;

use std::ops::Range;

use rayon::prelude::*;

pub use crate::data::common::{DT, SynthConfig, Turn, wrap_angle};
pub use map::{Map, MapKind};
pub use map_graph::from_synth_map;
pub use scene::{Behaviour, LANE_RADIUS, SynthScene, generate, scene_map};
pub use simulated_driver::{HARD_BRAKE, MAX_DRIFT};
pub use traffic::{StepLog, VEHICLE_LENGTH};
pub use traffic_scene::{AgentCount, TrafficAgent, TrafficScene, generate_traffic};

/// Scenes `0..count` of the set drawn with `seed`, generated in parallel.
pub fn generate_scenes(config: SynthConfig, count: usize, seed: u64) -> Vec<SynthScene> {
    generate_range(config, seed, 0..count)
}

/// Scenes `range` of the set drawn with `seed`, generated in parallel.
pub fn generate_range(config: SynthConfig, seed: u64, range: Range<usize>) -> Vec<SynthScene> {
    range
        .into_par_iter()
        .map(|i| generate(config, seed, i as u64))
        .collect()
}
