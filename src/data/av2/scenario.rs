//! Reading an Argoverse 2 motion-forecasting scenario (`scenario_<id>.parquet`, one row per
//! track and timestep) with the `parquet` crate's typed column readers, reading only the columns
//! used. The crate's row API, which builds a tree of named fields per row, took 2 to 3.6 times as
//! long on the two scenarios in `tests/data/av2` (measured side by side, same results).
//!
//! Columns read: `track_id`, `object_type`, `object_category`, `timestep`, `position_x`,
//! `position_y`, `heading`, `scenario_id` (required); `focal_track_id`, `city`, `observed`
//! (optional). Rows may come in any order; each track's states are sorted by timestep.

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;

use parquet::column::reader::{ColumnReader, ColumnReaderImpl};
use parquet::data_type::DataType;
use parquet::file::reader::{FileReader, SerializedFileReader};

use super::error::Av2Error;

/// `object_category` of the focal track.
pub const FOCAL_CATEGORY: i64 = 3;

/// One observation of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectState {
    /// The `timestep` column: step index at 10 Hz (0..=109 in an AV2 scenario).
    pub timestep: usize,
    /// World (city) frame, metres.
    pub position: [f64; 2],
    /// Radians, world frame.
    pub heading: f64,
    /// The `observed` column (true when the file has no such column).
    pub observed: bool,
}

/// One track of the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// The `track_id`.
    pub id: String,
    /// vehicle, pedestrian, cyclist, ...
    pub object_type: String,
    /// 0 fragment, 1 unscored, 2 scored, 3 focal.
    pub category: i64,
    /// Sorted by timestep, at most one per step.
    pub states: Vec<ObjectState>,
}

impl Track {
    /// The state at `step`, if the track has a row there.
    pub fn at(&self, step: usize) -> Option<&ObjectState> {
        self.states
            .binary_search_by_key(&step, |s| s.timestep)
            .ok()
            .map(|i| &self.states[i])
    }
}

/// A scenario's tracks and what it says about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The `scenario_id` column.
    pub scenario_id: String,
    /// From the `focal_track_id` column when the file has one.
    pub focal_track_id: Option<String>,
    /// The `city` column (empty when the file has none).
    pub city: String,
    /// In order of first appearance in the file.
    pub tracks: Vec<Track>,
    /// Rows in the file.
    pub rows: usize,
}

impl Scenario {
    /// One past the last timestep any track has.
    pub fn steps(&self) -> usize {
        self.tracks
            .iter()
            .filter_map(|t| t.states.last())
            .map(|s| s.timestep + 1)
            .max()
            .unwrap_or(0)
    }

    /// The focal track: the one track of category 3, which must be the one `focal_track_id`
    /// names when the file says.
    pub fn focal(&self, path: &str) -> Result<&Track, Av2Error> {
        let focal: Vec<&Track> = self
            .tracks
            .iter()
            .filter(|t| t.category == FOCAL_CATEGORY)
            .collect();
        let problem = |problem: String| Av2Error::NoFocalTrack {
            path: path.to_string(),
            problem,
        };
        let track = match focal.as_slice() {
            [] => {
                return Err(problem(format!(
                    "no track has object_category {FOCAL_CATEGORY} (among {} tracks)",
                    self.tracks.len()
                )));
            }
            [one] => *one,
            several => {
                let ids: Vec<&str> = several.iter().map(|t| t.id.as_str()).collect();
                return Err(problem(format!(
                    "{} tracks have object_category {FOCAL_CATEGORY} ({})",
                    several.len(),
                    ids.join(", ")
                )));
            }
        };
        match &self.focal_track_id {
            Some(named) if *named != track.id => Err(problem(format!(
                "focal_track_id says {named}, but the track of object_category \
                 {FOCAL_CATEGORY} is {}",
                track.id
            ))),
            _ => Ok(track),
        }
    }
}

/// Positions of the columns read in `Table::columns`: the required ones, then the optional ones.
const TRACK_ID: usize = 0;
const OBJECT_TYPE: usize = 1;
const CATEGORY: usize = 2;
const TIMESTEP: usize = 3;
const X: usize = 4;
const Y: usize = 5;
const HEADING: usize = 6;
const SCENARIO_ID: usize = 7;
const FOCAL_TRACK_ID: usize = 8;
const CITY: usize = 9;
const OBSERVED: usize = 10;

/// The columns read, in the order `Table::columns` holds them.
const REQUIRED: [&str; 8] = [
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "scenario_id",
];
const OPTIONAL: [&str; 3] = ["focal_track_id", "city", "observed"];

/// One column's values, row by row (None where null).
enum Values {
    Strings(Vec<Option<String>>),
    Ints(Vec<Option<i64>>),
    Floats(Vec<Option<f64>>),
    Bools(Vec<Option<bool>>),
}

