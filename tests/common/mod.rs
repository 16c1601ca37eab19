//! Shared test helpers: fixture paths, the official expected outputs, element-wise comparison
//! that reports the worst element and where it is, and running the `smartrefine` binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneBatch, read_batch};
use smartrefine::tensor_file::TensorFile;

/// Per-element tolerance against the official outputs: |err| <= ATOL + RTOL * |ref|.
pub const ATOL: f32 = 5e-4;
pub const RTOL: f32 = 1e-4;

pub const CASES: [&str; 3] = ["argo1", "av2", "bench32"];

/// A path inside the repository.
pub fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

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

/// A safetensors file as raw (name, dtype, shape, bytes) entries, for tests that corrupt inputs.
pub struct RawFile {
    pub tensors: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>,
    pub metadata: std::collections::HashMap<String, String>,
}

impl RawFile {
    pub fn load(path: &Path) -> Self {
        let bytes = std::fs::read(path).unwrap();
        let parsed = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let tensors = parsed
            .iter()
            .map(|(n, v)| {
                (
                    n.to_string(),
                    v.dtype(),
                    v.shape().to_vec(),
                    v.data().to_vec(),
                )
            })
            .collect();
        Self {
            tensors,
            metadata: header.metadata().clone().unwrap_or_default(),
        }
    }

    pub fn remove(&mut self, name: &str) -> &mut Self {
        self.tensors.retain(|t| t.0 != name);
        self
    }

    pub fn set(
        &mut self,
        name: &str,
        dtype: safetensors::Dtype,
        shape: Vec<usize>,
        bytes: Vec<u8>,
    ) -> &mut Self {
        self.remove(name);
        self.tensors.push((name.to_string(), dtype, shape, bytes));
        self
    }

