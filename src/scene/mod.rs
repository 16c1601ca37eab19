//! Scene I/O: the scene batch the engine consumes, its file layout, and the refinement output.

mod batch;
mod batch_file;
mod output;

pub use batch::{LanePoints, SceneBatch};
pub use batch_file::{batch_from_file, batch_writer, read_batch, write_batch};
pub use output::RefineOutput;