/// Reads the scenario at `path`.
pub fn read_scenario(path: &Path) -> Result<Scenario, Av2Error> {
    let label = path.display().to_string();
    let parquet_error = |e: parquet::errors::ParquetError| Av2Error::Parquet {
        path: label.clone(),
        reason: e.to_string(),
    };
    let file = File::open(path).map_err(|e| Av2Error::Io {
        path: label.clone(),
        reason: e.to_string(),
    })?;
    let reader = SerializedFileReader::new(file).map_err(parquet_error)?;
    let schema = reader.metadata().file_metadata().schema_descr_ptr();
    let find =
        |name: &str| (0..schema.num_columns()).find(|&i| schema.column(i).path().string() == name);
    let mut wanted: Vec<Option<usize>> = Vec::new();
    for name in REQUIRED {
        wanted.push(Some(find(name).ok_or_else(|| Av2Error::Column {
            path: label.clone(),
            column: name.into(),
            problem: "missing from the file".into(),
        })?));
    }
    wanted.extend(OPTIONAL.iter().map(|name| find(name)));

    let names = REQUIRED.iter().chain(&OPTIONAL);
    let mut columns: Vec<Option<Values>> = Vec::with_capacity(wanted.len());
    for (name, index) in names.zip(&wanted) {
        let Some(i) = *index else {
            columns.push(None);
            continue;
        };
        let max_def = schema.column(i).max_def_level();
        let mut values: Option<Values> = None;
        for g in 0..reader.num_row_groups() {
            let group = reader.get_row_group(g).map_err(parquet_error)?;
            let column = group.get_column_reader(i).map_err(parquet_error)?;
            let part = read_column(column, max_def).map_err(|e| match e {
                ColumnError::Parquet(e) => parquet_error(e),
                ColumnError::Type(physical) => Av2Error::Column {
                    path: label.clone(),
                    column: name.to_string(),
                    problem: format!(
                        "stored as {physical}, which is not a string, integer, float or boolean"
                    ),
                },
            })?;
            values = match values {
                None => Some(part),
                Some(before) => Some(before.append(part).ok_or_else(|| Av2Error::Column {
                    path: label.clone(),
                    column: name.to_string(),
                    problem: "row groups store it as different types".into(),
                })?),
            };
        }
        columns.push(values);
    }
    let rows = usize::try_from(reader.metadata().file_metadata().num_rows()).unwrap_or(0);
    let table = Table {
        columns,
        path: &label,
    };

    let mut tracks: Vec<Track> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    for r in 0..rows {
        let track_id = table.string(TRACK_ID, r)?;
        let timestep = table.int(TIMESTEP, r)?;
        let timestep = usize::try_from(timestep).map_err(|_| {
            table.problem(TIMESTEP, format!("negative timestep {timestep} at row {r}"))
        })?;
        let state = ObjectState {
            timestep,
            position: [table.float(X, r)?, table.float(Y, r)?],
            heading: table.float(HEADING, r)?,
            observed: match table.present(OBSERVED) {
                true => table.boolean(OBSERVED, r)?,
                false => true,
            },
        };
        let t = match index.get(&track_id) {
            Some(&t) => t,
            None => {
                index.insert(track_id.clone(), tracks.len());
                tracks.push(Track {
                    id: track_id,
                    object_type: table.string(OBJECT_TYPE, r)?,
                    category: table.int(CATEGORY, r)?,
                    states: Vec::new(),
                });
                tracks.len() - 1
            }
        };
        tracks[t].states.push(state);
    }
    if rows == 0 {
        return Err(Av2Error::Column {
            path: label,
            column: "scenario_id".into(),
            problem: "the file has no rows".into(),
        });
    }
    for track in &mut tracks {
        track.states.sort_by_key(|s| s.timestep);
        if let Some(w) = track
            .states
            .windows(2)
            .find(|w| w[0].timestep == w[1].timestep)
        {
            return Err(Av2Error::Column {
                path: label,
                column: "timestep".into(),
                problem: format!("track {} has two rows at step {}", track.id, w[0].timestep),
            });
        }
    }
    let optional_string = |at: usize| -> Result<Option<String>, Av2Error> {
        if table.present(at) {
            table.string(at, 0).map(Some)
        } else {
            Ok(None)
        }
    };
    Ok(Scenario {
        scenario_id: table.string(SCENARIO_ID, 0)?,
        focal_track_id: optional_string(FOCAL_TRACK_ID)?,
        city: optional_string(CITY)?.unwrap_or_default(),
        tracks,
        rows,
    })
}

impl Values {
    /// `self` followed by `other`, when both hold the same type.
    fn append(self, other: Values) -> Option<Values> {
        match (self, other) {
            (Values::Strings(mut a), Values::Strings(b)) => {
                a.extend(b);
                Some(Values::Strings(a))
            }
            (Values::Ints(mut a), Values::Ints(b)) => {
                a.extend(b);
                Some(Values::Ints(a))
            }
            (Values::Floats(mut a), Values::Floats(b)) => {
                a.extend(b);
                Some(Values::Floats(a))
            }
            (Values::Bools(mut a), Values::Bools(b)) => {
                a.extend(b);
                Some(Values::Bools(a))
            }
            _ => None,
        }
    }
}

