//! The scene-batch schema: one table of every tensor a scene-batch file (or an embedder's arrays)
//! may hold, with its dtype, shape rule, what its first dimension counts and whether it is
//! required. Reading, streaming, writing, validation and the Python conversion all go through
//! this table, and `docs/formats.md` is checked against it by a test: a tensor is named here
//! and nowhere else.
//!
//! Sizes: S scenes, A agents (all scenes together; A = S without `agent_offsets`), K modes,
//! T future steps, D embedding width, H history steps, L lane points (all scenes together).

use std::collections::BTreeMap;
use std::fmt;

use crate::tensor_file::TensorProblem;

/// How a tensor's elements are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// 32-bit floats.
    F32,
    /// Offsets: I64 is written; I32 is read too.
    I64,
    /// Unsigned bytes (flags and categories).
    U8,
}

/// What a tensor's first dimension counts, and so which rows a chunk of scenes takes from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Per {
    /// Offsets with one entry per scene and one past the end (`[S + 1]`).
    Batch,
    /// One row per agent.
    Agent,
    /// One row per lane point.
    LanePoint,
}

/// One dimension of a shape rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// S + 1.
    ScenesPlusOne,
    /// A, agents of all scenes together.
    Agents,
    /// K, modes per agent.
    Modes,
    /// T, future steps.
    Steps,
    /// D, embedding width.
    Embed,
    /// H, history steps.
    History,
    /// L, lane points of all scenes together.
    LanePoints,
    /// A literal size (2 for coordinates).
    Fixed(usize),
}

/// What the values of a tensor must satisfy (beyond its shape).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Values {
    /// Finite floats.
    Finite,
    /// Finite floats where `gt_valid` marks a step valid (any value elsewhere).
    FiniteWhereValid,
    /// Finite, non-negative floats.
    NonNegative,
    /// Integers from 0 to the given maximum.
    Flag(u8),
    /// Offsets from 0 to the count of the rows they index, never decreasing.
    Offsets(Per),
    /// Offsets as above, strictly increasing: no scene is without such a row.
    StrictOffsets(Per),
}

/// One tensor of the scene-batch layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TensorSpec {
    /// The tensor's name in files and arrays.
    pub name: &'static str,
    /// How its elements are stored.
    pub dtype: Dtype,
    /// Its shape rule, one `Dim` per dimension.
    pub shape: &'static [Dim],
    /// What its first dimension counts.
    pub per: Per,
    /// Whether every scene batch must have it.
    pub required: bool,
    /// What its values must satisfy.
    pub values: Values,
    /// One line for the format table.
    pub doc: &'static str,
}

use Dim::{Agents as A, Embed as D, History as H, LanePoints as L, Modes as K, Steps as T};
const TWO: Dim = Dim::Fixed(2);
const S1: Dim = Dim::ScenesPlusOne;

/// The `traj` tensor's name: `[A, K, T, 2]` proposals, agent frame.
pub const TRAJ: &str = "traj";
/// The `embed` tensor's name: `[A, K, D]` backbone embeddings.
pub const EMBED: &str = "embed";
/// The `agent_origin` tensor's name: `[A, 2]` agent position now, scene frame.
pub const AGENT_ORIGIN: &str = "agent_origin";
/// The `agent_heading` tensor's name: `[A]` agent heading now (rad), scene frame.
pub const AGENT_HEADING: &str = "agent_heading";
/// The `prob` tensor's name: `[A, K]` backbone mode probabilities.
pub const PROB: &str = "prob";
/// The `gt` tensor's name: `[A, T, 2]` ground-truth future, agent frame.
pub const GT: &str = "gt";
/// The `gt_valid` tensor's name: `[A, T]` 1 where `gt` is observed.
pub const GT_VALID: &str = "gt_valid";
/// The `history` tensor's name: `[A, H, 2]` observed past, agent frame.
pub const HISTORY: &str = "history";
/// The `lane_positions` tensor's name: `[L, 2]` lane points, scene frame.
pub const LANE_POSITIONS: &str = "lane_positions";
/// The `lane_vectors` tensor's name: `[L, 2]` next point minus this point.
pub const LANE_VECTORS: &str = "lane_vectors";
/// The `lane_is_intersection` tensor's name: `[L]` 0 or 1.
pub const LANE_IS_INTERSECTION: &str = "lane_is_intersection";
/// The `lane_turn_direction` tensor's name: `[L]` 0 none, 1 left, 2 right.
pub const LANE_TURN_DIRECTION: &str = "lane_turn_direction";
/// The `lane_traffic_control` tensor's name: `[L]` 0 or 1.
pub const LANE_TRAFFIC_CONTROL: &str = "lane_traffic_control";
/// The `lane_offsets` tensor's name: `[S + 1]` each scene's lane points.
pub const LANE_OFFSETS: &str = "lane_offsets";
/// The `agent_offsets` tensor's name: `[S + 1]` each scene's agents.
pub const AGENT_OFFSETS: &str = "agent_offsets";

