//! Reading an Argoverse 2 motion-forecasting scenario (`scenario_<id>.parquet`, one row per
//! track and timestep) with the `parquet` crate's row API, reading only the columns used.
//!
//! Columns read: `track_id`, `object_type`, `object_category`, `timestep`, `position_x`,
//! `position_y`, `heading`, `scenario_id` (required); `focal_track_id`, `city`, `observed`
//! (optional). Rows may come in any order; each track's states are sorted by timestep.

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::{Field, Row};
use parquet::schema::types::Type;

use super::error::Av2Error;

/// `object_category` of the focal track.
pub const FOCAL_CATEGORY: i64 = 3;

/// One observation of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectState {
    pub timestep: usize,
    /// World (city) frame, metres.
    pub position: [f64; 2],
    /// Radians, world frame.
    pub heading: f64,
    pub observed: bool,
}

/// One track of the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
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
    pub scenario_id: String,
    /// From the `focal_track_id` column when the file has one.
    pub focal_track_id: Option<String>,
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

/// Column positions in the projected rows.
const TRACK_ID: usize = 0;
const OBJECT_TYPE: usize = 1;
const CATEGORY: usize = 2;
const TIMESTEP: usize = 3;
const X: usize = 4;
const Y: usize = 5;
const HEADING: usize = 6;
const SCENARIO_ID: usize = 7;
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
    let schema = reader.metadata().file_metadata().schema();
    let fields = schema.get_fields();
    let find = |name: &str| fields.iter().find(|f| f.name() == name).cloned();
    let mut projected: Vec<Arc<Type>> = Vec::new();
    for name in REQUIRED {
        projected.push(find(name).ok_or_else(|| Av2Error::Column {
            path: label.clone(),
            column: name.into(),
            problem: "missing from the file".into(),
        })?);
    }
    // Optional columns follow the required ones; remember where each landed.
    let mut optional: [Option<usize>; 3] = [None; 3];
    for (slot, name) in optional.iter_mut().zip(OPTIONAL) {
        if let Some(field) = find(name) {
            *slot = Some(projected.len());
            projected.push(field);
        }
    }
    let [focal_at, city_at, observed_at] = optional;
    let projection = Type::group_type_builder(schema.name())
        .with_fields(projected)
        .build()
        .map_err(parquet_error)?;

    let mut tracks: Vec<Track> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    let mut scenario_id = None;
    let mut focal_track_id = None;
    let mut city = None;
    let mut rows = 0;
    for (r, row) in reader
        .get_row_iter(Some(projection))
        .map_err(parquet_error)?
        .enumerate()
    {
        let row = row.map_err(parquet_error)?;
        let cell = Cell {
            row: &row,
            r,
            path: &label,
        };
        let track_id = cell.string(TRACK_ID, "track_id")?;
        let timestep = cell.int(TIMESTEP, "timestep")?;
        let timestep = usize::try_from(timestep).map_err(|_| {
            cell.problem(
                "timestep",
                format!("negative timestep {timestep} at row {r}"),
            )
        })?;
        let state = ObjectState {
            timestep,
            position: [cell.float(X, "position_x")?, cell.float(Y, "position_y")?],
            heading: cell.float(HEADING, "heading")?,
            observed: match observed_at {
                Some(i) => cell.boolean(i, "observed")?,
                None => true,
            },
        };
        if scenario_id.is_none() {
            scenario_id = Some(cell.string(SCENARIO_ID, "scenario_id")?);
            focal_track_id = focal_at
                .map(|i| cell.string(i, "focal_track_id"))
                .transpose()?;
            city = city_at.map(|i| cell.string(i, "city")).transpose()?;
        }
        let t = match index.get(&track_id) {
            Some(&t) => t,
            None => {
                index.insert(track_id.clone(), tracks.len());
                tracks.push(Track {
                    id: track_id,
                    object_type: cell.string(OBJECT_TYPE, "object_type")?,
                    category: cell.int(CATEGORY, "object_category")?,
                    states: Vec::new(),
                });
                tracks.len() - 1
            }
        };
        tracks[t].states.push(state);
        rows += 1;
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
    let scenario_id = scenario_id.ok_or_else(|| Av2Error::Column {
        path: label.clone(),
        column: "scenario_id".into(),
        problem: "the file has no rows".into(),
    })?;
    Ok(Scenario {
        scenario_id,
        focal_track_id,
        city: city.unwrap_or_default(),
        tracks,
        rows,
    })
}

/// One row, read cell by cell with errors naming the column and the row.
struct Cell<'a> {
    row: &'a Row,
    r: usize,
    path: &'a str,
}

impl Cell<'_> {
    fn problem(&self, column: &str, problem: String) -> Av2Error {
        Av2Error::Column {
            path: self.path.to_string(),
            column: column.into(),
            problem,
        }
    }

    fn field(&self, i: usize, column: &str) -> Result<&Field, Av2Error> {
        match self.row.get_column_iter().nth(i) {
            Some((_, Field::Null)) => Err(self.problem(column, format!("null at row {}", self.r))),
            Some((_, field)) => Ok(field),
            None => Err(self.problem(column, format!("missing at row {}", self.r))),
        }
    }

    fn wrong(&self, column: &str, want: &str, field: &Field) -> Av2Error {
        self.problem(
            column,
            format!("expected {want} at row {}, found {field:?}", self.r),
        )
    }

    fn string(&self, i: usize, column: &str) -> Result<String, Av2Error> {
        match self.field(i, column)? {
            Field::Str(s) => Ok(s.clone()),
            // Ids written as integers by some tools.
            Field::Long(v) => Ok(v.to_string()),
            Field::Int(v) => Ok(v.to_string()),
            other => Err(self.wrong(column, "a string", other)),
        }
    }

    fn int(&self, i: usize, column: &str) -> Result<i64, Av2Error> {
        match self.field(i, column)? {
            Field::Long(v) => Ok(*v),
            Field::Int(v) => Ok(i64::from(*v)),
            Field::Short(v) => Ok(i64::from(*v)),
            Field::Byte(v) => Ok(i64::from(*v)),
            Field::UInt(v) => Ok(i64::from(*v)),
            Field::ULong(v) => i64::try_from(*v).map_err(|_| {
                self.problem(column, format!("{v} is out of range at row {}", self.r))
            }),
            other => Err(self.wrong(column, "an integer", other)),
        }
    }

    /// A float as stored (finiteness is checked where the value is used).
    fn float(&self, i: usize, column: &str) -> Result<f64, Av2Error> {
        match self.field(i, column)? {
            Field::Double(v) => Ok(*v),
            Field::Float(v) => Ok(f64::from(*v)),
            other => Err(self.wrong(column, "a float", other)),
        }
    }

    fn boolean(&self, i: usize, column: &str) -> Result<bool, Av2Error> {
        match self.field(i, column)? {
            Field::Bool(v) => Ok(*v),
            other => Err(self.wrong(column, "a boolean", other)),
        }
    }
}
