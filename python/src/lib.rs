//! `smartrefine._native`: the engine as a Python extension module (pyo3 + numpy), re-exported
//! by the pure-Python package `smartrefine` (`python/smartrefine/__init__.py`).
//!
//! `engine` is the `Engine` class, `functions` the module's functions, `convert` the scene and
//! output dicts, `arrays` the array protocol (numpy, DLPack), `errors` the exceptions.

mod arrays;
mod convert;
mod engine;
mod errors;
mod functions;

use pyo3::prelude::*;

#[pymodule]
mod _native {
    use pyo3::prelude::*;
    use smartrefine::schedule::{
        DEFAULT_AGENT_REDUCE, DEFAULT_REDUCE, DEFAULT_SPLIT, DEFAULT_STOP, DEFAULT_THRESHOLD,
    };

    #[pymodule_export]
    use crate::engine::Engine;
    #[pymodule_export]
    use crate::functions::{
        adapters, evaluate, load_outputs, load_scenes, read_av2, save_outputs, save_scenes, synth,
        write_submission,
    };

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        // The engine's defaults, read from the library, never restated in Python.
        m.add("DEFAULT_THRESHOLD", f64::from(DEFAULT_THRESHOLD))?;
        m.add("DEFAULT_REDUCE", DEFAULT_REDUCE.name())?;
        m.add("DEFAULT_SPLIT", DEFAULT_SPLIT.name())?;
        m.add("DEFAULT_STOP", DEFAULT_STOP.to_string())?;
        m.add("DEFAULT_AGENT_REDUCE", DEFAULT_AGENT_REDUCE.name())?;
        m.add("GPU", cfg!(feature = "gpu"))?;
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}
