//! `smartrefine.Engine`: weights bound to a device, and `refine`. The engine sits behind a
//! lock, so one Engine serves one `refine` at a time and any number of threads may share it;
//! the GIL is released while a call waits for the lock and while the engine computes (the
//! scenes are copied out of the caller's arrays first, so the caller may change them at once).

use std::path::PathBuf;
use std::sync::Mutex;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use smartrefine::engine::{self, Device};
use smartrefine::model::{ModelConfig, Weights};
use smartrefine::schedule::{
    AgentReduce, BudgetSplit, DEFAULT_AGENT_REDUCE, DEFAULT_REDUCE, DEFAULT_SPLIT, DEFAULT_STOP,
    DEFAULT_THRESHOLD, Policy, ScoreReduce, StopRule,
};

use crate::arrays::ArraySource;
use crate::convert::{batch_from_py, output_to_py, string_map};
use crate::errors::{file_to_py, guarded, value_error};

/// SmartRefine weights on a compute device.
///
/// Engine(weights, device="auto", *, metadata=None, expected_scenes=None)
///
/// `weights`: a safetensors file (path), or a dict of arrays under the official parameter names
/// (bare or prefixed `target_encoder.`, e.g. a PyTorch `state_dict`); `metadata` gives such a
/// dict the hyper-parameters a file keeps in its metadata (`num_heads`, `r_lo`, `r_hi`,
/// `radius_decay`, `num_modes`). `device`: "cpu" (the fused CPU path), "reference" (the f64
/// reference), "gpu" (wgpu) or "auto" (a hardware GPU when there is one, else "cpu").
/// `expected_scenes`: about how many scenes the engine will refine in all, where known; on a
/// software adapter a short job then runs the GPU kernel that compiles in seconds (as
/// `smartrefine refine` does for its files); None expects a long job.
#[pyclass(frozen, module = "smartrefine")]
pub struct Engine {
    engine: Mutex<engine::Engine>,
    config: ModelConfig,
    described: String,
    parameters: usize,
    family: &'static str,
}

fn load_weights(
    value: &Bound<'_, PyAny>,
    metadata: Option<&Bound<'_, PyAny>>,
) -> PyResult<Weights> {
    if let Ok(dict) = value.cast::<PyDict>() {
        let metadata = string_map("metadata", metadata)?;
        let source = ArraySource::from_dict("weights", dict, &[])?.with_metadata(metadata);
        return Weights::from_tensors(&source).map_err(file_to_py);
    }
    if metadata.is_some_and(|m| !m.is_none()) {
        return Err(value_error(
            "metadata: only a dict of weights takes it; a weight file carries its own",
        ));
    }
    let path: PathBuf = value.extract().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err(
            "weights must be a path to a safetensors file or a dict of arrays",
        )
    })?;
    value
        .py()
        .detach(|| guarded(|| Weights::load(&path).map_err(Into::into)))
}

#[pymethods]
impl Engine {
    #[new]
    #[pyo3(signature = (weights, device = "auto", *, metadata = None, expected_scenes = None))]
    fn new(
        py: Python<'_>,
        weights: &Bound<'_, PyAny>,
        device: &str,
        metadata: Option<&Bound<'_, PyAny>>,
        expected_scenes: Option<usize>,
    ) -> PyResult<Self> {
        let device: Device = device
            .parse()
            .map_err(|e: smartrefine::ParseError| value_error(e.to_string()))?;
        let weights = load_weights(weights, metadata)?;
        let config = weights.config.clone();
        let parameters = weights.parameter_count();
        let family = weights.family().name();
        let mut builder = engine::Engine::builder().device(device);
        if let Some(scenes) = expected_scenes {
            builder = builder.expected_scenes(scenes);
        }
        let engine = py.detach(|| guarded(|| builder.build(weights)))?;
        Ok(Self {
            described: engine.describe(),
            engine: Mutex::new(engine),
            config,
            parameters,
            family,
        })
    }

