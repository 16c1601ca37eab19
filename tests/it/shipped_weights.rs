//! The shipped untrained weights: they load with the configuration their names promise, and the
//! documented command reproduces them exactly.

use std::path::Path;

use smartrefine::data::synth::SynthConfig;
use smartrefine::model::{Weights, untrained_file};
use smartrefine::tensor_file::TensorFile;

fn shipped(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("weights")
        .join(name)
}

#[test]
fn shipped_untrained_weights_are_what_init_weights_makes() {
    for (preset, n) in [(SynthConfig::ARGO1, 2), (SynthConfig::AV2, 4)] {
        let path = shipped(&format!("{preset}-untrained.safetensors"));
        let loaded = Weights::load(&path).unwrap();
        let c = &loaded.config;
        assert_eq!(
            (c.future_steps, c.segments, c.iterations, c.embed_dim),
            (preset.future_steps, n, 5, 128)
        );
        let fresh = Weights::initialised(preset.model_config(), 0);
        assert_eq!(
            loaded, fresh,
            "{preset}: regenerate with `smartrefine init-weights`"
        );
        let bytes = untrained_file(&fresh, preset.name, 0).to_bytes().unwrap();
        let again = TensorFile::from_bytes(bytes, "fresh".into()).unwrap();
        let file = TensorFile::open(&path).unwrap();
        assert_eq!(file.metadata(), again.metadata());
        assert_eq!(
            file.metadata().get("trained").map(String::as_str),
            Some("false")
        );
    }
}
