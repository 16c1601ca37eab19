//! The demo on real Argoverse 2 scenes: every scenario folder read, the built-in backbone's
//! proposals refined with a fixed budget and adaptively, scored where the future exists, and
//! each scene drawn over its map (drivable areas, crossings, lane boundaries and centerlines),
//! with the other agents, the focal history, the ground truth and the proposals before and
//! after refinement.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::plots::{ScenePicture, draw_scene, iterations_note};
use super::{Provenance, Row, provenance, row, scene_fdes, timed_refine};
use crate::data::av2::{
    Av2Error, Av2Scenario, FUTURE_STEPS, PRESENT, av2_batch, load, scenario_dirs,
};
use crate::engine::{Device, Engine};
use crate::error::{Error, Result};
use crate::metrics::evaluate;
use crate::model::Weights;
use crate::schedule::Policy;
use crate::tensor_file::FileError;

/// What to run.
#[derive(Debug, Clone)]
pub struct Av2DemoOptions {
    /// A scenario folder, or a folder of scenario folders.
    pub input: PathBuf,
    /// The built-in backbone that proposes.
    pub backbone: crate::data::backbone::Backbone,
    pub weights: PathBuf,
    pub device: Device,
    /// The adaptive threshold (the paper's 0.5 by default).
    pub threshold: f32,
    pub out_dir: PathBuf,
}

/// One scene's account.
#[derive(Debug, Clone)]
pub struct Av2SceneReport {
    pub scenario_id: String,
    pub city: String,
    pub track_id: String,
    pub object_type: String,
    pub lane_points: usize,
    pub lane_segments: usize,
    /// Best-mode final displacement of the proposals, after the fixed run and after the adaptive
    /// run (None without ground truth).
    pub fde: Option<[f32; 3]>,
    /// Iterations the adaptive run spent.
    pub adaptive_iterations: i32,
    pub picture: PathBuf,
}

/// Everything the AV2 demo did.
#[derive(Debug, Clone)]
pub struct Av2DemoReport {
    pub device: String,
    pub provenance: Provenance,
    pub iterations: usize,
    pub threshold: f32,
    pub scenes: Vec<Av2SceneReport>,
    pub skipped: Vec<(PathBuf, Av2Error)>,
    /// Backbone, fixed and adaptive rows over the scenes with ground truth (empty when none has).
    pub rows: Vec<Row>,
}

