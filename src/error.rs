//! The crate's error type: one variant per kind of failure, each message naming what is wrong.
//! Variants carry fields to match on (`Tensor` names the broken tensor); messages speak of the
//! library's own terms, never of command-line flags (the CLI adds its own hints).

use crate::tensor_file::{FileError, TensorProblem};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written, or one of its tensors is wrong.
    #[error(transparent)]
    File(#[from] FileError),
    /// A tensor of an input held in memory (a `SceneBatch`, arrays from Python) is wrong.
    #[error("{input}: tensor `{tensor}`: {problem}")]
    Tensor {
        /// What the input is (`scene batch`, `scenes`).
        input: String,
        /// The schema name of the broken tensor.
        tensor: String,
        problem: String,
    },
    /// A dataset that cannot be read (the data source's own error is the source, for example
    /// `data::av2::Av2Error`).
    #[error(transparent)]
    Dataset(Box<dyn std::error::Error + Send + Sync>),
    /// An option or a combination of inputs the engine cannot serve.
    #[error("{0}")]
    Input(String),
    /// A compute device failed or cannot serve the request.
    #[error("device: {0}")]
    Device(String),
}

impl Error {
    /// The error for `problem` in the in-memory input `input`.
    pub fn input(input: &str, problem: TensorProblem) -> Self {
        Self::Tensor {
            input: input.to_string(),
            tensor: problem.tensor,
            problem: problem.problem,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// A name that names no option value (a device, a score reduction, a budget split).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{got}` (expected {expected})")]
pub struct ParseError {
    /// What was being named (`device`, `score reduction`).
    pub what: &'static str,
    /// The name given.
    pub got: String,
    /// The names there are, as a phrase.
    pub expected: &'static str,
}
