//! The scene batch: S scenes, each with A_s >= 1 agents (one without `agent_offsets`), every
//! agent's K proposals and embeddings, and every scene's lane points (the map, stored once per
//! scene) concatenated. Its tensors are those of the schema (`schema.rs`); `validate` checks
//! every size and value against it, and every compute path refines a batch only once it has
//! passed, so compute paths can trust every index and every number in it.

use std::collections::BTreeMap;
use std::ops::Range;

use super::identity::{SceneIdentity, check_ids};
use super::schema::{self, Per, SCHEMA, Sizes, TensorSpec, Values};
use crate::model::ModelConfig;
use crate::tensor_file::TensorProblem;

/// Lane centerline points of all scenes, in each scene's frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LanePoints {
    /// Point positions (metres), each in its scene's frame.
    pub positions: Vec<[f32; 2]>,
    /// Next point minus this point.
    pub vectors: Vec<[f32; 2]>,
    /// 0 or 1.
    pub is_intersection: Vec<u8>,
    /// 0 none, 1 left, 2 right.
    pub turn_direction: Vec<u8>,
    /// 0 or 1.
    pub traffic_control: Vec<u8>,
}

impl LanePoints {
    /// The number of lane points (L).
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there are no lane points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Appends the points of `range` from `other`.
    pub fn extend_from(&mut self, other: &LanePoints, range: Range<usize>) {
        self.positions
            .extend_from_slice(&other.positions[range.clone()]);
        self.vectors
            .extend_from_slice(&other.vectors[range.clone()]);
        self.is_intersection
            .extend_from_slice(&other.is_intersection[range.clone()]);
        self.turn_direction
            .extend_from_slice(&other.turn_direction[range.clone()]);
        self.traffic_control
            .extend_from_slice(&other.traffic_control[range]);
    }
}

