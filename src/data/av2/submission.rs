//! Argoverse 2 motion-forecasting challenge submissions: a parquet file with one row per
//! (scenario, track, mode) and the columns the av2 API's `ChallengeSubmission.from_parquet`
//! reads: `scenario_id` and `track_id` (UTF-8 strings), `probability` (double; a scenario's
//! rows sum to 1), `predicted_trajectory_x` and `predicted_trajectory_y` (lists of 60 doubles,
//! world coordinates). Columns are optional and lists three-level, as pandas writes them.
//!
//! One agent per scene (`append`): the scene's track, its K modes with their probabilities, in
//! mode order. Several agents per scene (`append_agents`), the multi-agent protocol: K worlds
//! per scenario, world w holding every agent's mode `order[w]`, where `order` sorts the modes of
//! the scene's first agent (the focal track for `av2 --agents scored`) by its probability,
//! highest first (equal ones by mode index); world w's probability is that agent's probability
//! of mode `order[w]` (`world_probabilities`), written on every row of world w. Rows go
//! scenario by scenario, agent by agent, world by world.
//!
//! Ties. `from_parquet` sorts all rows by probability (not stably) before it groups them by
//! track, so worlds of exactly equal probability could come back paired differently across a
//! scenario's tracks (the lanes backbone does give equal probabilities). So a world whose
//! probability equals the one before it is written one f64 step (`next_down`) below that one:
//! the probabilities strictly decrease while positive, every track's worlds come back in the
//! order written, and the sum moves by a few units in the last place.

use std::sync::Arc;

use parquet::basic::Compression;
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::parser::parse_message_type;

use super::FUTURE_STEPS;
use crate::error::{Error, Result};
use crate::scene::{SceneBatch, SceneIdentity};

/// The challenge's column names, in file order.
pub const COLUMNS: [&str; 5] = [
    "scenario_id",
    "track_id",
    "probability",
    "predicted_trajectory_x",
    "predicted_trajectory_y",
];

const SCHEMA: &str = "
message schema {
  OPTIONAL BYTE_ARRAY scenario_id (STRING);
  OPTIONAL BYTE_ARRAY track_id (STRING);
  OPTIONAL DOUBLE probability;
  OPTIONAL group predicted_trajectory_x (LIST) {
    REPEATED group list {
      OPTIONAL DOUBLE element;
    }
  }
  OPTIONAL group predicted_trajectory_y (LIST) {
    REPEATED group list {
      OPTIONAL DOUBLE element;
    }
  }
}";

/// What a submission holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Submission {
    /// Scenarios in the file.
    pub scenarios: usize,
    /// One per mode per scenario.
    pub rows: usize,
    /// The file's bytes.
    pub bytes: Vec<u8>,
}

/// Per-agent mode probabilities in f64: `softmax(logits)`, or `prob` normalised.
pub fn mode_probabilities(batch: &SceneBatch, logits: Option<&[f32]>) -> Vec<f64> {
    let k = batch.modes;
    let rows: Vec<Vec<f64>> = match (logits, &batch.prob) {
        (Some(pi), _) => pi
            .chunks_exact(k)
            .map(|l| {
                let max = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                l.iter().map(|&v| f64::from(v - max).exp()).collect()
            })
            .collect(),
        (None, Some(prob)) => prob
            .chunks_exact(k)
            .map(|p| p.iter().map(|&v| f64::from(v)).collect())
            .collect(),
        // One row per agent (`agent_heading` has one element per agent).
        (None, None) => vec![vec![1.0; k]; batch.agent_heading.len()],
    };
    rows.into_iter()
        .flat_map(|r| {
            let total: f64 = r.iter().sum();
            r.into_iter().map(move |v| {
                if total > 0.0 {
                    v / total
                } else {
                    1.0 / k as f64
                }
            })
        })
        .collect()
}

