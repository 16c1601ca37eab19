//! The scheduler: the paper's adaptive inference (Algorithm 1) over any compute backend, with an
//! optional compute budget per batch.

mod backend;
mod driver;
mod joint;
mod per_scene;
mod policy;

pub use backend::{Backend, Iterated};
pub use driver::refine;
pub use joint::{AgentReduce, DEFAULT_AGENT_REDUCE, check_joint_scenes};
pub(crate) use per_scene::scene_output;
pub use per_scene::{PerSceneBackend, SceneKernel, SceneOutput, SceneStates};
pub use policy::{
    BudgetSplit, DEFAULT_REDUCE, DEFAULT_SPLIT, DEFAULT_STOP, DEFAULT_THRESHOLD, Policy,
    ScoreReduce, StopRule,
};