const fn spec(
    name: &'static str,
    dtype: Dtype,
    shape: &'static [Dim],
    per: Per,
    required: bool,
    values: Values,
    doc: &'static str,
) -> TensorSpec {
    TensorSpec {
        name,
        dtype,
        shape,
        per,
        required,
        values,
        doc,
    }
}

/// Every tensor of a scene batch, in file order. Sizes are bound from the first tensor (in this
/// order) that has them, except S, which `agent_offsets` gives (A without it).
pub const SCHEMA: &[TensorSpec] = &[
    spec(
        TRAJ,
        Dtype::F32,
        &[A, K, T, TWO],
        Per::Agent,
        true,
        Values::Finite,
        "the backbone's K proposals of each agent, agent frame",
    ),
    spec(
        EMBED,
        Dtype::F32,
        &[A, K, D],
        Per::Agent,
        true,
        Values::Finite,
        "the backbone's per-mode embeddings",
    ),
    spec(
        AGENT_ORIGIN,
        Dtype::F32,
        &[A, TWO],
        Per::Agent,
        true,
        Values::Finite,
        "the agent's position now, scene frame",
    ),
    spec(
        AGENT_HEADING,
        Dtype::F32,
        &[A],
        Per::Agent,
        true,
        Values::Finite,
        "the agent's heading now (rad), scene frame",
    ),
    spec(
        LANE_POSITIONS,
        Dtype::F32,
        &[L, TWO],
        Per::LanePoint,
        true,
        Values::Finite,
        "lane centerline points of every scene, scene frame",
    ),
    spec(
        LANE_VECTORS,
        Dtype::F32,
        &[L, TWO],
        Per::LanePoint,
        true,
        Values::Finite,
        "next point minus this point",
    ),
    spec(
        LANE_IS_INTERSECTION,
        Dtype::U8,
        &[L],
        Per::LanePoint,
        true,
        Values::Flag(1),
        "0 or 1",
    ),
    spec(
        LANE_TURN_DIRECTION,
        Dtype::U8,
        &[L],
        Per::LanePoint,
        true,
        Values::Flag(2),
        "0 none, 1 left, 2 right",
    ),
    spec(
        LANE_TRAFFIC_CONTROL,
        Dtype::U8,
        &[L],
        Per::LanePoint,
        true,
        Values::Flag(1),
        "0 or 1",
    ),
    spec(
        LANE_OFFSETS,
        Dtype::I64,
        &[S1],
        Per::Batch,
        true,
        Values::Offsets(Per::LanePoint),
        "scene s owns lane points lane_offsets[s]..lane_offsets[s + 1]",
    ),
    spec(
        AGENT_OFFSETS,
        Dtype::I64,
        &[S1],
        Per::Batch,
        false,
        Values::StrictOffsets(Per::Agent),
        "scene s owns agents agent_offsets[s]..agent_offsets[s + 1]; absent: one agent per scene",
    ),
    spec(
        GT,
        Dtype::F32,
        &[A, T, TWO],
        Per::Agent,
        false,
        Values::FiniteWhereValid,
        "ground-truth future, agent frame",
    ),
    spec(
        GT_VALID,
        Dtype::U8,
        &[A, T],
        Per::Agent,
        false,
        Values::Flag(1),
        "1 where gt holds a real observation (needs gt)",
    ),
    spec(
        PROB,
        Dtype::F32,
        &[A, K],
        Per::Agent,
        false,
        Values::NonNegative,
        "the backbone's mode probabilities",
    ),
    spec(
        HISTORY,
        Dtype::F32,
        &[A, H, TWO],
        Per::Agent,
        false,
        Values::Finite,
        "the observed past, agent frame, the last step now (not read by refinement)",
    ),
];

/// The spec of the tensor `name`, if the layout has one.
pub fn spec_of(name: &str) -> Option<&'static TensorSpec> {
    SCHEMA.iter().find(|s| s.name == name)
}

/// The sizes a batch's tensors agree on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sizes {
    /// S, scenes.
    pub scenes: usize,
    /// A, agents of all scenes together.
    pub agents: usize,
    /// K, modes per agent.
    pub modes: usize,
    /// T, future steps.
    pub steps: usize,
    /// D, embedding width.
    pub embed: usize,
    /// H, when the batch has a history.
    pub history: Option<usize>,
    /// L, lane points of all scenes together.
    pub lane_points: usize,
}

