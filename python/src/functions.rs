//! The package's functions: scene and output files, synthetic scenes, Argoverse 2 scenarios,
//! metrics and challenge submissions. Each releases the GIL while the engine works, and writes
//! files atomically (a failed call leaves nothing behind).

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use smartrefine::data::av2::submission::{mode_probabilities, submission};
use smartrefine::data::av2::{
    Agents, av2_batch, av2_scored_batch, load_all, load_all_scored, scenario_dirs,
};
use smartrefine::data::backbone::Backbone;
use smartrefine::data::synth::SynthConfig;
use smartrefine::data::synthetic_set_with;
use smartrefine::metrics::{JointSum, evaluate as score, truth_smoothness};
use smartrefine::scene::{RefineOutput, SceneBatch, read_batch, write_batch};
use smartrefine::tensor_file::write_atomic;
use smartrefine::{Error, engine};

use crate::convert::{batch_from_py, batch_to_py, output_from_py, output_to_py};
use crate::errors::{guarded, value_error};

/// The scene batch file at `path` as a scenes dict (arrays under the file's names, plus
/// `scene_ids` and `metadata` when it has them).
#[pyfunction]
pub fn load_scenes(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyDict>> {
    let batch = py.detach(|| guarded(|| read_batch(&path).map_err(Error::from)))?;
    batch_to_py(py, batch)
}

/// Writes a scenes dict as a scene-batch file (checked first; written atomically).
#[pyfunction]
pub fn save_scenes(py: Python<'_>, scenes: &Bound<'_, PyAny>, path: PathBuf) -> PyResult<()> {
    let batch = batch_from_py(scenes)?;
    py.detach(|| guarded(|| write_batch(&batch, &path).map_err(Error::from)))
}

/// A refinement output file (`smartrefine refine --out`) as an outputs dict.
#[pyfunction]
pub fn load_outputs(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyDict>> {
    let out = py.detach(|| guarded(|| RefineOutput::read(&path).map_err(Error::from)))?;
    output_to_py(py, out)
}

/// Writes an outputs dict (what `Engine.refine` returns) as the file `smartrefine refine`
/// writes, byte for byte (checked first; written atomically).
#[pyfunction]
pub fn save_outputs(py: Python<'_>, outputs: &Bound<'_, PyAny>, path: PathBuf) -> PyResult<()> {
    let out = output_from_py(outputs)?;
    py.detach(|| guarded(|| out.write(&path).map_err(Error::from)))
}

/// Scenes 0..scenes of the synthetic set of `seed` for `config` ("argo1" or "av2"), with the
/// proposals, features and probabilities of the built-in `backbone` ("lanes" or "kinematic"),
/// the history and the ground truth: what `smartrefine synth` writes.
#[pyfunction]
#[pyo3(signature = (config, scenes, seed, backbone = Backbone::default().name()))]
pub fn synth<'py>(
    py: Python<'py>,
    config: &str,
    scenes: usize,
    seed: u64,
    backbone: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let config: SynthConfig = config.parse().map_err(value_error)?;
    let backbone: Backbone = backbone.parse().map_err(value_error)?;
    let set = py.detach(|| {
        guarded(|| {
            Ok(synthetic_set_with(
                config,
                scenes,
                seed,
                backbone,
                &mut |_| {},
            ))
        })
    })?;
    batch_to_py(py, set.batch)
}

/// Argoverse 2 scenario folders as a scenes dict, as `smartrefine av2` builds them: `dirs` is
/// a folder or a list of folders, each a scenario folder or a split holding them; `agents` is
/// "focal" (one agent per scene) or "scored" (every scored agent valid at the present, with
/// `agent_offsets`). A folder that cannot be read is skipped with a warning (an error with
/// `strict=True`); reading fails when none can be read.
#[pyfunction]
#[pyo3(signature = (dirs, *, backbone = Backbone::default().name(), strict = false, agents = Agents::default().name()))]
pub fn read_av2<'py>(
    py: Python<'py>,
    dirs: &Bound<'py, PyAny>,
    backbone: &str,
    strict: bool,
    agents: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let backbone: Backbone = backbone.parse().map_err(value_error)?;
    let agents: Agents = agents.parse().map_err(value_error)?;
    let given: Vec<PathBuf> = match dirs.extract::<PathBuf>() {
        Ok(one) => vec![one],
        Err(_) => dirs.extract().map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err("dirs must be a folder or a list of folders")
        })?,
    };
    let (batch, skipped, count) = py.detach(|| {
        guarded(|| {
            let mut folders = Vec::new();
            for dir in &given {
                folders.extend(scenario_dirs(dir)?);
            }
            let count = folders.len();
            // Nothing to build when the call fails anyway.
            let wanted = |skipped: usize| !(strict && skipped > 0);
            Ok(match agents {
                Agents::Focal => {
                    let loaded = load_all(&folders, &mut |_| {});
                    let batch = (!loaded.scenes.is_empty() && wanted(loaded.skipped.len()))
                        .then(|| av2_batch(&loaded.scenes, backbone));
                    (batch, loaded.skipped, count)
                }
                Agents::Scored => {
                    let loaded = load_all_scored(&folders, &mut |_| {});
                    let batch =
                        (!loaded.scenes.is_empty() && wanted(loaded.skipped.len())).then(|| {
                            let (mut batch, offsets) = av2_scored_batch(&loaded.scenes, backbone);
                            batch.agent_offsets = Some(offsets);
                            batch
                        });
                    (batch, loaded.skipped, count)
                }
            })
        })
    })?;
    let warnings = py.import("warnings")?;
    for (_, reason) in &skipped {
        warnings.call_method1("warn", (format!("skipped: {reason}"),))?;
    }
    match batch {
        Some(batch) => batch_to_py(py, batch),
        _ => {
            let reasons: Vec<String> = skipped.iter().map(|(_, r)| r.to_string()).collect();
            Err(value_error(format!(
                "{} of {count} scenario folders could not be read: {}",
                skipped.len(),
                reasons.join("; ")
            )))
        }
    }
}

