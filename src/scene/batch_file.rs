//! Reading a scene batch from safetensors or any other `TensorSource` and writing one back, both
//! through the schema (`schema.rs`): its table says which tensors exist, their dtypes and shapes;
//! `SceneBatch::validate` then checks the values.

use std::collections::BTreeMap;
use std::path::Path;

use super::batch::{Column, LanePoints, SceneBatch};
use super::identity::{SCENE_IDS_KEY, ids_from_json, ids_to_json};
use super::schema::{self, Dtype, SCHEMA};
use crate::tensor_file::{FileError, TensorFile, TensorProblem, TensorSource, TensorWriter};

/// Reads and validates the scene batch at `path`.
pub fn read_batch(path: &Path) -> Result<SceneBatch, FileError> {
    let file = TensorFile::open(path)?;
    batch_from_file(&file)
}

/// Builds and validates a batch from a parsed file.
pub fn batch_from_file(file: &TensorFile) -> Result<SceneBatch, FileError> {
    batch_from_tensors(file)
}

/// Builds and validates a batch from named tensors (a file, or an embedder's arrays): the
/// schema's names, dtypes and shapes, every error naming the source and the tensor. Tensors the
/// schema does not name are ignored.
pub fn batch_from_tensors(file: &dyn TensorSource) -> Result<SceneBatch, FileError> {
    let label = file.label().to_string();
    let err = |p: TensorProblem| p.in_file(&label);

    let shapes: BTreeMap<&str, Vec<usize>> = SCHEMA
        .iter()
        .filter_map(|spec| Some((spec.name, file.shape(spec.name)?)))
        .collect();
    let sizes = schema::bind_sizes(&shapes).map_err(err)?;
    let mut floats: BTreeMap<&str, Vec<f32>> = BTreeMap::new();
    let mut bytes: BTreeMap<&str, Vec<u8>> = BTreeMap::new();
    let mut offsets: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for spec in SCHEMA.iter().filter(|spec| shapes.contains_key(spec.name)) {
        match spec.dtype {
            Dtype::F32 => {
                floats.insert(spec.name, file.f32(spec.name)?.data);
            }
            Dtype::U8 => {
                bytes.insert(spec.name, file.u8(spec.name)?.data);
            }
            Dtype::I64 => {
                let data = file.int(spec.name)?.data;
                let unsigned = data
                    .iter()
                    .map(|&o| usize::try_from(o))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|_| err(TensorProblem::new(spec.name, "holds a negative offset")))?;
                offsets.insert(spec.name, unsigned);
            }
        }
    }
    let mut f32_of = |name: &str| floats.remove(name);
    let pairs_of = |v: Option<Vec<f32>>| pairs(&v.unwrap_or_default());
    let mut u8_of = |name: &str| bytes.remove(name).unwrap_or_default();
    let lanes = LanePoints {
        positions: pairs_of(f32_of(schema::LANE_POSITIONS)),
        vectors: pairs_of(f32_of(schema::LANE_VECTORS)),
        is_intersection: u8_of(schema::LANE_IS_INTERSECTION),
        turn_direction: u8_of(schema::LANE_TURN_DIRECTION),
        traffic_control: u8_of(schema::LANE_TRAFFIC_CONTROL),
    };
    let ids = match file.metadata().get(SCENE_IDS_KEY) {
        None => None,
        Some(text) => {
            Some(
                ids_from_json(text, sizes.agents).map_err(|problem| FileError::Metadata {
                    path: label.clone(),
                    key: SCENE_IDS_KEY.into(),
                    problem,
                })?,
            )
        }
    };
    let batch = SceneBatch {
        modes: sizes.modes,
        steps: sizes.steps,
        embed_dim: sizes.embed,
        traj: f32_of(schema::TRAJ).unwrap_or_default(),
        embed: f32_of(schema::EMBED).unwrap_or_default(),
        agent_origin: pairs_of(f32_of(schema::AGENT_ORIGIN)),
        agent_heading: f32_of(schema::AGENT_HEADING).unwrap_or_default(),
        lanes,
        lane_offsets: offsets.remove(schema::LANE_OFFSETS).unwrap_or_default(),
        agent_offsets: offsets.remove(schema::AGENT_OFFSETS),
        gt: f32_of(schema::GT),
        gt_valid: bytes.remove(schema::GT_VALID),
        prob: f32_of(schema::PROB),
        history: f32_of(schema::HISTORY),
        ids,
        metadata: file
            .metadata()
            .iter()
            .filter(|(key, _)| key.as_str() != SCENE_IDS_KEY)
            .map(|(a, b)| (a.clone(), b.clone()))
            .collect(),
    };
    batch.validate().map_err(err)?;
    Ok(batch)
}

/// The batch as a tensor file in the layout `read_batch` accepts: every schema tensor it has.
pub fn batch_writer(batch: &SceneBatch) -> TensorWriter {
    let mut w = TensorWriter::new();
    for (spec, shape, column) in batch.columns() {
        match column {
            Column::F32(v) => w.f32(spec.name, &shape, v),
            Column::U8(v) => w.u8(spec.name, &shape, v),
            Column::Offsets(v) => {
                let wide: Vec<i64> = v.iter().map(|&o| o as i64).collect();
                w.i64(spec.name, &shape, &wide)
            }
        };
    }
    for (key, value) in &batch.metadata {
        w.metadata(key, value.clone());
    }
    if let Some(ids) = &batch.ids {
        w.metadata(SCENE_IDS_KEY, ids_to_json(ids));
    }
    w
}

/// Writes `batch` to `path` atomically.
pub fn write_batch(batch: &SceneBatch, path: &Path) -> Result<(), FileError> {
    batch_writer(batch).write_atomic(path)
}

fn pairs(flat: &[f32]) -> Vec<[f32; 2]> {
    flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}