/// The submission of trajectories `traj` `[S, K, 60, 2]` (agent frame) with mode probabilities
/// `probabilities` `[S, K]` for the scenes of `batch`, which must carry scene identities.
pub fn submission(batch: &SceneBatch, traj: &[f32], probabilities: &[f64]) -> Result<Submission> {
    let mut writer = SubmissionWriter::new(Vec::new())?;
    writer.append(batch, traj, probabilities)?;
    let (scenarios, rows) = (writer.scenarios, writer.rows);
    let bytes = writer.finish()?;
    Ok(Submission {
        scenarios,
        rows,
        bytes,
    })
}

/// A submission written a chunk of scenes at a time, one parquet row group per chunk, into any
/// sink (a file, a buffer); the rows are those one `submission` over all the chunks gives.
pub struct SubmissionWriter<W: std::io::Write + Send> {
    writer: SerializedFileWriter<W>,
    seen: std::collections::HashSet<String>,
    /// Scenarios written so far.
    pub scenarios: usize,
    /// Rows written so far, one per (scenario, track, mode).
    pub rows: usize,
}

impl<W: std::io::Write + Send> SubmissionWriter<W> {
    /// A writer into `sink`, with the submission schema and Snappy compression.
    pub fn new(sink: W) -> Result<Self> {
        let schema = Arc::new(parse_message_type(SCHEMA).map_err(encoding)?);
        let properties = Arc::new(
            WriterProperties::builder()
                .set_compression(Compression::SNAPPY)
                .set_created_by(format!("smartrefine {}", env!("CARGO_PKG_VERSION")))
                .build(),
        );
        Ok(Self {
            writer: SerializedFileWriter::new(sink, schema, properties).map_err(encoding)?,
            seen: Default::default(),
            scenarios: 0,
            rows: 0,
        })
    }

    /// Appends the scenes of `batch` (see `submission`): one row per mode of each scene's one
    /// agent, or for a multi-agent batch (`agent_offsets`) its worlds (`append_agents`); a
    /// scenario seen in an earlier chunk is an error, as within one.
    pub fn append(
        &mut self,
        batch: &SceneBatch,
        traj: &[f32],
        probabilities: &[f64],
    ) -> Result<()> {
        if let Some(offsets) = &batch.agent_offsets {
            return self.append_agents(batch, offsets, traj, probabilities);
        }
        let ids = self.check(batch, traj, probabilities)?;
        let mut rows = Rows::default();
        let k = batch.modes;
        for (scene, id) in ids.iter().enumerate() {
            self.new_scenario(&id.scenario_id, "one focal track per scenario")?;
            for mode in 0..k {
                rows.push(batch, traj, scene, mode, probabilities[scene * k + mode]);
            }
        }
        self.write(rows)?;
        self.scenarios += ids.len();
        Ok(())
    }

    /// Appends the scenes of a multi-agent `batch` (one row per agent in its per-agent tensors;
    /// scene s owns agents `agent_offsets[s]..agent_offsets[s + 1]`) as K worlds per scenario
    /// (see the file's header), with `traj` `[A, K, 60, 2]` (agent frame) and per-agent mode
    /// probabilities `probabilities` `[A, K]`. The agents of a scene must share its scenario
    /// and have distinct tracks; a scenario seen in an earlier chunk is an error.
    pub fn append_agents(
        &mut self,
        batch: &SceneBatch,
        agent_offsets: &[usize],
        traj: &[f32],
        probabilities: &[f64],
    ) -> Result<()> {
        let ids = self.check(batch, traj, probabilities)?;
        let bad = |problem: String| Error::Input(format!("agent_offsets: {problem}"));
        let a = ids.len();
        match (agent_offsets.first(), agent_offsets.last()) {
            (Some(0), Some(&last)) if last == a => {}
            _ => {
                return Err(bad(format!(
                    "must run from 0 to the {a} agents of the batch, got {agent_offsets:?}"
                )));
            }
        }
        if let Some(s) = agent_offsets.windows(2).position(|w| w[1] <= w[0]) {
            return Err(bad(format!(
                "scene {s} has no agent (offsets {} then {}); every scene has at least one",
                agent_offsets[s],
                agent_offsets[s + 1]
            )));
        }
        let k = batch.modes;
        // Check every scene before any row is made.
        for (s, w) in agent_offsets.windows(2).enumerate() {
            let scene = &ids[w[0]..w[1]];
            let scenario = &scene[0].scenario_id;
            if let Some(other) = scene.iter().find(|id| id.scenario_id != *scenario) {
                return Err(Error::Input(format!(
                    "scene {s} holds agents of two scenarios ({scenario} and {}); a scene is one \
                     scenario",
                    other.scenario_id
                )));
            }
            for (i, id) in scene.iter().enumerate() {
                if scene[..i].iter().any(|o| o.track_id == id.track_id) {
                    return Err(Error::Input(format!(
                        "scenario {scenario}: track {} is two agents of its scene; a submission \
                         has one trajectory set per track",
                        id.track_id
                    )));
                }
            }
        }
        let mut rows = Rows::default();
        for w in agent_offsets.windows(2) {
            let scenario = &ids[w[0]].scenario_id;
            self.new_scenario(scenario, "one set of worlds per scenario")?;
            let first = &probabilities[w[0] * k..(w[0] + 1) * k];
            let worlds = world_order(first);
            let world_p = world_probabilities(first, &worlds);
            for agent in w[0]..w[1] {
                for (&mode, &p) in worlds.iter().zip(&world_p) {
                    rows.push(batch, traj, agent, mode, p);
                }
            }
        }
        self.write(rows)?;
        self.scenarios += agent_offsets.len() - 1;
        Ok(())
    }