    /// The model's sizes and hyper-parameters, inferred from the weights.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.config;
        let dict = PyDict::new(py);
        dict.set_item("embed_dim", c.embed_dim)?;
        dict.set_item("segments", c.segments)?;
        dict.set_item("future_steps", c.future_steps)?;
        dict.set_item("iterations", c.iterations)?;
        dict.set_item("num_heads", c.num_heads)?;
        // The f32 values as written (0.8, not 0.800000011920929).
        let written = |v: f32| v.to_string().parse::<f64>().unwrap_or(f64::from(v));
        dict.set_item("r_lo", written(c.r_lo))?;
        dict.set_item("r_hi", written(c.r_hi))?;
        dict.set_item("radius_decay", written(c.radius_decay))?;
        dict.set_item("num_modes", c.num_modes)?;
        dict.set_item("parameters", self.parameters)?;
        // "official", or "joint" for weights with `model = joint` (docs/joint.md).
        dict.set_item("model", self.family)?;
        Ok(dict)
    }

    /// One line naming the device and adapter that computes.
    fn describe(&self) -> String {
        self.described.clone()
    }

    fn __repr__(&self) -> String {
        let c = &self.config;
        format!(
            "Engine({}; D = {}, T = {}, N = {}, I = {})",
            self.described, c.embed_dim, c.future_steps, c.segments, c.iterations
        )
    }

    /// Refines every scene of `scenes` (a dict of arrays under the scene-batch names, or what
    /// `load_scenes` returns; numpy arrays or CPU tensors) and returns a dict of numpy arrays:
    /// `traj`, `scale`, `pi`, `scores`, `iterations`, `edges`, as an output file holds them.
    ///
    /// `threshold` (default `DEFAULT_THRESHOLD`): a scene whose initial score is above it is
    /// skipped; `max_iterations` (default: the weights' I); `fixed`: every iteration on every
    /// scene; `score_reduce` (default `DEFAULT_REDUCE`): mean, max, min, top or weighted;
    /// `budget`: at most this many iterations per scene on average; `budget_split` (default
    /// `DEFAULT_SPLIT`): greedy, paced or even; `stop_rule` (default `DEFAULT_STOP`): fall (stop
    /// when the score falls) or plateau:M (stop unless it rose by at least M); `agent_reduce`
    /// (default `DEFAULT_AGENT_REDUCE`; joint weights only): how a scene's agents' scores become
    /// the one score its decisions read (mean, min or max), as a scene's agents are refined
    /// together or not at all (a budget then counts agent-iterations).
    #[pyo3(signature = (
        scenes,
        *,
        threshold = f64::from(DEFAULT_THRESHOLD),
        max_iterations = None,
        fixed = false,
        score_reduce = DEFAULT_REDUCE.name(),
        budget = None,
        budget_split = DEFAULT_SPLIT.name(),
        stop_rule = DEFAULT_STOP.to_string(),
        agent_reduce = DEFAULT_AGENT_REDUCE.name(),
    ))]
    #[allow(clippy::too_many_arguments)]
    fn refine<'py>(
        &self,
        py: Python<'py>,
        scenes: &Bound<'py, PyAny>,
        threshold: f64,
        max_iterations: Option<usize>,
        fixed: bool,
        score_reduce: &str,
        budget: Option<f64>,
        budget_split: &str,
        stop_rule: String,
        agent_reduce: &str,
    ) -> PyResult<Bound<'py, PyDict>> {
        let trained = self.config.iterations;
        let max_iterations = max_iterations.unwrap_or(trained);
        if max_iterations > trained {
            return Err(value_error(format!(
                "max_iterations {max_iterations} exceeds the {trained} iterations the weights \
                 were trained for"
            )));
        }
        if let Some(b) = budget.filter(|b| !(b.is_finite() && *b >= 0.0)) {
            return Err(value_error(format!(
                "budget {b}: the budget must be a finite number of iterations per scene, at \
                 least 0"
            )));
        }
        let policy = Policy {
            threshold: threshold as f32,
            max_iterations,
            fixed,
            reduce: score_reduce
                .parse::<ScoreReduce>()
                .map_err(|e| value_error(e.to_string()))?,
            budget: budget.map(|b| b as f32),
            split: budget_split
                .parse::<BudgetSplit>()
                .map_err(|e| value_error(e.to_string()))?,
            stop: stop_rule
                .parse::<StopRule>()
                .map_err(|e| value_error(e.to_string()))?,
            agents: agent_reduce
                .parse::<AgentReduce>()
                .map_err(|e| value_error(e.to_string()))?,
        };
        let batch = batch_from_py(scenes)?;
        let out = py.detach(|| {
            guarded(|| {
                let mut engine = self.engine.lock().unwrap_or_else(|e| e.into_inner());
                engine.refine(&batch, &policy)
            })
        })?;
        output_to_py(py, out)
    }
}