enum ColumnError {
    Parquet(parquet::errors::ParquetError),
    Type(&'static str),
}

impl From<parquet::errors::ParquetError> for ColumnError {
    fn from(e: parquet::errors::ParquetError) -> Self {
        Self::Parquet(e)
    }
}

/// Every value of one column chunk, None where the definition level says null.
fn read_column(column: ColumnReader, max_def: i16) -> Result<Values, ColumnError> {
    Ok(match column {
        ColumnReader::ByteArrayColumnReader(r) => Values::Strings(drain(r, max_def, |b| {
            String::from_utf8_lossy(b.data()).into_owned()
        })?),
        ColumnReader::Int64ColumnReader(r) => Values::Ints(drain(r, max_def, |&v| v)?),
        ColumnReader::Int32ColumnReader(r) => Values::Ints(drain(r, max_def, |&v| i64::from(v))?),
        ColumnReader::DoubleColumnReader(r) => Values::Floats(drain(r, max_def, |&v| v)?),
        ColumnReader::FloatColumnReader(r) => Values::Floats(drain(r, max_def, |&v| f64::from(v))?),
        ColumnReader::BoolColumnReader(r) => Values::Bools(drain(r, max_def, |&v| v)?),
        ColumnReader::Int96ColumnReader(_) => return Err(ColumnError::Type("INT96")),
        ColumnReader::FixedLenByteArrayColumnReader(_) => {
            return Err(ColumnError::Type("FIXED_LEN_BYTE_ARRAY"));
        }
    })
}

/// Reads a flat column to its end: values spread over the rows by their definition levels.
fn drain<T: DataType, V>(
    mut reader: ColumnReaderImpl<T>,
    max_def: i16,
    convert: impl Fn(&T::T) -> V,
) -> Result<Vec<Option<V>>, ColumnError> {
    const BATCH: usize = 4096;
    let mut out = Vec::new();
    let mut defs = Vec::new();
    let mut values = Vec::new();
    loop {
        defs.clear();
        values.clear();
        let (records, _, _) = if max_def > 0 {
            reader.read_records(BATCH, Some(&mut defs), None, &mut values)?
        } else {
            reader.read_records(BATCH, None, None, &mut values)?
        };
        if records == 0 {
            return Ok(out);
        }
        if max_def > 0 {
            let mut next = values.iter();
            for &d in &defs {
                out.push(if d == max_def {
                    next.next().map(&convert)
                } else {
                    None
                });
            }
        } else {
            out.extend(values.iter().map(|v| Some(convert(v))));
        }
    }
}

/// The columns read, with errors naming the column and the row.
struct Table<'a> {
    columns: Vec<Option<Values>>,
    path: &'a str,
}

impl Table<'_> {
    fn name(i: usize) -> &'static str {
        REQUIRED
            .iter()
            .chain(&OPTIONAL)
            .nth(i)
            .copied()
            .unwrap_or("?")
    }

    fn problem(&self, i: usize, problem: String) -> Av2Error {
        Av2Error::Column {
            path: self.path.to_string(),
            column: Self::name(i).into(),
            problem,
        }
    }

    fn present(&self, i: usize) -> bool {
        self.columns.get(i).is_some_and(Option::is_some)
    }

    fn cell<'v, V>(&self, values: &'v [Option<V>], i: usize, r: usize) -> Result<&'v V, Av2Error> {
        match values.get(r) {
            Some(Some(v)) => Ok(v),
            Some(None) => Err(self.problem(i, format!("null at row {r}"))),
            None => Err(self.problem(i, format!("has no value for row {r}"))),
        }
    }

    fn wrong(&self, i: usize, want: &str) -> Av2Error {
        let found = match self.columns.get(i) {
            Some(Some(Values::Strings(_))) => "strings",
            Some(Some(Values::Ints(_))) => "integers",
            Some(Some(Values::Floats(_))) => "floats",
            Some(Some(Values::Bools(_))) => "booleans",
            _ => "nothing",
        };
        self.problem(i, format!("holds {found}, expected {want}"))
    }

    fn string(&self, i: usize, r: usize) -> Result<String, Av2Error> {
        match self.columns.get(i) {
            Some(Some(Values::Strings(v))) => self.cell(v, i, r).cloned(),
            // Ids written as integers by some tools.
            Some(Some(Values::Ints(v))) => self.cell(v, i, r).map(|v| v.to_string()),
            _ => Err(self.wrong(i, "strings")),
        }
    }

    fn int(&self, i: usize, r: usize) -> Result<i64, Av2Error> {
        match self.columns.get(i) {
            Some(Some(Values::Ints(v))) => self.cell(v, i, r).copied(),
            _ => Err(self.wrong(i, "integers")),
        }
    }

    /// A float as stored (finiteness is checked where the value is used).
    fn float(&self, i: usize, r: usize) -> Result<f64, Av2Error> {
        match self.columns.get(i) {
            Some(Some(Values::Floats(v))) => self.cell(v, i, r).copied(),
            _ => Err(self.wrong(i, "floats")),
        }
    }

    fn boolean(&self, i: usize, r: usize) -> Result<bool, Av2Error> {
        match self.columns.get(i) {
            Some(Some(Values::Bools(v))) => self.cell(v, i, r).copied(),
            _ => Err(self.wrong(i, "booleans")),
        }
    }
}
