//! Shared test helpers: fixture paths, the official expected outputs, element-wise comparison
//! that reports the worst element and where it is.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use smartrefine::model::Weights;
use smartrefine::scene::{SceneBatch, read_batch};
use smartrefine::tensor_file::TensorFile;

/// Per-element tolerance against the official outputs: |err| <= ATOL + RTOL * |ref|.
pub const ATOL: f32 = 5e-4;
pub const RTOL: f32 = 1e-4;

pub const CASES: [&str; 3] = ["argo1", "av2", "bench32"];

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

pub fn weights(case: &str) -> Arc<Weights> {
    Arc::new(Weights::load(&fixture(&format!("{case}.weights.safetensors"))).expect("weights load"))
}

pub fn scenes(case: &str) -> SceneBatch {
    read_batch(&fixture(&format!("{case}.scenes.safetensors"))).expect("scenes load")
}

/// The official outputs of a case.
pub struct Expected {
    pub file: TensorFile,
}

impl Expected {
    pub fn load(case: &str) -> Self {
        Self {
            file: TensorFile::open(&fixture(&format!("{case}.expected.safetensors")))
                .expect("expected load"),
        }
    }

    pub fn f32(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let t = self.file.f32(name).expect(name);
        (t.shape, t.data)
    }

    pub fn i32(&self, name: &str) -> Vec<i32> {
        self.file
            .int(name)
            .expect(name)
            .data
            .into_iter()
            .map(|v| v as i32)
            .collect()
    }
}

/// Row-major multi-index of flat position `i` in `shape`.
pub fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for d in (0..shape.len()).rev() {
        idx[d] = i % shape[d].max(1);
        i /= shape[d].max(1);
    }
    idx
}

/// Panics unless every element satisfies |got - want| <= atol + rtol |want| (NaN equals NaN),
/// naming the worst element and its index.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], shape: &[usize], atol: f32, rtol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst: Option<(usize, f32)> = None;
    let mut failures = 0;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let excess = if g.is_nan() && w.is_nan() {
            0.0
        } else if g.is_nan() || w.is_nan() {
            f32::INFINITY
        } else {
            (g - w).abs() - (atol + rtol * w.abs())
        };
        if excess > 0.0 {
            failures += 1;
        }
        if worst.is_none_or(|(_, e)| excess > e) {
            worst = Some((i, excess));
        }
    }
    if failures > 0 {
        let (i, _) = worst.unwrap();
        panic!(
            "{what}: {failures} of {} elements out of tolerance; worst at {:?}: got {}, want {} (|err| {})",
            got.len(),
            unravel(i, shape),
            got[i],
            want[i],
            (got[i] - want[i]).abs()
        );
    }
}

/// The largest |got - want| (NaN pairs ignored), for reporting margins.
pub fn max_abs_err(got: &[f32], want: &[f32]) -> f32 {
    got.iter()
        .zip(want)
        .filter(|(g, w)| !(g.is_nan() && w.is_nan()))
        .map(|(g, w)| (g - w).abs())
        .fold(0.0, f32::max)
}

pub fn assert_exact(what: &str, got: &[i32], want: &[i32], shape: &[usize]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    if let Some(i) = got.iter().zip(want).position(|(g, w)| g != w) {
        let n = got.iter().zip(want).filter(|(g, w)| g != w).count();
        panic!(
            "{what}: {n} elements differ; first at {:?}: got {}, want {}",
            unravel(i, shape),
            got[i],
            want[i]
        );
    }
}
