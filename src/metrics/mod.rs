//! Motion-forecasting accuracy: the per-agent metrics (`per_agent`: minADE, minFDE, MR,
//! brier-minFDE and smoothness, each agent on its own, averaged over agents) and the joint ones
//! of the Argoverse 2 multi-agent track (`joint`: avgMinFDE, avgMinADE, actorMR, avgBrierMinFDE
//! and the actor collision rate over worlds, world k being every agent's mode k).

pub mod joint;
pub mod per_agent;

pub use joint::{JointInput, JointMetrics, JointSum, SceneJoint, evaluate_joint, scene_joint};
pub use per_agent::*;
