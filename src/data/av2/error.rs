//! What can go wrong reading an Argoverse 2 scenario folder, each problem naming the file.

/// A scenario that cannot be turned into a scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
#[allow(
    missing_docs,
    reason = "each variant's message (`#[error]`) says what it is and names its fields"
)]
pub enum Av2Error {
    #[error("{dir}: not a folder")]
    NotAFolder { dir: String },
    #[error("{dir}: no scenario file (scenario_<id>.parquet) in this folder")]
    NoScenario { dir: String },
    #[error("{dir}: {count} scenario files (scenario_<id>.parquet); a scenario folder holds one")]
    SeveralScenarios { dir: String, count: usize },
    #[error("{scenario}: no map beside the scenario (expected {expected})")]
    MissingMap { scenario: String, expected: String },
    #[error("{path}: cannot read: {reason}")]
    Io { path: String, reason: String },
    #[error("{path}: not a readable parquet file: {reason}")]
    Parquet { path: String, reason: String },
    #[error("{path}: column `{column}`: {problem}")]
    Column {
        path: String,
        column: String,
        problem: String,
    },
    #[error("{path}: no focal track: {problem}")]
    NoFocalTrack { path: String, problem: String },
    #[error(
        "{path}: focal track {track} has no row at step {step} (the present), so the scene has no \
         origin; the track is observed at {observed} of steps 0..={step}"
    )]
    GapAtPresent {
        path: String,
        track: String,
        step: usize,
        observed: usize,
    },
    #[error("{path}: focal track {track}: {problem}")]
    BadFocalTrack {
        path: String,
        track: String,
        problem: String,
    },
    #[error("{path}: not a valid Argoverse 2 map: {reason}")]
    Map { path: String, reason: String },
    #[error(
        "{scenario}: no lane centerline point of {map} within {radius} m of the focal agent at \
         step {step} (world position {x:.2}, {y:.2}); is this the scenario's map?"
    )]
    NoLanesNearby {
        scenario: String,
        map: String,
        radius: f64,
        step: usize,
        x: f64,
        y: f64,
    },
}

impl From<Av2Error> for crate::error::Error {
    fn from(e: Av2Error) -> Self {
        Self::Dataset(Box::new(e))
    }
}
