//! Data sources: the vocabulary they share (`common`: time step, turns, angles, horizon
//! presets), synthetic driving scenes (`synth`, with their assembly into sets), real
//! Argoverse 2 scenarios and maps (`av2`), the lane graph both give the backbones
//! (`lane_graph`), the built-in backbones that turn an agent's history into the proposals and
//! features refinement consumes (`backbone`), and the one builder that makes any source's scenes
//! a scene batch (`batch_builder`).

pub mod av2;
pub mod backbone;
pub mod batch_builder;
pub mod common;
pub mod lane_graph;
pub mod synth;

pub use synth::set::{
    SynthSet, TrafficSet, scene_batch, synthetic_set, synthetic_set_with, traffic_batch,
    traffic_set,
};