impl Sizes {
    /// The value of `dim`, when known.
    pub fn get(&self, dim: Dim) -> Option<usize> {
        match dim {
            Dim::ScenesPlusOne => Some(self.scenes + 1),
            Dim::Agents => Some(self.agents),
            Dim::Modes => Some(self.modes),
            Dim::Steps => Some(self.steps),
            Dim::Embed => Some(self.embed),
            Dim::History => self.history,
            Dim::LanePoints => Some(self.lane_points),
            Dim::Fixed(n) => Some(n),
        }
    }

    /// The shape of `spec` at these sizes (H = 0 when unknown).
    pub fn shape(&self, spec: &TensorSpec) -> Vec<usize> {
        spec.shape
            .iter()
            .map(|&d| self.get(d).unwrap_or(0))
            .collect()
    }

    /// The rows of a tensor whose first dimension counts `per`.
    pub fn rows(&self, per: Per) -> usize {
        match per {
            Per::Batch => self.scenes + 1,
            Per::Agent => self.agents,
            Per::LanePoint => self.lane_points,
        }
    }
}

/// Binds the sizes from the shapes of the tensors present (`shapes`: name -> shape) and checks
/// every shape and presence against the table; the first problem names its tensor.
pub fn bind_sizes(shapes: &BTreeMap<&str, Vec<usize>>) -> Result<Sizes, TensorProblem> {
    for spec in SCHEMA {
        if spec.required && !shapes.contains_key(spec.name) {
            return Err(TensorProblem::new(spec.name, "missing"));
        }
    }
    let mut bound: [Option<usize>; 6] = [None; 6];
    let slot = |d: Dim| match d {
        Dim::Agents => Some(0),
        Dim::Modes => Some(1),
        Dim::Steps => Some(2),
        Dim::Embed => Some(3),
        Dim::History => Some(4),
        Dim::LanePoints => Some(5),
        Dim::ScenesPlusOne | Dim::Fixed(_) => None,
    };
    // S from `agent_offsets`, else one scene per agent (bound once A is).
    let scenes_from_offsets = shapes
        .get(AGENT_OFFSETS)
        .and_then(|s| s.first().copied())
        .map(|n| n.saturating_sub(1));
    for spec in SCHEMA {
        let Some(shape) = shapes.get(spec.name) else {
            continue;
        };
        let mismatch = |bound: &[Option<usize>; 6]| {
            let sizes = sizes_of(bound, scenes_from_offsets);
            TensorProblem::new(
                spec.name,
                format!(
                    "shape {shape:?}, expected {}",
                    shape_text(spec, &sizes, bound)
                ),
            )
        };
        if shape.len() != spec.shape.len() {
            return Err(mismatch(&bound));
        }
        for (&n, &dim) in shape.iter().zip(spec.shape) {
            match (dim, slot(dim)) {
                (Dim::Fixed(want), _) if n != want => return Err(mismatch(&bound)),
                (Dim::ScenesPlusOne, _) => {
                    let scenes = scenes_from_offsets.or(bound[0]);
                    if n == 0 || scenes.is_some_and(|s| s + 1 != n) {
                        return Err(mismatch(&bound));
                    }
                }
                (_, Some(i)) => match bound[i] {
                    None => bound[i] = Some(n),
                    Some(b) if b != n => return Err(mismatch(&bound)),
                    Some(_) => {}
                },
                _ => {}
            }
        }
    }
    Ok(sizes_of(&bound, scenes_from_offsets))
}

fn sizes_of(bound: &[Option<usize>; 6], scenes: Option<usize>) -> Sizes {
    let agents = bound[0].unwrap_or(0);
    Sizes {
        scenes: scenes.unwrap_or(agents),
        agents,
        modes: bound[1].unwrap_or(0),
        steps: bound[2].unwrap_or(0),
        embed: bound[3].unwrap_or(0),
        history: bound[4],
        lane_points: bound[5].unwrap_or(0),
    }
}

