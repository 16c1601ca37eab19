//! Safetensors files: typed access to named tensors, errors that name the file and the tensor,
//! and atomic writes (a temporary file renamed into place, so a failed run leaves nothing behind).
//! `TensorSource` is the reading side as a trait, so that arrays an embedder holds in memory (the
//! Python package's dictionaries) go through the same checks and messages as a file.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::Write;
use std::ops::Range;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};

/// Everything that can go wrong reading or writing a tensor file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FileError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a valid safetensors file ({reason})")]
    Format { path: String, reason: String },
    #[error("{path}: tensor `{tensor}`: {problem}")]
    Tensor {
        path: String,
        tensor: String,
        problem: String,
    },
    #[error("{path}: metadata `{key}`: {problem}")]
    Metadata {
        path: String,
        key: String,
        problem: String,
    },
    #[error("{path}: cannot write: {reason}")]
    Write { path: String, reason: String },
    /// Writing failed in the operating system; the cause is kept.
    #[error("{path}: cannot write: {source}")]
    WriteIo {
        path: String,
        source: std::io::Error,
    },
}

/// A problem with one named tensor, before it is attached to a file name.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorProblem {
    pub tensor: String,
    pub problem: String,
}

impl TensorProblem {
    pub fn new(tensor: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            tensor: tensor.into(),
            problem: problem.into(),
        }
    }

    /// Attaches the file the tensor came from.
    pub fn in_file(self, path: &str) -> FileError {
        FileError::Tensor {
            path: path.to_string(),
            tensor: self.tensor,
            problem: self.problem,
        }
    }
}

impl std::fmt::Display for TensorProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "tensor `{}`: {}", self.tensor, self.problem)
    }
}

/// Checks that tensor `name`'s `dtype` is one of `accepted`; the problem names both.
pub(crate) fn check_dtype(
    name: &str,
    dtype: Dtype,
    accepted: &[Dtype],
) -> Result<(), TensorProblem> {
    if accepted.contains(&dtype) {
        return Ok(());
    }
    let wanted: Vec<String> = accepted.iter().map(|d| format!("{d:?}")).collect();
    let problem = format!("dtype {dtype:?}, expected {}", wanted.join(" or "));
    Err(TensorProblem::new(name, problem))
}

/// A tensor copied out of a file: its shape and its elements in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor<T> {
    pub shape: Vec<usize>,
    pub data: Vec<T>,
}

struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Range<usize>,
}

/// A parsed safetensors file held in memory.
pub struct TensorFile {
    label: String,
    bytes: Vec<u8>,
    entries: BTreeMap<String, Entry>,
    metadata: HashMap<String, String>,
}

impl TensorFile {
    /// Reads and parses `path`.
    pub fn open(path: &Path) -> Result<Self, FileError> {
        let label = path.display().to_string();
        let bytes = fs::read(path).map_err(|source| FileError::Read {
            path: label.clone(),
            source,
        })?;
        Self::from_bytes(bytes, label)
    }

