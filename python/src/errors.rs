//! The engine's errors as Python exceptions, and a guard that turns a panic (which the library
//! never means to raise) into a `RuntimeError` instead of letting it cross into Python.
//!
//! Bad input (a tensor missing, of the wrong dtype or shape, NaN, an unknown option) is a
//! `ValueError` with the engine's message, which names the tensor and the problem; a file that
//! cannot be read or written is an `OSError` (`FileNotFoundError` when it does not exist); a
//! device that fails is a `RuntimeError`.

use std::io::ErrorKind;
use std::panic::{AssertUnwindSafe, catch_unwind};

use pyo3::PyErr;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use smartrefine::Error;
use smartrefine::data::av2::Av2Error;
use smartrefine::tensor_file::{FileError, TensorProblem};

/// The exception for an engine error.
pub fn to_py(error: Error) -> PyErr {
    let message = error.to_string();
    match &error {
        Error::File(FileError::Read { source, .. }) if source.kind() == ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(message)
        }
        Error::File(
            FileError::Read { .. } | FileError::Write { .. } | FileError::WriteIo { .. },
        ) => PyOSError::new_err(message),
        Error::File(_) | Error::Input(_) | Error::Tensor { .. } => PyValueError::new_err(message),
        Error::Dataset(e) => match e.downcast_ref::<Av2Error>() {
            Some(Av2Error::Io { .. }) => PyOSError::new_err(message),
            _ => PyValueError::new_err(message),
        },
        Error::Device(_) => PyRuntimeError::new_err(message),
        // A kind of error added to the engine later: a failure, not the caller's input.
        _ => PyRuntimeError::new_err(message),
    }
}

/// The exception for a file-layer error.
pub fn file_to_py(error: FileError) -> PyErr {
    to_py(Error::File(error))
}

/// A `ValueError` "`source`: tensor `name`: `problem`", worded as the engine words a bad tensor.
pub fn tensor_error(source: &str, name: &str, problem: impl Into<String>) -> PyErr {
    file_to_py(TensorProblem::new(name, problem).in_file(source))
}

/// A `ValueError` with `message`.
pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// Runs `f`, turning an engine error into its exception and a panic into a `RuntimeError`, so
/// that no panic reaches Python whatever the library does.
pub fn guarded<T>(f: impl FnOnce() -> smartrefine::Result<T>) -> Result<T, PyErr> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(result) => result.map_err(to_py),
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown cause".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error in the engine (please report it): {what}"
            )))
        }
    }
}
