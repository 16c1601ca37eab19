//! The scheduler: the paper's adaptive inference (Algorithm 1) over any compute backend, with an
//! optional compute budget per batch.

/// `FromStr` and `Display` for a choice (an enum with `ALL` and `name()`): exactly the names
/// parse, anything else is a `ParseError` saying what was expected.
macro_rules! named_choice {
    ($choice:ty, $what:literal, $expected:literal) => {
        impl std::str::FromStr for $choice {
            type Err = crate::error::ParseError;
            fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
                Self::ALL
                    .into_iter()
                    .find(|c| c.name() == s)
                    .ok_or_else(|| crate::error::ParseError {
                        what: $what,
                        got: s.to_string(),
                        expected: $expected,
                    })
            }
        }

        impl std::fmt::Display for $choice {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

mod backend;
mod driver;
mod joint;
mod per_scene;
mod policy;
mod pool;
mod rounds;

pub use backend::{Backend, Iterated, PoolPart};
pub use driver::refine;
pub use joint::{AgentReduce, DEFAULT_AGENT_REDUCE, check_joint_scenes};
pub(crate) use per_scene::scene_output;
pub use per_scene::{PerSceneBackend, SceneKernel, SceneOutput, SceneStates};
pub use policy::{
    BudgetSplit, DEFAULT_REDUCE, DEFAULT_SPLIT, DEFAULT_STOP, DEFAULT_THRESHOLD, Policy,
    ScoreReduce, StopRule,
};
pub use pool::{PoolStats, Pooling, StepRow, refine_pooled};