    /// Parses an in-memory file; `label` names it in errors.
    pub fn from_bytes(bytes: Vec<u8>, label: String) -> Result<Self, FileError> {
        let format = |reason: String| FileError::Format {
            path: label.clone(),
            reason,
        };
        let parsed = SafeTensors::deserialize(&bytes).map_err(|e| format(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| format(e.to_string()))?;
        let base = bytes.as_ptr() as usize;
        let entries = parsed
            .iter()
            .map(|(name, view)| {
                let start = view.data().as_ptr() as usize - base;
                let entry = Entry {
                    dtype: view.dtype(),
                    shape: view.shape().to_vec(),
                    bytes: start..start + view.data().len(),
                };
                (name.to_string(), entry)
            })
            .collect();
        let metadata = header.metadata().clone().unwrap_or_default();
        Ok(Self {
            label,
            bytes,
            entries,
            metadata,
        })
    }

    /// The file name used in error messages.
    pub fn label(&self) -> &str {
        &self.label
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    pub fn contains(&self, name: &str) -> bool {
        self.entries.contains_key(name)
    }

    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.entries.get(name).map(|e| e.shape.as_slice())
    }

    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    fn entry(&self, name: &str, accepted: &[Dtype]) -> Result<&Entry, FileError> {
        let entry = self
            .entries
            .get(name)
            .ok_or_else(|| TensorProblem::new(name, "missing").in_file(&self.label))?;
        check_dtype(name, entry.dtype, accepted).map_err(|p| p.in_file(&self.label))?;
        Ok(entry)
    }

    fn elements<const W: usize, T>(
        &self,
        entry: &Entry,
        decode: impl Fn([u8; W]) -> T,
    ) -> Tensor<T> {
        let data = self.bytes[entry.bytes.clone()]
            .chunks_exact(W)
            .map(|c| decode(c.try_into().unwrap_or([0; W])))
            .collect();
        Tensor {
            shape: entry.shape.clone(),
            data,
        }
    }

    /// A float32 tensor.
    pub fn f32(&self, name: &str) -> Result<Tensor<f32>, FileError> {
        let entry = self.entry(name, &[Dtype::F32])?;
        Ok(self.elements(entry, f32::from_le_bytes))
    }

    /// A uint8 (or bool) tensor.
    pub fn u8(&self, name: &str) -> Result<Tensor<u8>, FileError> {
        let entry = self.entry(name, &[Dtype::U8, Dtype::BOOL])?;
        Ok(self.elements(entry, |[b]: [u8; 1]| b))
    }

    /// An integer tensor stored as int64 or int32, widened to i64.
    pub fn int(&self, name: &str) -> Result<Tensor<i64>, FileError> {
        let entry = self.entry(name, &[Dtype::I64, Dtype::I32])?;
        Ok(match entry.dtype {
            Dtype::I64 => self.elements(entry, i64::from_le_bytes),
            _ => self.elements(entry, |b: [u8; 4]| i64::from(i32::from_le_bytes(b))),
        })
    }
}

/// Named, typed tensors to read a model or a scene batch from: a safetensors file, or arrays an
/// embedder holds. Every error names the source (`label`) and the tensor.
pub trait TensorSource {
    /// What errors call the source: a file name, or a word such as `scenes`.
    fn label(&self) -> &str;
    fn names(&self) -> Vec<String>;
    fn contains(&self, name: &str) -> bool;
    fn shape(&self, name: &str) -> Option<Vec<usize>>;
    fn metadata(&self) -> &HashMap<String, String>;
    /// A float32 tensor.
    fn f32(&self, name: &str) -> Result<Tensor<f32>, FileError>;
    /// A uint8 (or bool) tensor.
    fn u8(&self, name: &str) -> Result<Tensor<u8>, FileError>;
    /// An integer tensor, widened to i64.
    fn int(&self, name: &str) -> Result<Tensor<i64>, FileError>;
}

impl TensorSource for TensorFile {
    fn label(&self) -> &str {
        TensorFile::label(self)
    }
    fn names(&self) -> Vec<String> {
        TensorFile::names(self).map(str::to_string).collect()
    }
    fn contains(&self, name: &str) -> bool {
        TensorFile::contains(self, name)
    }
    fn shape(&self, name: &str) -> Option<Vec<usize>> {
        TensorFile::shape(self, name).map(<[usize]>::to_vec)
    }
    fn metadata(&self) -> &HashMap<String, String> {
        TensorFile::metadata(self)
    }
    fn f32(&self, name: &str) -> Result<Tensor<f32>, FileError> {
        TensorFile::f32(self, name)
    }
    fn u8(&self, name: &str) -> Result<Tensor<u8>, FileError> {
        TensorFile::u8(self, name)
    }
    fn int(&self, name: &str) -> Result<Tensor<i64>, FileError> {
        TensorFile::int(self, name)
    }
}

/// `bare` (a serialized file without metadata) with `metadata` as the header's first member, its
/// keys in sorted order: the same tensors and metadata always give the same bytes (the
/// safetensors crate writes metadata in a `HashMap`'s iteration order, which varies run to run).
fn with_sorted_metadata(
    bare: &[u8],
    metadata: &HashMap<String, String>,
) -> Result<Vec<u8>, String> {
    let length = bare
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .ok_or("serialized file without a header")?;
    let header = bare
        .get(8..8 + length)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or("serialized file with a broken header")?
        .trim_end();
    let tensors = header
        .strip_prefix('{')
        .and_then(|h| h.strip_suffix('}'))
        .ok_or("serialized header is not a JSON object")?;
    let sorted: std::collections::BTreeMap<&String, &String> = metadata.iter().collect();
    let sorted = serde_json::to_string(&sorted).map_err(|e| e.to_string())?;
    let separator = if tensors.is_empty() { "" } else { "," };
    let mut header = format!("{{\"__metadata__\":{sorted}{separator}{tensors}}}").into_bytes();
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + header.len() + bare.len() - 8 - length);
    out.extend((header.len() as u64).to_le_bytes());
    out.extend(header);
    out.extend(&bare[8 + length..]);
    Ok(out)
}

/// Collects tensors and writes them as one safetensors file, atomically.
#[derive(Default)]
pub struct TensorWriter {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    metadata: HashMap<String, String>,
}