/// The batch and, when given, the outputs, checked against each other.
fn batch_and_output(
    scenes: &Bound<'_, PyAny>,
    outputs: Option<&Bound<'_, PyAny>>,
) -> PyResult<(SceneBatch, Option<RefineOutput>)> {
    let batch = batch_from_py(scenes)?;
    let out = match outputs.filter(|o| !o.is_none()) {
        None => None,
        Some(o) => {
            let out = output_from_py(o)?;
            out.check_batch(&batch)
                .map_err(|p| value_error(format!("outputs: {p}")))?;
            Some(out)
        }
    };
    Ok((batch, out))
}

/// minADE, minFDE, MR (minFDE > 2 m), brier-minFDE and smoothness of `outputs` (or, without
/// them, of the scenes' own proposals), and the ground truth's smoothness: the keys and values
/// of `smartrefine eval --json`.
#[pyfunction]
#[pyo3(signature = (scenes, outputs = None))]
pub fn evaluate<'py>(
    py: Python<'py>,
    scenes: &Bound<'py, PyAny>,
    outputs: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (batch, out) = batch_and_output(scenes, outputs)?;
    if batch.gt.is_none() {
        return Err(value_error(
            "scenes: has no `gt` tensor, so there is nothing to score against",
        ));
    }
    let (metrics, truth, joint) = py.detach(|| {
        guarded(|| {
            let (traj, pi) = match &out {
                None => (&batch.traj, None),
                Some(out) => (&out.traj, Some(out.pi.as_slice())),
            };
            let metrics = score(&batch, traj, pi)?;
            let mut joint = JointSum::default();
            joint.add_batch(&batch, traj, pi)?;
            Ok((metrics, truth_smoothness(&batch), joint.metrics()))
        })
    })?;
    // The keys `smartrefine eval --json` prints: per agent, then the joint metrics.
    let dict = PyDict::new(py);
    dict.set_item("scenes", joint.scenes)?;
    dict.set_item("agents", metrics.scenes)?;
    dict.set_item("minADE", metrics.min_ade)?;
    dict.set_item("minFDE", metrics.min_fde)?;
    dict.set_item("MR", metrics.miss_rate)?;
    dict.set_item("brier_minFDE", metrics.brier_min_fde)?;
    dict.set_item("smoothness", metrics.smoothness)?;
    dict.set_item("smoothness_gt", truth)?;
    dict.set_item("avgMinFDE", joint.avg_min_fde)?;
    dict.set_item("avgMinADE", joint.avg_min_ade)?;
    dict.set_item("actorMR", joint.actor_miss_rate)?;
    dict.set_item("avgBrierMinFDE", joint.avg_brier_min_fde)?;
    dict.set_item("actor_collision_rate", joint.actor_collision_rate)?;
    Ok(dict)
}

/// Writes an Argoverse 2 challenge submission (parquet) of `outputs` (or of the scenes' own
/// proposals and probabilities) for scenes that carry `scene_ids`, as `smartrefine av2-submit`
/// does (for scenes with `agent_offsets`, the multi-agent protocol: K worlds per scenario);
/// returns the scenario and row counts.
#[pyfunction]
#[pyo3(signature = (scenes, outputs, path))]
pub fn write_submission<'py>(
    py: Python<'py>,
    scenes: &Bound<'py, PyAny>,
    outputs: Option<&Bound<'py, PyAny>>,
    path: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let (batch, out) = batch_and_output(scenes, outputs)?;
    let sub = py.detach(|| {
        guarded(|| {
            let (traj, logits) = match &out {
                None => (&batch.traj, None),
                Some(out) => (&out.traj, Some(out.pi.as_slice())),
            };
            let probabilities = mode_probabilities(&batch, logits);
            let sub = submission(&batch, traj, &probabilities)
                .map_err(|e| Error::Input(format!("scenes: {e}")))?;
            write_atomic(&path, &sub.bytes)?;
            Ok(sub)
        })
    })?;
    let dict = PyDict::new(py);
    dict.set_item("scenarios", sub.scenarios)?;
    dict.set_item("rows", sub.rows)?;
    Ok(dict)
}

/// The compute adapters wgpu finds on this machine, one line each (empty without any, or when
/// the package was built without the `gpu` feature).
#[pyfunction]
pub fn adapters(py: Python<'_>) -> Vec<String> {
    py.detach(engine::adapters)
}
