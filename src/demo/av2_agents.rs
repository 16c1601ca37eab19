//! `demo --av2 DIR --agents scored`: real Argoverse 2 scenarios with every scored agent (the focal
//! track and each scored track valid at the present, `data::av2::scored_scene`) over the
//! scenario's one map, refined agent by agent as the synthetic multi-agent demo refines them
//! (`agents::refine_agents`: per-agent and joint metrics, the actor collision rate, agents/s),
//! each scenario drawn in its scene frame with every agent's history, ground truth and modes.

use std::path::PathBuf;

use super::agents::{AgentsReport, Pictures, refine_agents};
use super::av2::{check_av2_weights, file_safe};
use crate::data::av2::{Av2Error, av2_scored_batch, load_all_scored, scenario_dirs};
use crate::engine::{Device, Engine};
use crate::error::{Error, Result};
use crate::model::Weights;

/// What `demo --av2 DIR --agents scored` runs.
#[derive(Debug, Clone)]
pub struct Av2AgentsOptions {
    /// A scenario folder, or a folder of scenario folders.
    pub input: PathBuf,
    /// The built-in backbone that proposes, for every agent on its own lane graph.
    pub backbone: crate::data::backbone::Backbone,
    pub weights: PathBuf,
    pub device: Device,
    pub out_dir: PathBuf,
}

/// One scenario's account.
#[derive(Debug, Clone)]
pub struct Av2AgentsScene {
    pub scenario_id: String,
    pub city: String,
    /// Its agents' object types, the focal track first.
    pub object_types: Vec<String>,
    /// Agents with a future to score against.
    pub with_future: usize,
    /// Scored tracks left out (no row at the present).
    pub left_out: usize,
    pub lane_segments: usize,
    pub lane_points: usize,
}

/// What `demo --av2 DIR --agents scored` measured and drew.
#[derive(Debug, Clone)]
pub struct Av2AgentsReport {
    /// The table and the pictures (one per scenario).
    pub report: AgentsReport,
    pub scenes: Vec<Av2AgentsScene>,
    pub skipped: Vec<(PathBuf, Av2Error)>,
}

/// Runs the multi-agent demo on the scenario folders under `options.input`.
pub fn run_av2_agents(options: &Av2AgentsOptions) -> Result<Av2AgentsReport> {
    let weights = Weights::load(&options.weights)?;
    check_av2_weights(&weights, &options.weights)?;
    let loaded = load_all_scored(&scenario_dirs(&options.input)?, &mut |_| {});
    if loaded.scenes.is_empty() {
        return Err(Error::Input(format!(
            "{}: no scenario could be read ({} skipped: {})",
            options.input.display(),
            loaded.skipped.len(),
            loaded
                .skipped
                .first()
                .map(|(_, e)| e.to_string())
                .unwrap_or_default()
        )));
    }
    let (mut batch, offsets) = av2_scored_batch(&loaded.scenes, options.backbone);
    batch.agent_offsets = Some(offsets);
    batch.check_model(&weights.config).map_err(|p| {
        Error::Input(format!(
            "the Argoverse 2 scenes do not fit the weights: {p}"
        ))
    })?;
    let scenes: Vec<Av2AgentsScene> = loaded
        .scenes
        .iter()
        .map(|s| Av2AgentsScene {
            scenario_id: s.agents[0].identity.scenario_id.clone(),
            city: s.agents[0].identity.city.clone(),
            object_types: s.agents.iter().map(|a| a.object_type.clone()).collect(),
            with_future: s.agents.iter().filter(|a| a.future.is_some()).count(),
            left_out: s.left_out,
            lane_segments: s.lane_segments,
            lane_points: s.lanes.len(),
        })
        .collect();
    let name = |s: usize| format!("av2-agents-{}", file_safe(&scenes[s].scenario_id));
    let caption = |s: usize| {
        let id: String = scenes[s].scenario_id.chars().take(8).collect();
        format!("{} {id}", scenes[s].city)
    };
    let pictures = Pictures {
        out_dir: &options.out_dir,
        count: scenes.len(),
        name: &name,
        caption: &caption,
    };
    let report = refine_agents(&batch, Engine::new(weights, options.device)?, &pictures)?;
    Ok(Av2AgentsReport {
        report,
        scenes,
        skipped: loaded.skipped,
    })
}
