//! Weight files: configuration inferred from shapes, official checkpoint prefixes, and errors
//! that name the tensor and both shapes.

use crate::common::*;
use smartrefine::model::Weights;

#[test]
fn configurations_are_inferred_from_shapes() {
    let a = weights("argo1");
    let c = &a.config;
    assert_eq!(
        (
            c.embed_dim,
            c.segments,
            c.future_steps,
            c.iterations,
            c.num_heads
        ),
        (128, 2, 30, 5, 8)
    );
    assert_eq!((c.r_lo, c.r_hi, c.radius_decay), (2.0, 10.0, 0.8));
    assert_eq!(a.parameter_count(), 216_318);
    let v = weights("av2");
    assert_eq!((v.config.segments, v.config.future_steps), (4, 60));
}

#[test]
fn prefixed_checkpoint_names_load_to_the_same_model() {
    let dir = scratch("prefixed_weights");
    let mut raw = RawFile::load(&fixture("argo1.weights.safetensors"));
    for t in &mut raw.tensors {
        t.0 = format!("target_encoder.{}", t.0);
    }
    let path = dir.join("ckpt.safetensors");
    raw.save(&path);
    assert_eq!(Weights::load(&path).unwrap(), *weights("argo1"));
}

#[test]
fn saving_and_loading_round_trips() {
    let dir = scratch("weights_round_trip");
    let path = dir.join("w.safetensors");
    let w = weights("av2");
    w.to_writer().write_atomic(&path).unwrap();
    assert_eq!(Weights::load(&path).unwrap(), *w);
}

fn load_error(edit: impl FnOnce(&mut RawFile), name: &str) -> String {
    let dir = scratch(name);
    let mut raw = RawFile::load(&fixture("argo1.weights.safetensors"));
    edit(&mut raw);
    let path = dir.join("w.safetensors");
    raw.save(&path);
    Weights::load(&path).unwrap_err().to_string()
}

#[test]
fn a_missing_tensor_is_named_with_its_shape() {
    let e = load_error(
        |r| {
            r.remove("target_al_encoder.0.norm2.bias");
        },
        "missing_weight",
    );
    assert!(
        e.contains("target_al_encoder.0.norm2.bias") && e.contains("missing") && e.contains("[64]"),
        "{e}"
    );
}

#[test]
fn an_unexpected_tensor_is_named() {
    let e = load_error(
        |r| {
            r.set_f32("decoder.extra", vec![2], &[0.0, 1.0]);
        },
        "unexpected_weight",
    );
    assert!(
        e.contains("decoder.extra") && e.contains("unexpected") && e.contains("[2]"),
        "{e}"
    );
}

#[test]
fn a_misshaped_tensor_is_named_with_both_shapes() {
    let e = load_error(
        |r| {
            let (_, d) = r.get_f32("refine_score_decoder.0.weight_hh_l0");
            r.set_f32("refine_score_decoder.0.weight_hh_l0", vec![64, 192], &d);
        },
        "misshaped_weight",
    );
    assert!(
        e.contains("refine_score_decoder.0.weight_hh_l0")
            && e.contains("[64, 192]")
            && e.contains("[192, 64]"),
        "{e}"
    );
}

#[test]
fn bad_metadata_is_named() {
    let e = load_error(
        |r| {
            r.metadata.insert("r_hi".into(), "ten".into());
        },
        "bad_metadata",
    );
    assert!(e.contains("r_hi") && e.contains("ten"), "{e}");
}
