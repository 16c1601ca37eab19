//! Scene batches and refinement outputs of any size, a chunk of scenes at a time: `SceneFile`
//! reads the scenes of a range (with all their agents and lane points, the rows each tensor's
//! schema entry names) from a batch file (only those bytes), checked as a whole file is; `OutputFile` reads an output's rows the same way; `OutputWriter` writes an output file in
//! its final layout chunk by chunk, atomically. A run over chunks gives exactly the tensors one
//! run over the whole file gives, whenever scenes are independent (no compute budget).

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::path::Path;

use safetensors::Dtype;

use super::batch::{SceneBatch, check_offsets};
use super::batch_file::batch_from_tensors;
use super::identity::{SCENE_IDS_KEY, SceneIdentity, ids_from_json, ids_to_json};
use super::output::RefineOutput;
use super::schema::{self, Per, SCHEMA, Sizes, TensorSpec, Values};
use crate::tensor_file::{FileError, Tensor, TensorProblem};
use crate::tensor_stream::{RowView, StreamWriter, TensorIndex};

/// The default number of scenes a streaming command holds at once.
pub const DEFAULT_CHUNK: usize = 4096;

/// A scene-batch file opened for reading by chunks of whole scenes: its header, its offsets
/// (lane points and agents per scene) and its identities are held, nothing else.
pub struct SceneFile {
    index: TensorIndex,
    sizes: Sizes,
    lane_offsets: Vec<usize>,
    /// `[S + 1]`; `0..=S` for a file of one agent per scene.
    agent_offsets: Vec<usize>,
    multi_agent: bool,
    ids: Option<Vec<SceneIdentity>>,
}