    /// The identities of `batch`, once its sizes agree with the predictions.
    fn check<'b>(
        &self,
        batch: &'b SceneBatch,
        traj: &[f32],
        probabilities: &[f64],
    ) -> Result<&'b [SceneIdentity]> {
        let (a, k, t) = (batch.agent_heading.len(), batch.modes, batch.steps);
        let ids = batch.ids.as_ref().ok_or_else(|| {
            Error::Input(
                "the scene batch has no scene identities (`scene_ids` metadata); make it with \
                 `smartrefine av2` or `train/export_backbone.py`"
                    .into(),
            )
        })?;
        if t != FUTURE_STEPS {
            return Err(Error::Input(format!(
                "the challenge takes {FUTURE_STEPS} future steps, the scene batch has T = {t}"
            )));
        }
        if ids.len() != a || traj.len() != a * k * t * 2 || probabilities.len() != a * k {
            return Err(Error::Input(
                "predictions and scene batch disagree in S, K or T".into(),
            ));
        }
        if let Some(i) = probabilities.iter().position(|p| !p.is_finite()) {
            return Err(Error::Input(format!(
                "mode probability {i} is {}, not a number a submission can hold",
                probabilities[i]
            )));
        }
        Ok(ids)
    }

    /// Notes `scenario` as written; an error when it was.
    fn new_scenario(&mut self, scenario: &str, rule: &str) -> Result<()> {
        if self.seen.insert(scenario.to_string()) {
            return Ok(());
        }
        Err(Error::Input(format!(
            "scenario {scenario} appears twice in the scene batch; a submission has {rule}"
        )))
    }

    /// Writes `rows` as one row group (none when empty).
    fn write(&mut self, rows: Rows) -> Result<()> {
        if rows.xs.iter().chain(&rows.ys).any(|v| !v.is_finite()) {
            return Err(Error::Input(
                "a predicted trajectory has a non-finite point".into(),
            ));
        }
        let n = rows.scenario.len();
        if n > 0 {
            self.row_group(
                &rows.scenario,
                &rows.track,
                &rows.probability,
                &rows.xs,
                &rows.ys,
                FUTURE_STEPS,
            )
            .map_err(encoding)?;
        }
        self.rows += n;
        Ok(())
    }

    /// Closes the file; returns the sink.
    pub fn finish(self) -> Result<W> {
        self.writer.into_inner().map_err(encoding)
    }

    /// One row group of the columns (`xs`, `ys`: `t` values per row).
    fn row_group(
        &mut self,
        scenario: &[ByteArray],
        track: &[ByteArray],
        probability: &[f64],
        xs: &[f64],
        ys: &[f64],
        t: usize,
    ) -> parquet::errors::Result<()> {
        let rows = scenario.len();
        let present = vec![1i16; rows];
        // Every list element is present (definition level 3); a row's first element starts a
        // new list (repetition level 0).
        let element_defs = vec![3i16; rows * t];
        let element_reps: Vec<i16> = (0..rows * t).map(|i| i16::from(i % t != 0)).collect();
        let mut group = self.writer.next_row_group()?;
        let mut column = 0;
        while let Some(mut col) = group.next_column()? {
            match column {
                0 | 1 => {
                    let values = if column == 0 { scenario } else { track };
                    col.typed::<ByteArrayType>()
                        .write_batch(values, Some(&present), None)?;
                }
                2 => {
                    col.typed::<DoubleType>()
                        .write_batch(probability, Some(&present), None)?;
                }
                _ => {
                    let values = if column == 3 { xs } else { ys };
                    col.typed::<DoubleType>().write_batch(
                        values,
                        Some(&element_defs),
                        Some(&element_reps),
                    )?;
                }
            }
            col.close()?;
            column += 1;
        }
        group.close()?;
        Ok(())
    }
}