impl TensorWriter {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn f32(&mut self, name: &str, shape: &[usize], data: &[f32]) -> &mut Self {
        self.push(
            name,
            Dtype::F32,
            shape,
            data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn i32(&mut self, name: &str, shape: &[usize], data: &[i32]) -> &mut Self {
        self.push(
            name,
            Dtype::I32,
            shape,
            data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn i64(&mut self, name: &str, shape: &[usize], data: &[i64]) -> &mut Self {
        self.push(
            name,
            Dtype::I64,
            shape,
            data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn u8(&mut self, name: &str, shape: &[usize], data: &[u8]) -> &mut Self {
        self.push(name, Dtype::U8, shape, data.to_vec())
    }

    pub fn metadata(&mut self, key: &str, value: impl Into<String>) -> &mut Self {
        self.metadata.insert(key.to_string(), value.into());
        self
    }

    fn push(&mut self, name: &str, dtype: Dtype, shape: &[usize], bytes: Vec<u8>) -> &mut Self {
        debug_assert_eq!(
            shape.iter().product::<usize>() * dtype.bitsize() / 8,
            bytes.len(),
            "{name}"
        );
        self.tensors
            .push((name.to_string(), dtype, shape.to_vec(), bytes));
        self
    }

    /// The serialized file.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let views = self
            .tensors
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes).map(|v| (name.as_str(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| e.to_string())?;
        let bare = safetensors::serialize(views, None).map_err(|e| e.to_string())?;
        if self.metadata.is_empty() {
            return Ok(bare);
        }
        with_sorted_metadata(&bare, &self.metadata)
    }

    /// Writes the file to a temporary name beside `path`, then renames it into place.
    pub fn write_atomic(&self, path: &Path) -> Result<(), FileError> {
        let label = path.display().to_string();
        let bytes = self.to_bytes().map_err(|reason| FileError::Write {
            path: label.clone(),
            reason,
        })?;
        write_atomic(path, &bytes)
    }
}

/// Writes `bytes` to `path` through a temporary file in the same folder; on any failure the
/// temporary file is removed and `path` is left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let mut file = AtomicFile::create(path)?;
    let result = file.file().write_all(bytes);
    file.check(result)?;
    file.commit()
}

/// A file written under a temporary name beside its path and renamed into place by `commit`;
/// dropped uncommitted (an error, a panic), it removes itself, so `path` is never half-written.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: fs::File,
    committed: bool,
}

impl AtomicFile {
    pub fn create(path: &Path) -> Result<Self, FileError> {
        let name = path.file_name().ok_or_else(|| FileError::Write {
            path: path.display().to_string(),
            reason: "not a file name".to_string(),
        })?;
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".tmp{}", std::process::id()));
        let tmp = path.with_file_name(tmp_name);
        let file = fs::File::create(&tmp).map_err(|source| FileError::WriteIo {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            file,
            committed: false,
        })
    }

    /// The temporary file, to write into.
    pub fn file(&mut self) -> &mut fs::File {
        &mut self.file
    }

    /// The path the file will have once committed.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// An I/O result as this file's write error.
    pub fn check<T>(&self, result: std::io::Result<T>) -> Result<T, FileError> {
        result.map_err(|source| FileError::WriteIo {
            path: self.path.display().to_string(),
            source,
        })
    }

    /// Flushes the file to disk and renames it into place.
    pub fn commit(mut self) -> Result<(), FileError> {
        let result = self
            .file
            .sync_all()
            .and_then(|_| fs::rename(&self.tmp, &self.path));
        self.committed = result.is_ok();
        self.check(result)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn writer(keys: &[&str]) -> TensorWriter {
        let mut w = TensorWriter::new();
        w.f32("b", &[2], &[1.0, 2.0]).u8("a", &[3], &[1, 2, 3]);
        for k in keys {
            w.metadata(k, format!("value of \"{k}\""));
        }
        w
    }

    #[test]
    fn the_same_tensors_and_metadata_give_the_same_bytes() {
        let keys = [
            "seed", "source", "backbone", "config", "commit", "time", "z", "a",
        ];
        let reversed: Vec<&str> = keys.iter().rev().copied().collect();
        let first = writer(&keys).to_bytes().unwrap();
        for _ in 0..8 {
            assert_eq!(writer(&reversed).to_bytes().unwrap(), first);
        }
        let (_, header) = SafeTensors::read_metadata(&first).unwrap();
        let metadata = header.metadata().clone().unwrap();
        assert_eq!(metadata.len(), keys.len());
        assert_eq!(metadata["seed"], "value of \"seed\"");
        let parsed = SafeTensors::deserialize(&first).unwrap();
        assert_eq!(parsed.tensor("a").unwrap().data(), &[1, 2, 3]);
        let bare = writer(&[]).to_bytes().unwrap();
        let (_, header) = SafeTensors::read_metadata(&bare).unwrap();
        assert!(header.metadata().is_none());
        assert_eq!(&bare[bare.len() - 11..], &first[first.len() - 11..]);
    }
}