impl SceneFile {
    /// Opens `path`, checking what a chunk cannot check alone: every schema tensor's shape
    /// against the others' and that the offsets run from 0 to their counts without decreasing.
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let index = TensorIndex::open(path)?;
        let label = index.label().to_string();
        let shapes: BTreeMap<&str, Vec<usize>> = SCHEMA
            .iter()
            .filter_map(|spec| Some((spec.name, index.entry(spec.name)?.shape.clone())))
            .collect();
        let sizes = schema::bind_sizes(&shapes).map_err(|p| p.in_file(&label))?;
        let view = RowView {
            index: &index,
            label: label.clone(),
            rows: 0..sizes.scenes + 1,
            ranges: HashMap::new(),
            replaced: HashMap::new(),
            metadata: HashMap::new(),
        };
        let read_offsets = |spec: &TensorSpec| -> Result<Vec<usize>, FileError> {
            let offsets = crate::tensor_file::TensorSource::int(&view, spec.name)?;
            let offsets = offsets
                .data
                .iter()
                .map(|&o| usize::try_from(o))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|_| {
                    TensorProblem::new(spec.name, "holds a negative offset").in_file(&label)
                })?;
            let (of, strict) = match spec.values {
                Values::StrictOffsets(of) => (of, true),
                Values::Offsets(of) => (of, false),
                _ => (Per::Batch, false),
            };
            check_offsets(spec.name, &offsets, sizes.rows(of), of, strict)
                .map_err(|p| p.in_file(&label))?;
            Ok(offsets)
        };
        let mut offsets = BTreeMap::new();
        for spec in SCHEMA.iter().filter(|spec| spec.per == Per::Batch) {
            if shapes.contains_key(spec.name) {
                offsets.insert(spec.name, read_offsets(spec)?);
            }
        }
        // Both present where the schema says so (`bind_sizes` checked).
        let lane_offsets = offsets.remove(schema::LANE_OFFSETS).unwrap_or_default();
        let multi_agent = offsets.contains_key(schema::AGENT_OFFSETS);
        let agent_offsets = offsets
            .remove(schema::AGENT_OFFSETS)
            .unwrap_or_else(|| (0..=sizes.scenes).collect());
        let ids =
            match index.metadata().get(SCENE_IDS_KEY) {
                None => None,
                Some(text) => Some(ids_from_json(text, sizes.agents).map_err(|problem| {
                    FileError::Metadata {
                        path: label.clone(),
                        key: SCENE_IDS_KEY.into(),
                        problem,
                    }
                })?),
            };
        Ok(Self {
            index,
            sizes,
            lane_offsets,
            agent_offsets,
            multi_agent,
            ids,
        })
    }

    /// S, the scenes in the file.
    pub fn scenes(&self) -> usize {
        self.sizes.scenes
    }

    /// A, the agents of every scene (S for a file of one agent per scene).
    pub fn agents(&self) -> usize {
        self.sizes.agents
    }

    /// The agents of the scenes `range`.
    pub fn agent_range(&self, range: Range<usize>) -> Range<usize> {
        self.agent_offsets[range.start]..self.agent_offsets[range.end]
    }

    /// K, the proposals per agent.
    pub fn modes(&self) -> usize {
        self.sizes.modes
    }

    /// T, the future steps per proposal.
    pub fn steps(&self) -> usize {
        self.sizes.steps
    }

    /// The file name used in error messages.
    pub fn label(&self) -> &str {
        self.index.label()
    }

    /// Whether the file holds ground truth (`gt`).
    pub fn contains_gt(&self) -> bool {
        self.index.entry(schema::GT).is_some()
    }

    /// The batch's metadata (provenance), as `SceneBatch::metadata` would hold it.
    pub fn metadata(&self) -> &HashMap<String, String> {
        self.index.metadata()
    }

    /// The scenes `range` (with all their agents and lane points) as a batch, read and checked
    /// as `read_batch` reads and checks a file; errors name the file and the scenes.
    pub fn chunk(&self, range: Range<usize>) -> Result<SceneBatch, FileError> {
        let scenes = self.scenes();
        if range.start > range.end || range.end > scenes {
            return Err(FileError::Format {
                path: self.label().to_string(),
                reason: format!("scenes {range:?} asked of a batch of {scenes}"),
            });
        }
        let rebase = |offsets: &[usize]| -> (Range<usize>, Tensor<i64>) {
            let rows = offsets[range.start]..offsets[range.end];
            let data: Vec<i64> = offsets[range.start..=range.end]
                .iter()
                .map(|&o| (o - rows.start) as i64)
                .collect();
            let shape = vec![data.len()];
            (rows, Tensor { shape, data })
        };
        let (lanes, lane_offsets) = rebase(&self.lane_offsets);
        let (agents, agent_offsets) = rebase(&self.agent_offsets);
        let mut metadata = self.index.metadata().clone();
        if let Some(ids) = &self.ids {
            metadata.insert(SCENE_IDS_KEY.into(), ids_to_json(&ids[agents.clone()]));
        }
        let label = if range.start == 0 && range.end == scenes {
            self.label().to_string()
        } else {
            format!("{} (scenes {}..{})", self.label(), range.start, range.end)
        };
        let mut replaced = HashMap::from([(schema::LANE_OFFSETS.to_string(), lane_offsets)]);
        if self.multi_agent {
            replaced.insert(schema::AGENT_OFFSETS.to_string(), agent_offsets);
        }
        let view = RowView {
            index: &self.index,
            label,
            rows: range.clone(),
            ranges: SCHEMA
                .iter()
                .filter_map(|spec| match spec.per {
                    Per::Agent => Some((spec.name.to_string(), agents.clone())),
                    Per::LanePoint => Some((spec.name.to_string(), lanes.clone())),
                    Per::Batch => None,
                })
                .collect(),
            replaced,
            metadata,
        };
        batch_from_tensors(&view)
    }

    /// The scene ranges of chunks of at most `chunk` scenes, in order.
    pub fn chunks(&self, chunk: usize) -> impl Iterator<Item = Range<usize>> + use<> {
        chunk_ranges(self.scenes(), chunk)
    }
}

/// `0..scenes` cut into consecutive ranges of at most `chunk` (at least 1) scenes.
pub fn chunk_ranges(scenes: usize, chunk: usize) -> impl Iterator<Item = Range<usize>> {
    let chunk = chunk.max(1);
    (0..scenes.div_ceil(chunk)).map(move |i| i * chunk..((i + 1) * chunk).min(scenes))
}

/// A refinement output file opened for reading by chunks.
pub struct OutputFile {
    index: TensorIndex,
    rows: usize,
}

