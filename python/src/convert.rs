//! Scene batches and refinement outputs between the engine's types and Python dicts of numpy
//! arrays under the file format's names. A scenes dict may also hold `scene_ids` (a list of
//! `{scenario_id, track_id, world_offset, city}` dicts, or their JSON) and `metadata` (a dict
//! of strings), as a scene-batch file holds them in its metadata.

use std::collections::HashMap;

use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use smartrefine::scene::{
    Column, RefineOutput, SCENE_IDS_KEY, SceneBatch, batch_from_tensors, ids_to_json,
};

use crate::arrays::{ArraySource, to_numpy};
use crate::errors::{file_to_py, value_error};

/// The scenes dict key of the free-form metadata.
pub const METADATA_KEY: &str = "metadata";

/// `value` as a dict: a dict as it is, any other mapping through `dict()`.
fn as_dict<'py>(what: &str, value: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    if let Ok(dict) = value.cast::<PyDict>() {
        return Ok(dict.clone());
    }
    if value.hasattr("keys")? {
        let builtins = value.py().import("builtins")?;
        if let Ok(dict) = builtins.call_method1("dict", (value,))
            && let Ok(dict) = dict.cast_into::<PyDict>()
        {
            return Ok(dict);
        }
    }
    Err(PyTypeError::new_err(format!(
        "{what} must be a dict of arrays under the file format's names, got {}",
        value.get_type().name()?
    )))
}

/// A dict of strings (values through `str()`), as metadata.
pub fn string_map(
    what: &str,
    value: Option<&Bound<'_, PyAny>>,
) -> PyResult<HashMap<String, String>> {
    let mut out = HashMap::new();
    let Some(value) = value.filter(|v| !v.is_none()) else {
        return Ok(out);
    };
    let Ok(dict) = value.cast::<PyDict>() else {
        return Err(value_error(format!(
            "{what}: expected a dict of strings, got {}",
            value.get_type().name()?
        )));
    };
    for (key, value) in dict.iter() {
        out.insert(key.str()?.to_string(), value.str()?.to_string());
    }
    Ok(out)
}

/// The scene batch a scenes dict holds, checked as a scene-batch file is.
pub fn batch_from_py(value: &Bound<'_, PyAny>) -> PyResult<SceneBatch> {
    let dict = as_dict("scenes", value)?;
    let mut metadata = string_map(
        "scenes[\"metadata\"]",
        dict.get_item(METADATA_KEY)?.as_ref(),
    )?;
    if let Some(ids) = dict.get_item(SCENE_IDS_KEY)?.filter(|v| !v.is_none()) {
        let text = match ids.cast::<PyString>() {
            Ok(text) => text.to_string(),
            Err(_) => {
                let json = value.py().import("json")?;
                json.call_method1("dumps", (&ids,))
                    .map_err(|e| {
                        value_error(format!(
                            "scenes: metadata `{SCENE_IDS_KEY}`: not a list of scene identities \
                             ({e})"
                        ))
                    })?
                    .extract::<String>()?
            }
        };
        metadata.insert(SCENE_IDS_KEY.to_string(), text);
    }
    let source = ArraySource::from_dict("scenes", &dict, &[METADATA_KEY, SCENE_IDS_KEY])?
        .with_metadata(metadata);
    batch_from_tensors(&source).map_err(file_to_py)
}

/// A refinement output dict, checked as an output file is.
pub fn output_from_py(value: &Bound<'_, PyAny>) -> PyResult<RefineOutput> {
    let dict = as_dict("outputs", value)?;
    let source = ArraySource::from_dict("outputs", &dict, &[])?;
    RefineOutput::from_tensors(&source).map_err(file_to_py)
}

/// The scenes dict of `batch`: every schema tensor it has, under its schema name.
pub fn batch_to_py(py: Python<'_>, batch: SceneBatch) -> PyResult<Bound<'_, PyDict>> {
    let dict = PyDict::new(py);
    for (spec, shape, column) in batch.columns() {
        let array = match column {
            Column::F32(v) => to_numpy(py, v.to_vec(), &shape)?,
            Column::U8(v) => to_numpy(py, v.to_vec(), &shape)?,
            Column::Offsets(v) => to_numpy(
                py,
                v.iter().map(|&o| o as i64).collect::<Vec<i64>>(),
                &shape,
            )?,
        };
        dict.set_item(spec.name, array)?;
    }
    if let Some(ids) = batch.ids.as_deref().map(ids_to_json) {
        let json = py.import("json")?;
        dict.set_item(SCENE_IDS_KEY, json.call_method1("loads", (ids,))?)?;
    }
    dict.set_item(
        METADATA_KEY,
        batch.metadata.into_iter().collect::<HashMap<_, _>>(),
    )?;
    Ok(dict)
}

/// The outputs dict of `out`: `traj`, `scale`, `pi`, `scores`, `iterations`, `edges`, the
/// names, dtypes and shapes of an output file.
pub fn output_to_py(py: Python<'_>, out: RefineOutput) -> PyResult<Bound<'_, PyDict>> {
    let (s, k, t, n, i) = (
        out.agents(),
        out.modes,
        out.steps,
        out.segments,
        out.max_iterations,
    );
    let dict = PyDict::new(py);
    dict.set_item("traj", to_numpy(py, out.traj, &[s, k, t, 2])?)?;
    dict.set_item("scale", to_numpy(py, out.scale, &[s, k, t, 2])?)?;
    dict.set_item("pi", to_numpy(py, out.pi, &[s, k])?)?;
    dict.set_item("scores", to_numpy(py, out.scores, &[s, i + 1, k])?)?;
    dict.set_item("iterations", to_numpy(py, out.iterations, &[s])?)?;
    dict.set_item("edges", to_numpy(py, out.edges, &[s, i, n, k])?)?;
    Ok(dict)
}