/// Runs the demo on the scenario folders under `options.input`.
pub fn run_av2(options: &Av2DemoOptions) -> Result<Av2DemoReport> {
    let provenance = provenance(&options.weights)?;
    let weights = Weights::load(&options.weights)?;
    check_av2_weights(&weights, &options.weights)?;
    let iterations = weights.config.iterations;
    let mut engine = Engine::new(weights, options.device)?;

    let mut loaded: Vec<Av2Scenario> = Vec::new();
    let mut skipped = Vec::new();
    for dir in scenario_dirs(&options.input)? {
        match load(&dir) {
            Ok(s) => loaded.push(s),
            Err(e) => skipped.push((dir, e)),
        }
    }
    if loaded.is_empty() {
        return Err(Error::Input(format!(
            "{}: no scenario could be read ({} skipped: {})",
            options.input.display(),
            skipped.len(),
            skipped
                .first()
                .map(|(_, e)| e.to_string())
                .unwrap_or_default()
        )));
    }
    let scenes: Vec<_> = loaded.iter().map(|s| s.scene.clone()).collect();
    let started = Instant::now();
    let batch = av2_batch(&scenes, options.backbone);
    let backbone_seconds = started.elapsed().as_secs_f64();
    batch.check_model(engine.config()).map_err(|p| {
        Error::Input(format!(
            "the Argoverse 2 scenes do not fit the weights: {p}"
        ))
    })?;

    let hidden = super::bar(false, 0, "");
    let fixed_policy = Policy::fixed(iterations);
    let adaptive_policy = Policy::adaptive(options.threshold, iterations);
    let (fixed, fixed_seconds) = timed_refine(&mut engine, &batch, &fixed_policy, &hidden)?;
    let (adaptive, adaptive_seconds) =
        timed_refine(&mut engine, &batch, &adaptive_policy, &hidden)?;

    let has_truth = batch
        .gt_valid
        .as_ref()
        .is_some_and(|v| v.iter().any(|&x| x == 1));
    let mut rows = Vec::new();
    let mut fdes = [Vec::new(), Vec::new(), Vec::new()];
    if has_truth {
        rows.push(Row {
            label: "backbone alone".into(),
            metrics: evaluate(&batch, &batch.traj, None)?,
            mean_iterations: 0.0,
            mflops: 0.0,
            scenes_per_second: batch.scenes() as f64 / backbone_seconds.max(1e-9),
        });
        rows.push(row(
            format!("fixed {iterations}"),
            &batch,
            &fixed,
            &engine,
            fixed_seconds,
        )?);
        rows.push(row(
            format!("adaptive {}", options.threshold),
            &batch,
            &adaptive,
            &engine,
            adaptive_seconds,
        )?);
        fdes = [
            scene_fdes(&batch, &batch.traj, None),
            scene_fdes(&batch, &fixed.traj, Some(&fixed.pi)),
            scene_fdes(&batch, &adaptive.traj, Some(&adaptive.pi)),
        ];
    }

    std::fs::create_dir_all(&options.out_dir).map_err(|source| FileError::WriteIo {
        path: options.out_dir.display().to_string(),
        source,
    })?;
    let mut reports = Vec::with_capacity(loaded.len());
    for (s, scenario) in loaded.iter().enumerate() {
        let id = &scenario.scene.identity;
        let path = options
            .out_dir
            .join(format!("av2-{}.svg", file_safe(&id.scenario_id)));
        let mut picture = ScenePicture::from_batch(&batch, s, &fixed);
        add_map_and_agents(&mut picture, scenario);
        let note = format!(
            "adaptive {} would run {}",
            options.threshold, adaptive.iterations[s]
        );
        let short: String = id.scenario_id.chars().take(8).collect();
        picture.caption = format!(
            "{} {short}: {} {}; refined: {}",
            id.city,
            scenario.scene.object_type,
            id.track_id,
            iterations_note(fixed.iterations[s], Some(&note))
        );
        draw_scene(&path, &picture)?;
        let fde = has_truth
            .then(|| [fdes[0][s], fdes[1][s], fdes[2][s]])
            .filter(|f| f.iter().all(|v| v.is_finite()));
        reports.push(Av2SceneReport {
            scenario_id: id.scenario_id.clone(),
            city: id.city.clone(),
            track_id: id.track_id.clone(),
            object_type: scenario.scene.object_type.clone(),
            lane_points: scenario.scene.lanes.len(),
            lane_segments: scenario.scene.lane_segments,
            fde,
            adaptive_iterations: adaptive.iterations[s],
            picture: path,
        });
    }
    Ok(Av2DemoReport {
        device: engine.describe(),
        provenance,
        iterations,
        threshold: options.threshold,
        scenes: reports,
        skipped,
        rows,
    })
}

/// An error unless `weights` (read from `path`) predict Argoverse 2's horizon.
pub(super) fn check_av2_weights(weights: &Weights, path: &Path) -> Result<()> {
    if weights.config.future_steps != FUTURE_STEPS {
        return Err(Error::Input(format!(
            "{}: the weights predict T = {} steps, Argoverse 2 needs T = {FUTURE_STEPS}; pass av2 \
             weights",
            path.display(),
            weights.config.future_steps
        )));
    }
    Ok(())
}

/// The map near the agent and the other agents' past, in the scene's agent frame.
fn add_map_and_agents(picture: &mut ScenePicture, scenario: &Av2Scenario) {
    let scene = &scenario.scene;
    let line = |points: &[[f64; 2]]| -> Vec<(f64, f64)> {
        points
            .iter()
            .map(|&p| {
                let [x, y] = scene.world_to_agent(p);
                (x, y)
            })
            .collect()
    };
    picture.areas = scenario
        .map
        .drivable_areas
        .iter()
        .map(|a| line(a))
        .collect();
    picture.crossings = scenario.map.crossings.iter().map(|c| line(c)).collect();
    picture.boundaries = scenario
        .map
        .lanes
        .iter()
        .flat_map(|l| [line(&l.left_boundary), line(&l.right_boundary)])
        .collect();
    picture.agents = scenario
        .scenario
        .tracks
        .iter()
        .filter(|t| t.id != scene.identity.track_id)
        .map(|t| {
            let past: Vec<[f64; 2]> = t
                .states
                .iter()
                .filter(|s| s.timestep <= PRESENT && s.position.iter().all(|v| v.is_finite()))
                .map(|s| s.position)
                .collect();
            line(&past)
        })
        .filter(|past| !past.is_empty())
        .collect();
    picture.min_span = 40.0;
}

/// `id` with anything but letters, digits, '-' and '_' replaced, for file names.
pub(super) fn file_safe(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