    pub fn set_f32(&mut self, name: &str, shape: Vec<usize>, data: &[f32]) -> &mut Self {
        self.set(
            name,
            safetensors::Dtype::F32,
            shape,
            data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn get_f32(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let t = self.tensors.iter().find(|t| t.0 == name).unwrap();
        (
            t.2.clone(),
            t.3.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        )
    }

    pub fn rename(&mut self, from: &str, to: &str) -> &mut Self {
        for t in &mut self.tensors {
            if t.0 == from {
                t.0 = to.to_string();
            }
        }
        self
    }

    pub fn save(&self, path: &Path) {
        let views: Vec<(String, safetensors::tensor::TensorView)> = self
            .tensors
            .iter()
            .map(|(n, d, s, b)| {
                (
                    n.clone(),
                    safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
                )
            })
            .collect();
        let meta = (!self.metadata.is_empty()).then(|| self.metadata.clone());
        std::fs::write(path, safetensors::serialize(views, meta).unwrap()).unwrap();
    }
}

/// A fresh empty folder under the target dir for one test's files.
pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the `smartrefine` binary from the repository root: (success, stdout, stderr).
pub fn smartrefine(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_smartrefine"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `smartrefine refine --weights W --device cpu --scenes S --out O [extra...]`.
pub fn refine_on_cpu(
    weights: &str,
    scenes: &str,
    out: &str,
    extra: &[&str],
) -> (bool, String, String) {
    let mut args = vec![
        "refine",
        "--weights",
        weights,
        "--device",
        "cpu",
        "--scenes",
        scenes,
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    smartrefine(&args)
}

/// A multi-agent batch made of the one-agent scenes of `batch`: consecutive groups of `sizes`
/// agents (summing to its scene count) become one scene each, whose map is the group's lane
/// points together. Every agent keeps its own frame, proposals and embeddings.
pub fn grouped(batch: &SceneBatch, sizes: &[usize]) -> SceneBatch {
    assert_eq!(
        sizes.iter().sum::<usize>(),
        batch.scenes(),
        "sizes cover the batch"
    );
    let mut out = batch.clone();
    out.lanes = Default::default();
    out.lane_offsets = vec![0];
    let mut agent_offsets = vec![0];
    let mut first = 0;
    for &n in sizes {
        for s in first..first + n {
            out.lanes.extend_from(&batch.lanes, batch.lane_range(s));
        }
        out.lane_offsets.push(out.lanes.len());
        first += n;
        agent_offsets.push(first);
    }
    out.agent_offsets = Some(agent_offsets);
    out.validate().expect("a grouped batch is valid");
    out
}

/// The bits of every float (NaN equals NaN of the same bits): for bit-for-bit comparisons.
pub fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

/// Two whole outputs equal bit for bit: every float by its bits, iterations and neighbour counts.
pub fn assert_same(what: &str, a: &RefineOutput, b: &RefineOutput) {
    assert_eq!(bits(&a.traj), bits(&b.traj), "{what}: traj");
    assert_eq!(bits(&a.scale), bits(&b.scale), "{what}: scale");
    assert_eq!(bits(&a.pi), bits(&b.pi), "{what}: pi");
    assert_eq!(bits(&a.scores), bits(&b.scores), "{what}: scores");
    assert_eq!(a.iterations, b.iterations, "{what}: iterations");
    assert_eq!(a.edges, b.edges, "{what}: edges");
}

/// A fixed run's output against the official outputs of `case` (`<case>.expected`): floats
/// within ATOL + RTOL * |ref|, neighbour counts exact; prints the largest errors.
pub fn assert_official(what: &str, out: &RefineOutput, case: &str) {
    let expected = Expected::load(case);
    for (name, got) in [
        ("traj", &out.traj),
        ("scale", &out.scale),
        ("pi", &out.pi),
        ("scores", &out.scores),
    ] {
        let (shape, want) = expected.f32(name);
        assert_close(&format!("{what} {name}"), got, &want, &shape, ATOL, RTOL);
        eprintln!("{what} {name}: max |err| {:.3e}", max_abs_err(got, &want));
    }
    let shape = expected.file.shape("edges").expect("edges").to_vec();
    assert_exact(
        &format!("{what} edges"),
        &out.edges,
        &expected.i32("edges"),
        &shape,
    );
}

/// The batch with the agents of every scene in the order `order(n)` gives for a scene of n.
pub fn permuted(
    batch: &SceneBatch,
    order: &dyn Fn(usize) -> Vec<usize>,
) -> (SceneBatch, Vec<usize>) {
    let mut agents = Vec::new();
    for s in 0..batch.scenes() {
        let range = batch.agent_range(s);
        agents.extend(order(range.len()).into_iter().map(|i| range.start + i));
    }
    let mut out = batch.clone();
    let (k, t, d) = (batch.modes, batch.steps, batch.embed_dim);
    let pick = |data: &[f32], per: usize| -> Vec<f32> {
        agents
            .iter()
            .flat_map(|&a| data[a * per..(a + 1) * per].to_vec())
            .collect()
    };
    out.traj = pick(&batch.traj, k * t * 2);
    out.embed = pick(&batch.embed, k * d);
    out.agent_origin = agents.iter().map(|&a| batch.agent_origin[a]).collect();
    out.agent_heading = agents.iter().map(|&a| batch.agent_heading[a]).collect();
    out.prob = batch.prob.as_ref().map(|p| pick(p, k));
    out.gt = batch.gt.as_ref().map(|g| pick(g, t * 2));
    out.gt_valid = batch.gt_valid.as_ref().map(|v| {
        agents
            .iter()
            .flat_map(|&a| v[a * t..(a + 1) * t].to_vec())
            .collect()
    });
    out.history = None;
    out.ids = None;
    out.validate().expect("a permuted batch is valid");
    (out, agents)
}

/// `out` with its agent rows in the order `agents` (row j = agent agents[j]).
pub fn rows(out: &RefineOutput, agents: &[usize]) -> RefineOutput {
    let mut r = out.clone();
    let per = |v: &[f32], n: usize| -> Vec<f32> {
        agents
            .iter()
            .flat_map(|&a| v[a * n..(a + 1) * n].to_vec())
            .collect()
    };
    let (k, t, i, n) = (out.modes, out.steps, out.max_iterations, out.segments);
    r.traj = per(&out.traj, k * t * 2);
    r.scale = per(&out.scale, k * t * 2);
    r.pi = per(&out.pi, k);
    r.scores = per(&out.scores, (i + 1) * k);
    r.iterations = agents.iter().map(|&a| out.iterations[a]).collect();
    let e = i * n * k;
    r.edges = agents
        .iter()
        .flat_map(|&a| out.edges[a * e..(a + 1) * e].to_vec())
        .collect();
    r
}
