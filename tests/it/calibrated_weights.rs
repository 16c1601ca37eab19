//! The shipped `-lanes` weights carry a calibrated quality-score head (issue 20) on the refiner of
//! the previous files (`-lanes-v1`): every tensor but `refine_score_decoder.*` is the same, so on
//! the official fixtures the two files give bit-identical trajectories, scales and logits after
//! every fixed number of iterations, and different scores. The same for the joint files
//! (`-joint` against `-joint-v1`, issue 23) on interacting synthetic multi-agent scenes.

use crate::common;

use std::path::{Path, PathBuf};

use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::set::traffic_set;
use smartrefine::data::synth::{AgentCount, SynthConfig};
use smartrefine::engine::{Device, Engine};
use smartrefine::model::Weights;
use smartrefine::scene::SceneBatch;
use smartrefine::schedule::Policy;
use smartrefine::tensor_file::TensorFile;

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("weights")
        .join(name)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn same_refiner_new_head(config: &str) {
    let scenes = common::scenes(if config == "argo1" { "argo1" } else { "av2" });
    same_tensors_but_the_head(
        config,
        &shipped(&format!("{config}-lanes.safetensors")),
        &shipped(&format!("{config}-lanes-v1.safetensors")),
        &scenes,
    );
}

/// `new` holds `old`'s tensors bit for bit except `refine_score_decoder.*`, which changed; after
/// 1..5 fixed iterations on `scenes` the two give the same trajectories, scales, logits and
/// neighbour counts, and different scores.
fn same_tensors_but_the_head(config: &str, new: &Path, old: &Path, scenes: &SceneBatch) {
    let (a, b) = (
        TensorFile::open(new).unwrap(),
        TensorFile::open(old).unwrap(),
    );
    let meta = a.metadata();
    assert!(
        meta.contains_key("score_head"),
        "{config}: provenance of the head"
    );
    let mut names: Vec<String> = a.names().map(String::from).collect();
    names.sort();
    let mut old_names: Vec<String> = b.names().map(String::from).collect();
    old_names.sort();
    assert_eq!(names, old_names, "{config}: the same tensors");
    let mut head_changed = false;
    for name in &names {
        let (x, y) = (a.f32(name).unwrap(), b.f32(name).unwrap());
        assert_eq!(x.shape, y.shape, "{config}: {name}");
        if name.starts_with("refine_score_decoder.") {
            head_changed |= bits(&x.data) != bits(&y.data);
        } else {
            assert_eq!(
                bits(&x.data),
                bits(&y.data),
                "{config}: {name} must be the previous file's"
            );
        }
    }
    assert!(head_changed, "{config}: the score head was retrained");
    assert_eq!(
        meta.get("model"),
        b.metadata().get("model"),
        "{config}: the same model family"
    );

    let mut engines =
        [new, old].map(|p| Engine::new(Weights::load(p).unwrap(), Device::Cpu).unwrap());
    for n in 1..=5 {
        let [x, y] = [0, 1].map(|e| engines[e].refine(scenes, &Policy::fixed(n)).unwrap());
        assert_eq!(bits(&x.traj), bits(&y.traj), "{config} fixed {n}: traj");
        assert_eq!(bits(&x.scale), bits(&y.scale), "{config} fixed {n}: scale");
        assert_eq!(bits(&x.pi), bits(&y.pi), "{config} fixed {n}: pi");
        assert_eq!(x.edges, y.edges, "{config} fixed {n}: edges");
        assert_ne!(
            bits(&x.scores),
            bits(&y.scores),
            "{config} fixed {n}: scores"
        );
    }
}

#[test]
fn argo1_calibration_changes_only_the_scores() {
    same_refiner_new_head("argo1");
}

#[test]
fn av2_calibration_changes_only_the_scores() {
    same_refiner_new_head("av2");
}

/// The joint files: four interacting synthetic scenes of 2-6 agents, lanes backbone (the one
/// the joint weights were trained behind).
fn joint_calibration_changes_only_the_scores(config: &str, synth: SynthConfig) {
    let scenes = traffic_set(
        synth,
        4,
        2323,
        AgentCount { min: 2, max: 6 },
        Backbone::Lanes,
        &mut |_| {},
    )
    .batch;
    assert!(scenes.agents() > scenes.scenes(), "multi-agent scenes");
    let new = shipped(&format!("{config}-joint.safetensors"));
    let old = shipped(&format!("{config}-joint-v1.safetensors"));
    assert!(Weights::load(&new).unwrap().is_joint());
    same_tensors_but_the_head(config, &new, &old, &scenes);
}

#[test]
fn argo1_joint_calibration_changes_only_the_scores() {
    joint_calibration_changes_only_the_scores("argo1", SynthConfig::ARGO1);
}

#[test]
fn av2_joint_calibration_changes_only_the_scores() {
    joint_calibration_changes_only_the_scores("av2", SynthConfig::AV2);
}