/// The elements of one schema tensor as a batch holds them.
#[derive(Debug, Clone, Copy)]
pub enum Column<'a> {
    /// A float tensor.
    F32(&'a [f32]),
    /// A flag or category tensor.
    U8(&'a [u8]),
    /// An offsets tensor (`lane_offsets`, `agent_offsets`).
    Offsets(&'a [usize]),
}

impl Column<'_> {
    /// The number of elements.
    pub fn len(&self) -> usize {
        match self {
            Column::F32(v) => v.len(),
            Column::U8(v) => v.len(),
            Column::Offsets(v) => v.len(),
        }
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A batch of scenes as the engine consumes it (layout: the schema, `docs/formats.md`). Rows of
/// the per-agent tensors are agents: agent `a` belongs to scene `scene_of(a)` and retrieves from
/// that scene's lane points.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneBatch {
    /// K proposals per agent.
    pub modes: usize,
    /// T future steps per proposal.
    pub steps: usize,
    /// D, width of the backbone embedding.
    pub embed_dim: usize,
    /// `[A, K, T, 2]` proposals, agent frame.
    pub traj: Vec<f32>,
    /// `[A, K, D]` backbone embeddings.
    pub embed: Vec<f32>,
    /// `[A]` agent position now, scene frame.
    pub agent_origin: Vec<[f32; 2]>,
    /// `[A]` agent heading now (rad), scene frame.
    pub agent_heading: Vec<f32>,
    /// Lane points of every scene, each in its scene's frame (see `lane_offsets`).
    pub lanes: LanePoints,
    /// `[S + 1]`: scene s owns lane points `lane_offsets[s]..lane_offsets[s + 1]`.
    pub lane_offsets: Vec<usize>,
    /// Optional `[S + 1]`: scene s owns agents `agent_offsets[s]..agent_offsets[s + 1]`; absent,
    /// every scene has one agent (A = S).
    pub agent_offsets: Option<Vec<usize>>,
    /// Optional `[A, T, 2]` ground-truth future, agent frame.
    pub gt: Option<Vec<f32>>,
    /// Optional `[A, T]` 1 where `gt` holds a real observation.
    pub gt_valid: Option<Vec<u8>>,
    /// Optional `[A, K]` backbone mode probabilities.
    pub prob: Option<Vec<f32>>,
    /// Optional `[A, H, 2]` the agent's observed past, agent frame, the last step now (for
    /// drawing and for re-running a backbone; refinement does not read it).
    pub history: Option<Vec<f32>>,
    /// Optional `[A]` which dataset scenario and track each agent is, and its scene's world
    /// offset (file metadata `scene_ids`).
    pub ids: Option<Vec<SceneIdentity>>,
    /// Free-form key/value metadata carried through files (provenance); the same for every
    /// scene of the batch.
    pub metadata: BTreeMap<String, String>,
}

impl SceneBatch {
    /// An empty batch of the given sizes.
    pub fn empty(modes: usize, steps: usize, embed_dim: usize) -> Self {
        Self {
            modes,
            steps,
            embed_dim,
            lane_offsets: vec![0],
            ..Self::default()
        }
    }

    /// A, the agents of every scene together (the rows of the per-agent tensors).
    pub fn agents(&self) -> usize {
        self.agent_heading.len()
    }

    /// S, the scenes.
    pub fn scenes(&self) -> usize {
        match &self.agent_offsets {
            Some(offsets) => offsets.len().saturating_sub(1),
            None => self.agents(),
        }
    }

    /// Whether some scene may hold more than one agent (the batch has `agent_offsets`).
    pub fn is_multi_agent(&self) -> bool {
        self.agent_offsets.is_some()
    }

    /// The agents of scene `s`.
    pub fn agent_range(&self, s: usize) -> Range<usize> {
        match &self.agent_offsets {
            Some(offsets) => offsets[s]..offsets[s + 1],
            None => s..s + 1,
        }
    }

    /// The scene agent `a` belongs to.
    pub fn scene_of(&self, a: usize) -> usize {
        match &self.agent_offsets {
            // The last scene whose first agent is at most `a` (scenes are never empty).
            Some(offsets) => offsets.partition_point(|&o| o <= a).saturating_sub(1),
            None => a,
        }
    }

    /// Lane points of scene `s`.
    pub fn lane_range(&self, s: usize) -> Range<usize> {
        self.lane_offsets[s]..self.lane_offsets[s + 1]
    }

    /// Lane points of the scene agent `a` belongs to.
    pub fn agent_lanes(&self, a: usize) -> Range<usize> {
        self.lane_range(self.scene_of(a))
    }

    /// `[K, T, 2]` proposals of agent `a`.
    pub fn traj_of(&self, a: usize) -> &[f32] {
        let n = self.modes * self.steps * 2;
        &self.traj[a * n..(a + 1) * n]
    }

    /// `[K, D]` embeddings of agent `a`.
    pub fn embed_of(&self, a: usize) -> &[f32] {
        let n = self.modes * self.embed_dim;
        &self.embed[a * n..(a + 1) * n]
    }

    /// H, the history steps per agent, when the batch has a history.
    pub fn history_steps(&self) -> Option<usize> {
        let history = self.history.as_ref()?;
        Some(history.len() / (2 * self.agents()).max(1))
    }

    /// The sizes of the batch as its fields give them.
    pub fn sizes(&self) -> Sizes {
        Sizes {
            scenes: self.scenes(),
            agents: self.agents(),
            modes: self.modes,
            steps: self.steps,
            embed: self.embed_dim,
            history: self.history_steps(),
            lane_points: self.lanes.len(),
        }
    }

    /// The elements of the schema tensor `name`, when the batch has it.
    pub fn column(&self, name: &str) -> Option<Column<'_>> {
        let lanes = &self.lanes;
        Some(match name {
            schema::TRAJ => Column::F32(&self.traj),
            schema::EMBED => Column::F32(&self.embed),
            schema::AGENT_ORIGIN => Column::F32(self.agent_origin.as_flattened()),
            schema::AGENT_HEADING => Column::F32(&self.agent_heading),
            schema::LANE_POSITIONS => Column::F32(lanes.positions.as_flattened()),
            schema::LANE_VECTORS => Column::F32(lanes.vectors.as_flattened()),
            schema::LANE_IS_INTERSECTION => Column::U8(&lanes.is_intersection),
            schema::LANE_TURN_DIRECTION => Column::U8(&lanes.turn_direction),
            schema::LANE_TRAFFIC_CONTROL => Column::U8(&lanes.traffic_control),
            schema::LANE_OFFSETS => Column::Offsets(&self.lane_offsets),
            schema::AGENT_OFFSETS => Column::Offsets(self.agent_offsets.as_deref()?),
            schema::GT => Column::F32(self.gt.as_deref()?),
            schema::GT_VALID => Column::U8(self.gt_valid.as_deref()?),
            schema::PROB => Column::F32(self.prob.as_deref()?),
            schema::HISTORY => Column::F32(self.history.as_deref()?),
            _ => return None,
        })
    }

    /// Every schema tensor the batch has, with its shape, in file order.
    pub fn columns(&self) -> Vec<(&'static TensorSpec, Vec<usize>, Column<'_>)> {
        let sizes = self.sizes();
        SCHEMA
            .iter()
            .filter_map(|spec| Some((spec, sizes.shape(spec), self.column(spec.name)?)))
            .collect()
    }

    /// Checks every size and value against the schema; the first problem found names its
    /// tensor.
    pub fn validate(&self) -> Result<(), TensorProblem> {
        let sizes = self.sizes();
        let (k, t) = (self.modes, self.steps);
        if k == 0 || t == 0 {
            return Err(TensorProblem::new(
                schema::TRAJ,
                format!("K = {k} modes and T = {t} steps must be positive"),
            ));
        }
        if let Some(history) = &self.history {
            let a = sizes.agents;
            if history.len() % (2 * a.max(1)) != 0 || (a == 0 && !history.is_empty()) {
                let problem = format!("{} elements, not [{a}, H, 2]", history.len());
                return Err(TensorProblem::new(schema::HISTORY, problem));
            }
        }
        for spec in SCHEMA {
            let Some(column) = self.column(spec.name) else {
                if spec.required {
                    return Err(TensorProblem::new(spec.name, "missing"));
                }
                continue;
            };
            let shape = sizes.shape(spec);
            let want: usize = shape.iter().product();
            if column.len() != want {
                let rule = schema::shape_rule(spec);
                let problem = format!("{} elements, expected {rule} = {shape:?}", column.len());
                return Err(TensorProblem::new(spec.name, problem));
            }
        }
        if self.gt_valid.is_some() && self.gt.is_none() {
            return Err(TensorProblem::new(schema::GT_VALID, "present without `gt`"));
        }
        if let Some(ids) = &self.ids {
            check_ids(ids, sizes.agents)?;
        }
        for spec in SCHEMA {
            if let Some(column) = self.column(spec.name) {
                self.check_values(spec, column, &sizes)?;
            }
        }
        Ok(())
    }

    fn check_values(
        &self,
        spec: &TensorSpec,
        column: Column<'_>,
        sizes: &Sizes,
    ) -> Result<(), TensorProblem> {
        let name = spec.name;
        match (spec.values, column) {
            (Values::Finite, Column::F32(v)) => finite(name, v),
            (Values::FiniteWhereValid, Column::F32(v)) => match &self.gt_valid {
                None => finite(name, v),
                Some(valid) => {
                    let bad = (0..v.len()).find(|&i| valid[i / 2] == 1 && !v[i].is_finite());
                    match bad {
                        None => Ok(()),
                        Some(i) => Err(TensorProblem::new(
                            name,
                            format!(
                                "element {i} is {} at a valid step; values must be finite",
                                v[i]
                            ),
                        )),
                    }
                }
            },
            (Values::NonNegative, Column::F32(v)) => {
                match v.iter().position(|p| !(p.is_finite() && *p >= 0.0)) {
                    None => Ok(()),
                    Some(i) => Err(TensorProblem::new(
                        name,
                        format!("element {i} is {}, expected >= 0", v[i]),
                    )),
                }
            }
            (Values::Flag(max), Column::U8(v)) => at_most(name, v, max),
            (Values::Offsets(of), Column::Offsets(v)) => {
                check_offsets(name, v, sizes.rows(of), of, false)
            }
            (Values::StrictOffsets(of), Column::Offsets(v)) => {
                check_offsets(name, v, sizes.rows(of), of, true)
            }
            _ => Ok(()),
        }
    }

    /// Checks that the batch fits a model: T and D must agree, and K too when the weights say
    /// which K they were trained for.
    pub fn check_model(&self, config: &ModelConfig) -> Result<(), TensorProblem> {
        if let Some(k) = config.num_modes.filter(|&k| k != self.modes) {
            let problem = format!(
                "K = {} modes, but the weights were trained for K = {k}",
                self.modes
            );
            return Err(TensorProblem::new(schema::TRAJ, problem));
        }
        if self.steps != config.future_steps {
            let problem = format!(
                "T = {} future steps, but the weights were trained for T = {}",
                self.steps, config.future_steps
            );
            return Err(TensorProblem::new(schema::TRAJ, problem));
        }
        if self.embed_dim != config.embed_dim {
            let problem = format!(
                "D = {}, but the weights expect embeddings of D = {}",
                self.embed_dim, config.embed_dim
            );
            return Err(TensorProblem::new(schema::EMBED, problem));
        }
        Ok(())
    }

    /// A new batch holding the scenes `selected` (each with all its agents and its lane points),
    /// in that order. A multi-agent batch stays one; a one-agent batch stays without
    /// `agent_offsets`.
    pub fn select(&self, selected: &[usize]) -> SceneBatch {
        let agents: Vec<usize> = selected.iter().flat_map(|&s| self.agent_range(s)).collect();
        let (k, t, d) = (self.modes, self.steps, self.embed_dim);
        let pick = |data: &[f32], per: usize| -> Vec<f32> {
            agents
                .iter()
                .flat_map(|&a| data[a * per..(a + 1) * per].iter().copied())
                .collect()
        };
        let mut out = SceneBatch::empty(k, t, d);
        out.traj = pick(&self.traj, k * t * 2);
        out.embed = pick(&self.embed, k * d);
        out.agent_origin = agents.iter().map(|&a| self.agent_origin[a]).collect();
        out.agent_heading = agents.iter().map(|&a| self.agent_heading[a]).collect();
        for &s in selected {
            out.lanes.extend_from(&self.lanes, self.lane_range(s));
            out.lane_offsets.push(out.lanes.len());
        }
        if self.agent_offsets.is_some() {
            let mut offsets = vec![0];
            for &s in selected {
                offsets.push(offsets[offsets.len() - 1] + self.agent_range(s).len());
            }
            out.agent_offsets = Some(offsets);
        }
        out.gt = self.gt.as_deref().map(|gt| pick(gt, t * 2));
        out.gt_valid = self.gt_valid.as_deref().map(|v| {
            agents
                .iter()
                .flat_map(|&a| v[a * t..(a + 1) * t].iter().copied())
                .collect()
        });
        out.prob = self.prob.as_deref().map(|p| pick(p, k));
        if let (Some(history), Some(h)) = (&self.history, self.history_steps()) {
            out.history = Some(pick(history, h * 2));
        }
        out.ids = self
            .ids
            .as_ref()
            .map(|ids| agents.iter().map(|&a| ids[a].clone()).collect());
        out.metadata = self.metadata.clone();
        out
    }

    /// Every agent of the batch as a one-agent scene with its scene's lane points (the map
    /// copied once per agent): what a multi-agent batch means, agent by agent.
    pub fn one_agent_scenes(&self) -> SceneBatch {
        let mut out = SceneBatch {
            agent_offsets: None,
            lanes: LanePoints::default(),
            lane_offsets: vec![0],
            ..self.clone()
        };
        for a in 0..self.agents() {
            out.lanes.extend_from(&self.lanes, self.agent_lanes(a));
            out.lane_offsets.push(out.lanes.len());
        }
        out
    }
}

/// Checks `offsets` into `count` rows: they start at 0, never decrease (with `strict`, always
/// increase) and end at `count`.
pub(super) fn check_offsets(
    name: &str,
    offsets: &[usize],
    count: usize,
    of: Per,
    strict: bool,
) -> Result<(), TensorProblem> {
    let rows = match of {
        Per::LanePoint => format!("L = {count} lane points"),
        Per::Agent => format!("A = {count} agents"),
        Per::Batch => format!("{count} rows"),
    };
    let letter = match of {
        Per::LanePoint => "L",
        Per::Agent => "A",
        Per::Batch => "S",
    };
    if offsets.first() != Some(&0) {
        return Err(TensorProblem::new(
            name,
            format!("starts at {:?}, expected 0", offsets.first()),
        ));
    }
    if let Some(i) = offsets.windows(2).position(|w| w[1] < w[0]) {
        let problem = format!(
            "decreases at index {}: {} after {}",
            i + 1,
            offsets[i + 1],
            offsets[i]
        );
        return Err(TensorProblem::new(name, problem));
    }
    if strict {
        if let Some(i) = offsets.windows(2).position(|w| w[1] == w[0]) {
            let problem = format!("scene {i} has no agent (offset {} repeats)", offsets[i]);
            return Err(TensorProblem::new(name, problem));
        }
    }
    if let Some(i) = offsets.iter().position(|&o| o > count) {
        return Err(TensorProblem::new(
            name,
            format!("index {i} is {}, past {letter} = {count}", offsets[i]),
        ));
    }
    if offsets.last() != Some(&count) {
        let problem = format!("ends at {:?}, but there are {rows}", offsets.last());
        return Err(TensorProblem::new(name, problem));
    }
    Ok(())
}

fn finite(name: &str, values: &[f32]) -> Result<(), TensorProblem> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(TensorProblem::new(
            name,
            format!("element {i} is {}; values must be finite", values[i]),
        )),
    }
}

fn at_most(name: &str, values: &[u8], max: u8) -> Result<(), TensorProblem> {
    match values.iter().position(|&v| v > max) {
        None => Ok(()),
        Some(i) => Err(TensorProblem::new(
            name,
            format!("element {i} is {}, must be at most {max}", values[i]),
        )),
    }
}
