//! What a refinement run returns for a batch, and its file layout (`smartrefine refine --out`).

use std::path::Path;

use super::SceneBatch;
use crate::tensor_file::{FileError, TensorFile, TensorProblem, TensorSource, TensorWriter};

/// Refined trajectories and the record of the adaptive decisions, for S scenes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RefineOutput {
    /// K, modes per agent.
    pub modes: usize,
    /// T, future steps per mode.
    pub steps: usize,
    /// N, refinement segments (anchors) per mode.
    pub segments: usize,
    /// I': the iteration budget of the run (the `--max-iterations` it ran with).
    pub max_iterations: usize,
    /// `[S, K, T, 2]` agent frame.
    pub traj: Vec<f32>,
    /// `[S, K, T, 2]` Laplace scale of the returned iteration; NaN where no iteration ran.
    pub scale: Vec<f32>,
    /// `[S, K]` mode logits.
    pub pi: Vec<f32>,
    /// `[S, I'+1, K]` quality score per mode, index 0 from the backbone; NaN where not run.
    pub scores: Vec<f32>,
    /// `[S]` iterations each scene ran.
    pub iterations: Vec<i32>,
    /// `[S, I', N, K]` lane points retrieved per anchor; 0 where not run.
    pub edges: Vec<i32>,
}

impl RefineOutput {
    /// An output for `scenes` scenes with every tensor at its "not run" value.
    pub fn new(
        scenes: usize,
        modes: usize,
        steps: usize,
        segments: usize,
        max_iterations: usize,
    ) -> Self {
        Self {
            modes,
            steps,
            segments,
            max_iterations,
            traj: vec![0.0; scenes * modes * steps * 2],
            scale: vec![f32::NAN; scenes * modes * steps * 2],
            pi: vec![0.0; scenes * modes],
            scores: vec![f32::NAN; scenes * (max_iterations + 1) * modes],
            iterations: vec![0; scenes],
            edges: vec![0; scenes * max_iterations * segments * modes],
        }
    }

    /// A, the agents refined (the rows of every tensor; one per scene in a one-agent batch).
    pub fn agents(&self) -> usize {
        self.iterations.len()
    }

    /// Appends another output of the same sizes (chunked runs).
    pub fn append(&mut self, other: RefineOutput) {
        self.traj.extend(other.traj);
        self.scale.extend(other.scale);
        self.pi.extend(other.pi);
        self.scores.extend(other.scores);
        self.iterations.extend(other.iterations);
        self.edges.extend(other.edges);
    }

    /// Checks that this output can be of `batch`: the same S, K and T; the error says both.
    pub fn check_batch(&self, batch: &SceneBatch) -> Result<(), String> {
        if self.agents() != batch.agents() || self.modes != batch.modes || self.steps != batch.steps
        {
            return Err(format!(
                "holds A = {} agents, K = {}, T = {}, but the scene batch has A = {}, K = {}, T = {}",
                self.agents(),
                self.modes,
                self.steps,
                batch.agents(),
                batch.modes,
                batch.steps
            ));
        }
        Ok(())
    }

    /// Total lane points retrieved over every anchor of every iteration run.
    pub fn total_edges(&self) -> u64 {
        self.edges.iter().map(|&e| e as u64).sum()
    }

    /// The output's tensors (`traj`, `scale`, `pi`, `scores`, `iterations`, `edges`), ready to
    /// write.
    pub fn to_writer(&self) -> TensorWriter {
        let (s, k, t, n, i) = (
            self.agents(),
            self.modes,
            self.steps,
            self.segments,
            self.max_iterations,
        );
        let mut w = TensorWriter::new();
        w.f32("traj", &[s, k, t, 2], &self.traj)
            .f32("scale", &[s, k, t, 2], &self.scale)
            .f32("pi", &[s, k], &self.pi)
            .f32("scores", &[s, i + 1, k], &self.scores)
            .i32("iterations", &[s], &self.iterations)
            .i32("edges", &[s, i, n, k], &self.edges);
        w
    }

    /// Writes the output atomically, in the layout `OutputWriter` streams.
    pub fn write(&self, path: &Path) -> Result<(), FileError> {
        let mut writer = super::OutputWriter::create(
            path,
            self.agents(),
            self.modes,
            self.steps,
            self.segments,
            self.max_iterations,
        )?;
        writer.append(self)?;
        writer.finish()
    }

    /// Reads an output file written by `write`.
    pub fn read(path: &Path) -> Result<Self, FileError> {
        Self::from_tensors(&TensorFile::open(path)?)
    }

    /// An output from named tensors in the layout `write` writes (a file, or an embedder's
    /// arrays), checking every shape against the others.
    pub fn from_tensors(file: &dyn TensorSource) -> Result<Self, FileError> {
        let err = |tensor: &str, problem: String| {
            TensorProblem::new(tensor, problem).in_file(file.label())
        };
        let traj = file.f32("traj")?;
        let [s, k, t] = match traj.shape.as_slice() {
            &[s, k, t, 2] => [s, k, t],
            other => {
                return Err(err(
                    "traj",
                    format!("shape {other:?}, expected [S, K, T, 2]"),
                ));
            }
        };
        let scores = file.f32("scores")?;
        let i = match scores.shape.as_slice() {
            &[ss, i1, sk] if ss == s && sk == k && i1 >= 1 => i1 - 1,
            other => {
                return Err(err(
                    "scores",
                    format!("shape {other:?}, expected [{s}, I'+1, {k}]"),
                ));
            }
        };
        let edges = file.int("edges")?;
        let n = match edges.shape.as_slice() {
            &[es, ei, n, ek] if es == s && ei == i && ek == k => n,
            other => {
                return Err(err(
                    "edges",
                    format!("shape {other:?}, expected [{s}, {i}, N, {k}]"),
                ));
            }
        };
        let check = |name: &str, shape: Vec<usize>, want: &[usize]| {
            if shape == want {
                Ok(())
            } else {
                Err(err(name, format!("shape {shape:?}, expected {want:?}")))
            }
        };
        let scale = file.f32("scale")?;
        check("scale", scale.shape, &[s, k, t, 2])?;
        let pi = file.f32("pi")?;
        check("pi", pi.shape, &[s, k])?;
        let iterations = file.int("iterations")?;
        check("iterations", iterations.shape, &[s])?;
        if let Some(bad) = traj.data.iter().position(|v| !v.is_finite()) {
            return Err(err("traj", format!("element {bad} is {}", traj.data[bad])));
        }
        Ok(Self {
            modes: k,
            steps: t,
            segments: n,
            max_iterations: i,
            traj: traj.data,
            scale: scale.data,
            pi: pi.data,
            scores: scores.data,
            iterations: iterations.data.iter().map(|&v| v as i32).collect(),
            edges: edges.data.iter().map(|&v| v as i32).collect(),
        })
    }
}