impl OutputFile {
    /// Opens the output file at `path`, reading and checking its header only.
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let index = TensorIndex::open(path)?;
        let rows = index
            .entry("iterations")
            .and_then(|e| e.shape.first().copied())
            .ok_or_else(|| TensorProblem::new("iterations", "missing").in_file(index.label()))?;
        Ok(Self { index, rows })
    }

    /// The rows the file holds (the first dimension of `iterations`): one per agent.
    pub fn agents(&self) -> usize {
        self.rows
    }

    /// The output rows (agents) `range`, checked as `RefineOutput::read` checks a file.
    pub fn chunk(&self, range: Range<usize>) -> Result<RefineOutput, FileError> {
        let view = RowView {
            index: &self.index,
            label: format!(
                "{} (rows {}..{})",
                self.index.label(),
                range.start,
                range.end
            ),
            rows: range,
            ranges: HashMap::new(),
            replaced: HashMap::new(),
            metadata: HashMap::new(),
        };
        RefineOutput::from_tensors(&view)
    }
}

/// Writes a refinement output of `scenes` scenes chunk by chunk into its final layout (the one
/// `RefineOutput::write` writes); nothing appears at the path unless `finish` succeeds.
pub struct OutputWriter {
    writer: StreamWriter,
    label: String,
    scenes: usize,
    written: usize,
    sizes: (usize, usize, usize, usize),
}

impl OutputWriter {
    /// An output for `scenes` scenes of K `modes`, T `steps`, N `segments` and I'
    /// `max_iterations`.
    pub fn create(
        path: &Path,
        scenes: usize,
        modes: usize,
        steps: usize,
        segments: usize,
        max_iterations: usize,
    ) -> Result<Self, FileError> {
        let (s, k, t, n, i) = (scenes, modes, steps, segments, max_iterations);
        let writer = StreamWriter::create(path, &output_layout(s, k, t, n, i), &HashMap::new())?;
        Ok(Self {
            writer,
            label: path.display().to_string(),
            scenes,
            written: 0,
            sizes: (k, t, n, i),
        })
    }

    /// Appends the next chunk's output.
    pub fn append(&mut self, out: &RefineOutput) -> Result<(), FileError> {
        let sizes = (out.modes, out.steps, out.segments, out.max_iterations);
        if sizes != self.sizes || self.written + out.agents() > self.scenes {
            return Err(FileError::Write {
                path: self.label.clone(),
                reason: format!(
                    "a chunk of {} scenes with (K, T, N, I') = {sizes:?} does not fit an output of {} scenes with {:?} after {} written",
                    out.agents(),
                    self.scenes,
                    self.sizes,
                    self.written
                ),
            });
        }
        let row = self.written;
        let f32s = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let i32s = |v: &[i32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        self.writer.write_rows("traj", row, &f32s(&out.traj))?;
        self.writer.write_rows("scale", row, &f32s(&out.scale))?;
        self.writer.write_rows("pi", row, &f32s(&out.pi))?;
        self.writer.write_rows("scores", row, &f32s(&out.scores))?;
        self.writer
            .write_rows("iterations", row, &i32s(&out.iterations))?;
        self.writer.write_rows("edges", row, &i32s(&out.edges))?;
        self.written += out.agents();
        Ok(())
    }

    /// Renames the file into place once every scene is written.
    pub fn finish(self) -> Result<(), FileError> {
        if self.written != self.scenes {
            return Err(FileError::Write {
                path: self.label.clone(),
                reason: format!("{} of {} scenes written", self.written, self.scenes),
            });
        }
        self.writer.finish()
    }
}

/// The output file's tensors, in file order.
fn output_layout(
    s: usize,
    k: usize,
    t: usize,
    n: usize,
    i: usize,
) -> Vec<(&'static str, Dtype, Vec<usize>)> {
    vec![
        ("traj", Dtype::F32, vec![s, k, t, 2]),
        ("scale", Dtype::F32, vec![s, k, t, 2]),
        ("pi", Dtype::F32, vec![s, k]),
        ("scores", Dtype::F32, vec![s, i + 1, k]),
        ("iterations", Dtype::I32, vec![s]),
        ("edges", Dtype::I32, vec![s, i, n, k]),
    ]
}
