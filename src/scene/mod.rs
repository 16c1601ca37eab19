//! Scene I/O: the scene batch the engine consumes, its file layout, the identity of scenes that
//! come from a dataset, and the refinement output; files of any size read and written a chunk
//! of scenes at a time (`stream`).

mod batch;
mod batch_file;
mod identity;
mod output;
pub mod schema;
mod shards;
mod stream;

pub use batch::{Column, LanePoints, SceneBatch};
pub use batch_file::{batch_from_file, batch_from_tensors, batch_writer, read_batch, write_batch};
pub use identity::{SCENE_IDS_KEY, SceneIdentity, ids_from_json, ids_to_json};
pub use output::RefineOutput;
pub use shards::{INDEX, ShardEntry, ShardIndex, output_in, scene_inputs, shard_name};
pub use stream::{DEFAULT_CHUNK, OutputFile, OutputWriter, SceneFile, chunk_ranges};
