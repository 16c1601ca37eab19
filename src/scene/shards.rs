//! Datasets as numbered shards: scene-batch files in one folder, `shard-00000.safetensors`,
//! `shard-00001.safetensors`, ..., with an `index.json` that lists them in order with their scene
//! counts. Commands that read scenes take a file, a folder of shards or a glob of files
//! (`scene_inputs`); a folder's order is its index's, else its file names'.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The index file a shard folder carries.
pub const INDEX: &str = "index.json";

/// The name of shard `i`.
pub fn shard_name(i: usize) -> String {
    format!("shard-{i:05}.safetensors")
}

/// A shard folder's index: its shards in order, and what was skipped making them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ShardIndex {
    /// The shards, in order.
    pub shards: Vec<ShardEntry>,
    /// Scenes over every shard.
    pub scenes: usize,
    /// Inputs that could not be read, with the reason.
    #[serde(default)]
    pub skipped: Vec<String>,
}

/// One shard of a shard index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name within the folder.
    pub file: String,
    /// The scenes the shard holds.
    pub scenes: usize,
}

impl ShardIndex {
    /// Reads `dir/index.json`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(INDEX);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::Input(format!("{}: cannot read: {e}", path.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::Input(format!("{}: not a shard index: {e}", path.display())))
    }

    /// Writes `dir/index.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Input(format!("shard index: {e}")))?;
        crate::tensor_file::write_atomic(&dir.join(INDEX), text.as_bytes())?;
        Ok(())
    }
}

/// The scene files `inputs` name, in order: a file as it is; a folder as its index lists its
/// shards (every `.safetensors` file in name order without an index); a path with `*`, `?` or
/// `[` as the files the glob matches, in name order. An input that names nothing is an error.
pub fn scene_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        let text = input.to_string_lossy();
        let found: Vec<PathBuf> = if input.is_dir() {
            if input.join(INDEX).is_file() {
                let index = ShardIndex::read(input)?;
                index.shards.iter().map(|s| input.join(&s.file)).collect()
            } else {
                let mut all: Vec<PathBuf> = std::fs::read_dir(input)
                    .map_err(|e| Error::Input(format!("{}: cannot read: {e}", input.display())))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
                    .collect();
                all.sort();
                all
            }
        } else if text.contains(['*', '?', '[']) {
            let paths = glob::glob(&text)
                .map_err(|e| Error::Input(format!("{text}: not a usable pattern: {e}")))?;
            let mut all: Vec<PathBuf> = paths
                .filter_map(|p| p.ok())
                .filter(|p| p.is_file())
                .collect();
            all.sort();
            all
        } else {
            vec![input.clone()]
        };
        if found.is_empty() {
            return Err(Error::Input(format!(
                "{}: no scene files there (a file, a folder of shards or a glob)",
                input.display()
            )));
        }
        files.extend(found);
    }
    Ok(files)
}

/// Where the output for scene file `scenes` goes when outputs go to the folder `dir`: the same
/// file name.
pub fn output_in(dir: &Path, scenes: &Path) -> PathBuf {
    dir.join(scenes.file_name().unwrap_or(scenes.as_os_str()))
}
