//! Argoverse 2 motion forecasting, read natively: scenario parquet files (`scenario`), their
//! maps (`map`), the focal agent's scene (`scene`), every scored agent's (`agents`), scene batches with the built-in backbone's
//! proposals (`batch`), and challenge submissions (`submission`).
//!
//! A scenario folder holds `scenario_<id>.parquet` and `log_map_archive_<id>.json`, as the
//! dataset ships them; a dataset root holds one such folder per scenario.

mod agents;
mod batch;
mod error;
mod lane_graph;
pub mod map;
pub mod scenario;
mod scene;
pub mod submission;
mod track;

use std::path::{Path, PathBuf};

pub use agents::{Agents, SCORED_CATEGORY, ScoredScene, scored_scene};
pub use batch::{Loaded, av2_batch, av2_scored_batch, load_all, load_all_scored};
pub use error::Av2Error;
pub use map::{Av2Map, LaneSegment, read_map, turn_directions};
pub use scenario::{ObjectState, Scenario, Track, read_scenario};
pub use scene::{FocalScene, focal_scene};
pub use track::AgentTrack;

/// History steps including the present (5 s at 10 Hz).
pub const HISTORY_STEPS: usize = 50;
/// Future steps (6 s at 10 Hz), the challenge's horizon.
pub const FUTURE_STEPS: usize = 60;
/// The present: the last history step.
pub const PRESENT: usize = HISTORY_STEPS - 1;
/// Lane points farther than this from the focal agent at the present are left out (metres).
pub const LANE_RADIUS: f64 = 150.0;

/// The two files of one scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioFiles {
    /// The scenario folder.
    pub dir: PathBuf,
    /// Its `scenario_<id>.parquet`.
    pub scenario: PathBuf,
    /// Its `log_map_archive_<id>.json`.
    pub map: PathBuf,
}

/// The files of the scenario folder `dir`: its one `scenario_*.parquet` and the
/// `log_map_archive_<id>.json` beside it (or its only `log_map_archive_*.json`).
pub fn locate(dir: &Path) -> Result<ScenarioFiles, Av2Error> {
    let label = dir.display().to_string();
    if !dir.is_dir() {
        return Err(Av2Error::NotAFolder { dir: label });
    }
    let names = file_names(dir)?;
    let scenarios: Vec<&String> = names
        .iter()
        .filter(|n| n.starts_with("scenario_") && n.ends_with(".parquet"))
        .collect();
    let scenario = match scenarios.as_slice() {
        [] => return Err(Av2Error::NoScenario { dir: label }),
        [one] => dir.join(one),
        several => {
            return Err(Av2Error::SeveralScenarios {
                dir: label,
                count: several.len(),
            });
        }
    };
    let id = scenario
        .file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.strip_prefix("scenario_"))
        .unwrap_or_default()
        .to_string();
    let expected = dir.join(format!("log_map_archive_{id}.json"));
    let maps: Vec<&String> = names
        .iter()
        .filter(|n| n.starts_with("log_map_archive_") && n.ends_with(".json"))
        .collect();
    let map = if expected.is_file() {
        expected
    } else if let [one] = maps.as_slice() {
        dir.join(one)
    } else {
        return Err(Av2Error::MissingMap {
            scenario: scenario.display().to_string(),
            expected: expected.display().to_string(),
        });
    };
    Ok(ScenarioFiles {
        dir: dir.to_path_buf(),
        scenario,
        map,
    })
}

fn file_names(dir: &Path) -> Result<Vec<String>, Av2Error> {
    let io = |e: std::io::Error| Av2Error::Io {
        path: dir.display().to_string(),
        reason: e.to_string(),
    };
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        if let Some(name) = entry.file_name().to_str() {
            names.push(name.to_string());
        }
    }
    names.sort();
    Ok(names)
}

/// The scenario folders under a dataset root (a split such as `val/`): its sub-folders that
/// hold a `scenario_*.parquet`, sorted by name; the root itself when it is one.
pub fn scenario_dirs(root: &Path) -> Result<Vec<PathBuf>, Av2Error> {
    let holds_scenario = |dir: &Path| {
        file_names(dir).is_ok_and(|names| {
            names
                .iter()
                .any(|n| n.starts_with("scenario_") && n.ends_with(".parquet"))
        })
    };
    if !root.is_dir() {
        return Err(Av2Error::NotAFolder {
            dir: root.display().to_string(),
        });
    }
    if holds_scenario(root) {
        return Ok(vec![root.to_path_buf()]);
    }
    let dirs: Vec<PathBuf> = file_names(root)?
        .into_iter()
        .map(|n| root.join(n))
        .filter(|p| p.is_dir() && holds_scenario(p))
        .collect();
    if dirs.is_empty() {
        return Err(Av2Error::NoScenario {
            dir: format!("{} (and its sub-folders)", root.display()),
        });
    }
    Ok(dirs)
}

/// A scenario with its map and its focal scene.
#[derive(Debug, Clone)]
pub struct Av2Scenario {
    /// Where it was read from.
    pub files: ScenarioFiles,
    /// Its tracks.
    pub scenario: Scenario,
    /// Its map.
    pub map: Av2Map,
    /// Its focal agent's scene.
    pub scene: FocalScene,
}

/// Reads the scenario folder `dir` and builds its focal scene.
pub fn load(dir: &Path) -> Result<Av2Scenario, Av2Error> {
    let files = locate(dir)?;
    let scenario = read_scenario(&files.scenario)?;
    let map = read_map(&files.map)?;
    let scene = focal_scene(
        &scenario,
        &map,
        &files.scenario.display().to_string(),
        &files.map.display().to_string(),
    )?;
    Ok(Av2Scenario {
        files,
        scenario,
        map,
        scene,
    })
}

/// Reads the scenario folder `dir` and builds its scored scene (every scored agent).
pub fn load_scored(dir: &Path) -> Result<(ScenarioFiles, ScoredScene), Av2Error> {
    let files = locate(dir)?;
    let scenario = read_scenario(&files.scenario)?;
    let map = read_map(&files.map)?;
    let scene = scored_scene(
        &scenario,
        &map,
        &files.scenario.display().to_string(),
        &files.map.display().to_string(),
    )?;
    Ok((files, scene))
}