/// `[3, 6, 30, 2]` where the sizes are known, the letters where not (`[A, K, T, 2]`).
fn shape_text(spec: &TensorSpec, sizes: &Sizes, bound: &[Option<usize>; 6]) -> String {
    let known = |i: usize| bound[i].is_some();
    let parts: Vec<String> = spec
        .shape
        .iter()
        .map(|&d| match d {
            Dim::Fixed(n) => n.to_string(),
            Dim::ScenesPlusOne if sizes.agents > 0 || sizes.scenes > 0 => {
                (sizes.scenes + 1).to_string()
            }
            Dim::Agents if known(0) => sizes.agents.to_string(),
            Dim::Modes if known(1) => sizes.modes.to_string(),
            Dim::Steps if known(2) => sizes.steps.to_string(),
            Dim::Embed if known(3) => sizes.embed.to_string(),
            Dim::History if known(4) => sizes.history.unwrap_or(0).to_string(),
            Dim::LanePoints if known(5) => sizes.lane_points.to_string(),
            other => other.to_string(),
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Dim::ScenesPlusOne => f.write_str("S + 1"),
            Dim::Agents => f.write_str("A"),
            Dim::Modes => f.write_str("K"),
            Dim::Steps => f.write_str("T"),
            Dim::Embed => f.write_str("D"),
            Dim::History => f.write_str("H"),
            Dim::LanePoints => f.write_str("L"),
            Dim::Fixed(n) => write!(f, "{n}"),
        }
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Dtype::F32 => "F32",
            Dtype::I64 => "I64",
            Dtype::U8 => "U8",
        })
    }
}

impl fmt::Display for Per {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Per::Batch => "batch",
            Per::Agent => "agent",
            Per::LanePoint => "lane point",
        })
    }
}

/// The shape rule as the format table writes it: `[A, K, T, 2]`.
pub fn shape_rule(spec: &TensorSpec) -> String {
    let parts: Vec<String> = spec.shape.iter().map(ToString::to_string).collect();
    format!("[{}]", parts.join(", "))
}

/// The format table (markdown), one row per tensor, as `docs/formats.md` holds it.
pub fn format_table() -> String {
    let mut out =
        String::from("| tensor | dtype | shape | per | required |\n|---|---|---|---|---|\n");
    for spec in SCHEMA {
        out.push_str(&format!(
            "| `{}` | {} | `{}` | {} | {} |\n",
            spec.name,
            spec.dtype,
            shape_rule(spec),
            spec.per,
            if spec.required { "yes" } else { "no" }
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_agent_shapes() -> BTreeMap<&'static str, Vec<usize>> {
        BTreeMap::from([
            (TRAJ, vec![3, 6, 30, 2]),
            (EMBED, vec![3, 6, 128]),
            (AGENT_ORIGIN, vec![3, 2]),
            (AGENT_HEADING, vec![3]),
            (LANE_POSITIONS, vec![40, 2]),
            (LANE_VECTORS, vec![40, 2]),
            (LANE_IS_INTERSECTION, vec![40]),
            (LANE_TURN_DIRECTION, vec![40]),
            (LANE_TRAFFIC_CONTROL, vec![40]),
            (LANE_OFFSETS, vec![4]),
        ])
    }

    #[test]
    fn sizes_are_bound_from_the_table() {
        let sizes = bind_sizes(&one_agent_shapes()).unwrap();
        assert_eq!((sizes.scenes, sizes.agents, sizes.modes), (3, 3, 6));
        assert_eq!((sizes.steps, sizes.embed, sizes.lane_points), (30, 128, 40));
        let mut multi = one_agent_shapes();
        multi.insert(AGENT_OFFSETS, vec![3]);
        multi.insert(LANE_OFFSETS, vec![3]);
        let sizes = bind_sizes(&multi).unwrap();
        assert_eq!((sizes.scenes, sizes.agents), (2, 3));
    }

    #[test]
    fn a_wrong_or_missing_tensor_is_named() {
        let mut shapes = one_agent_shapes();
        shapes.insert(EMBED, vec![3, 5, 128]);
        let p = bind_sizes(&shapes).unwrap_err();
        assert_eq!(p.tensor, EMBED);
        assert!(p.problem.contains("expected [3, 6, D]"), "{}", p.problem);
        let mut shapes = one_agent_shapes();
        shapes.remove(LANE_VECTORS);
        assert_eq!(bind_sizes(&shapes).unwrap_err().tensor, LANE_VECTORS);
        let mut shapes = one_agent_shapes();
        shapes.insert(AGENT_OFFSETS, vec![3]);
        let p = bind_sizes(&shapes).unwrap_err();
        assert_eq!(
            p.tensor, LANE_OFFSETS,
            "lane offsets of 3 scenes, agents of 2"
        );
    }

    #[test]
    fn names_are_unique_and_the_table_lists_them_all() {
        let table = format_table();
        for (i, spec) in SCHEMA.iter().enumerate() {
            assert!(SCHEMA[..i].iter().all(|s| s.name != spec.name));
            assert!(table.contains(&format!("`{}`", spec.name)));
        }
    }
}