/// The modes of `probabilities` (one agent's) from the most to the least probable, equal ones
/// in mode order: the worlds of a multi-agent submission.
pub fn world_order(probabilities: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..probabilities.len()).collect();
    order.sort_by(|&a, &b| probabilities[b].total_cmp(&probabilities[a]));
    order
}

/// The probability of each world of `order` (`world_order(probabilities)`): the agent's
/// probability of the world's mode, lowered to one f64 step below the world before it where it
/// is not below it (and that one is positive), so that the av2 API's sort keeps the worlds'
/// order.
pub fn world_probabilities(probabilities: &[f64], order: &[usize]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(order.len());
    for &mode in order {
        let mut p = probabilities[mode];
        if let Some(&before) = out.last()
            && p >= before
            && before > 0.0
        {
            p = before.next_down();
        }
        out.push(p);
    }
    out
}

/// The columns of the rows to write.
#[derive(Default)]
struct Rows {
    scenario: Vec<ByteArray>,
    track: Vec<ByteArray>,
    probability: Vec<f64>,
    xs: Vec<f64>,
    ys: Vec<f64>,
}

impl Rows {
    /// The row of `agent`'s `mode` (world coordinates) with `probability`.
    fn push(
        &mut self,
        batch: &SceneBatch,
        traj: &[f32],
        agent: usize,
        mode: usize,
        probability: f64,
    ) {
        let (k, t) = (batch.modes, batch.steps);
        let Some(id) = batch.ids.as_ref().and_then(|ids| ids.get(agent)) else {
            return;
        };
        let (origin, heading) = (batch.agent_origin[agent], batch.agent_heading[agent]);
        self.scenario.push(ByteArray::from(id.scenario_id.as_str()));
        self.track.push(ByteArray::from(id.track_id.as_str()));
        self.probability.push(probability);
        let base = (agent * k + mode) * t * 2;
        for step in 0..t {
            let p = [traj[base + step * 2], traj[base + step * 2 + 1]];
            let [x, y] = id.agent_to_world(origin, heading, p);
            self.xs.push(x);
            self.ys.push(y);
        }
    }
}

fn encoding(e: parquet::errors::ParquetError) -> Error {
    Error::Input(format!("cannot encode the submission: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worlds_go_by_probability_and_ties_become_strictly_lower() {
        let p = [0.1, 0.3, 0.1, 0.2, 0.3, 0.0];
        let order = world_order(&p);
        assert_eq!(order, [1, 4, 3, 0, 2, 5], "equal ones in mode order");
        let worlds = world_probabilities(&p, &order);
        assert_eq!(worlds[0], 0.3);
        assert_eq!(worlds[1], 0.3f64.next_down());
        assert_eq!((worlds[2], worlds[3]), (0.2, 0.1));
        assert_eq!(worlds[4], 0.1f64.next_down());
        assert_eq!(worlds[5], 0.0);
        assert!(worlds.windows(2).all(|w| w[1] < w[0]));
        assert!((worlds.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        // Zeros stay zeros (no negative probability).
        assert_eq!(
            world_probabilities(&[1.0, 0.0, 0.0], &[0, 1, 2]),
            [1.0, 0.0, 0.0]
        );
    }
}
