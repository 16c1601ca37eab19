//! The demo: a synthetic scene set through the built-in backbone and the engine under every
//! schedule worth comparing (backbone alone, 1..I fixed iterations, adaptive refinement at
//! several thresholds, compute budgets), scored, costed and drawn.
//!
//! `table` formats the results, `curves` and `cohorts` hold the data of the paper's Figs. 4 and
//! 5, `figures` draws them, `plots` draws the scenes, `av2` runs real Argoverse 2 scenes
//! (`av2_agents` every scored agent of them, `agents` synthetic multi-agent scenes); this
//! file runs the synthetic experiment.

mod agents;
mod av2;
mod av2_agents;
mod calibration;
mod cohorts;
mod curves;
mod figures;
mod iterations;
mod plots;
mod table;

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use crate::data::backbone::{Backbone, propose_stored};
use crate::data::synth::SynthConfig;
use crate::data::{SynthSet, synthetic_set_with};
use crate::engine::{Device, Engine};
use crate::error::{Error, Result};
use crate::flops::Work;
use crate::metrics::{Metrics, evaluate, probabilities, scene_errors, truth_smoothness};
use crate::model::Weights;
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::{
    BudgetSplit, DEFAULT_STOP, DEFAULT_THRESHOLD, Policy, ScoreReduce, StopRule,
};
use crate::tensor_file::{FileError, TensorFile};

pub use agents::{AgentsDemoOptions, AgentsReport, AgentsRow, render_agents_table, run_agents};
pub use av2::{Av2DemoOptions, Av2DemoReport, Av2SceneReport, run_av2};
pub use av2_agents::{Av2AgentsOptions, Av2AgentsReport, Av2AgentsScene, run_av2_agents};
pub use calibration::{
    Calibration, ReliabilityBin, StateCalibration, calibration, draw_calibration,
    render_calibration,
};
pub use cohorts::{Cohort, CohortStep, HIGH, LOW, cohorts, render_cohorts};
pub use curves::{Curve, CurveKind, Point, capped, render_curves};
pub use iterations::{Transition, render_transitions, transitions};
pub use table::{TableStyle, render_table};

/// Scenes refined per engine call; the progress bar moves once per chunk.
const CHUNK: usize = 128;

/// What to run.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub config: SynthConfig,
    pub scenes: usize,
    pub seed: u64,
    /// The built-in backbone that proposes.
    pub backbone: Backbone,
    pub weights: PathBuf,
    pub device: Device,
    /// Adaptive thresholds, one table row each. Empty: the paper's 0.5 and the quartiles of the
    /// set's initial quality scores (reduced with the first reduction), so that each row skips a
    /// different share of scenes whatever the weights.
    pub thresholds: Vec<f32>,
    /// Score reductions for the adaptive rows: every threshold runs with each (empty: the
    /// engine's default). The budget runs use the first threshold and the first reduction.
    pub reductions: Vec<ScoreReduce>,
    /// Stop rules for the adaptive rows: every threshold and reduction runs with each (empty: the
    /// engine's default). The budget runs use the first.
    pub stop_rules: Vec<StopRule>,
    /// Compute budgets (iterations per scene), one table row each; Fig. 4's budget curve runs
    /// 1..I whatever this holds.
    pub budgets: Vec<f32>,
    /// How the budget runs share a budget out over the rounds.
    pub split: BudgetSplit,
    pub out_dir: PathBuf,
    /// Scene pictures to draw.
    pub pictures: usize,
    /// Show progress bars (on a terminal).
    pub progress: bool,
}

/// Whether the weights were trained, from their `trained` metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Provenance {
    Trained,
    Untrained,
    Unknown,
}

/// Reads the `trained` metadata of a weight file.
pub fn provenance(path: &Path) -> Result<Provenance> {
    let file = TensorFile::open(path)?;
    Ok(match file.metadata().get("trained").map(String::as_str) {
        Some("true") => Provenance::Trained,
        Some("false") => Provenance::Untrained,
        _ => Provenance::Unknown,
    })
}

/// One row of the table.
#[derive(Debug, Clone)]
pub struct Row {
    pub label: String,
    pub metrics: Metrics,
    pub mean_iterations: f64,
    pub mflops: f64,
    pub scenes_per_second: f64,
}

/// Everything the demo measured and wrote.
#[derive(Debug, Clone)]
pub struct DemoReport {
    pub device: String,
    pub provenance: Provenance,
    pub rows: Vec<Row>,
    pub pictures: Vec<PathBuf>,
    /// The adaptive thresholds run, and whether they were chosen from the scores.
    pub thresholds: Vec<f32>,
    pub automatic_thresholds: bool,
    /// What each fixed iteration does compared with the one before.
    pub transitions: Vec<Transition>,
    /// Fig. 4's curves: fixed, each adaptive configuration over the caps 1..I, budgets 1..I.
    pub curves: Vec<Curve>,
    /// Fig. 5's cohorts: low and high target quality before refinement.
    pub cohorts: Vec<Cohort>,
    /// Calibration of the quality scores (beside Fig. 5: `calibration.svg`).
    pub calibration: Calibration,
    /// Smoothness of the ground truth (`metrics::truth_smoothness`), the yardstick of the
    /// smoothness column.
    pub truth_smoothness: Option<f64>,
    /// Scenes per second of the generator (maps, driving and backbone together).
    pub synth_scenes_per_second: f64,
}

/// The paper's threshold and the quartiles of the scenes' initial scores (reduced per scene with
/// `reduce`, as the scheduler reduces them), rounded to 3 significant digits (trained scores
/// before refinement can all lie below 0.001).
fn automatic_thresholds(
    engine: &mut Engine,
    set: &SynthSet,
    reduce: ScoreReduce,
) -> Result<Vec<f32>> {
    let out = engine.refine(&set.batch, &Policy::adaptive(0.5, 0))?;
    let k = out.modes.max(1);
    let prob = probabilities(&set.batch, None);
    let mut q0: Vec<f32> = out
        .scores
        .chunks_exact(k)
        .zip(prob.chunks_exact(k))
        .map(|(q, p)| reduce.apply(q, p))
        .collect();
    q0.sort_by(f32::total_cmp);
    let mut thresholds = vec![0.5];
    for quartile in [1, 2, 3] {
        let q = q0[(q0.len() - 1) * quartile / 4];
        let q = significant(q, 3);
        if !thresholds.contains(&q) {
            thresholds.push(q);
        }
    }
    Ok(thresholds)
}

/// `x` rounded to `digits` significant digits.
fn significant(x: f32, digits: i32) -> f32 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(digits - 1 - f64::from(x.abs()).log10().floor() as i32);
    ((f64::from(x) * scale).round() / scale) as f32
}

/// A progress bar on standard error, hidden when `show` is false.
pub fn bar(show: bool, len: u64, message: &str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{msg:>28} [{bar:32}] {pos}/{len} {elapsed_precise}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message.to_string());
    bar
}

/// Refines `set` under `policy` in chunks, moving `progress`; returns the output and seconds.
fn timed_refine(
    engine: &mut Engine,
    batch: &SceneBatch,
    policy: &Policy,
    progress: &ProgressBar,
) -> Result<(RefineOutput, f64)> {
    let s = batch.scenes();
    let config = engine.config().clone();
    let mut out = RefineOutput::new(
        0,
        batch.modes,
        batch.steps,
        config.segments,
        policy.max_iterations,
    );
    let all: Vec<usize> = (0..s).collect();
    let mut seconds = 0.0;
    for part in all.chunks(CHUNK) {
        let chunk = batch.select(part);
        let started = Instant::now();
        let result = engine.refine(&chunk, policy)?;
        seconds += started.elapsed().as_secs_f64();
        out.append(result);
        progress.inc(part.len() as u64);
    }
    Ok((out, seconds))
}

fn row(
    label: String,
    batch: &SceneBatch,
    out: &RefineOutput,
    engine: &Engine,
    seconds: f64,
) -> Result<Row> {
    let metrics = evaluate(batch, &out.traj, Some(&out.pi))?;
    let s = out.agents().max(1) as f64;
    Ok(Row {
        label,
        metrics,
        mean_iterations: out.iterations.iter().map(|&i| f64::from(i)).sum::<f64>() / s,
        mflops: Work::of(out).flops(engine.config(), out.modes) as f64 / s / 1e6,
        scenes_per_second: out.agents() as f64 / seconds.max(1e-9),
    })
}

/// Best-mode final displacement of every scene for trajectories `traj` (logits `pi`, or the
/// batch's probabilities); NaN for a scene without ground truth.
fn scene_fdes(b: &SceneBatch, traj: &[f32], pi: Option<&[f32]>) -> Vec<f32> {
    let prob = probabilities(b, pi);
    let per = b.modes * b.steps * 2;
    (0..b.scenes())
        .map(|s| {
            scene_errors(b, s, &traj[s * per..(s + 1) * per], &prob[s * b.modes..])
                .map_or(f32::NAN, |e| e.fde)
        })
        .collect()
}

/// Checks the options before anything runs: at least one scene, weights that load and fit the
/// preset's horizon. Returns the weights and what they say about their training.
pub fn preflight(options: &DemoOptions) -> Result<(Weights, Provenance)> {
    if options.scenes == 0 {
        return Err(Error::Input("--scenes must be at least 1".into()));
    }
    for &b in &options.budgets {
        Policy::adaptive(DEFAULT_THRESHOLD, 0)
            .with_budget(b)
            .check()
            .map_err(|e| Error::Input(format!("--{e}")))?;
    }
    let provenance = provenance(&options.weights)?;
    let weights = Weights::load(&options.weights)?;
    let c = &weights.config;
    if c.future_steps != options.config.future_steps {
        return Err(Error::Input(format!(
            "{}: the weights predict T = {} steps, but config {} has T = {}; pass --config {} or other weights",
            options.weights.display(),
            c.future_steps,
            options.config,
            options.config.future_steps,
            if c.future_steps == 60 { "av2" } else { "argo1" }
        )));
    }
    Ok((weights, provenance))
}

/// Runs the demo.
pub fn run(options: &DemoOptions) -> Result<DemoReport> {
    let (weights, provenance) = preflight(options)?;
    let c = &weights.config;
    let iterations = c.iterations;
    let mut engine = Engine::new(weights, options.device)?;

    let started = Instant::now();
    let generating = bar(options.progress, options.scenes as u64, "generating scenes");
    let set = synthetic_set_with(
        options.config,
        options.scenes,
        options.seed,
        options.backbone,
        &mut |n| generating.set_position(n as u64),
    );
    generating.finish_and_clear();
    let synth_seconds = started.elapsed().as_secs_f64();

    // The backbone alone, timed on its own.
    let h = set.batch.history_steps().unwrap_or(0);
    let histories = set.batch.history.clone().unwrap_or_default();
    let started = Instant::now();
    for (hist, scene) in histories.chunks_exact((2 * h).max(1)).zip(&set.scenes) {
        std::hint::black_box(propose_stored(
            options.backbone,
            hist,
            None,
            &scene.graph,
            set.batch.steps,
        ));
    }
    let backbone_seconds = started.elapsed().as_secs_f64();
    let mut rows = vec![Row {
        label: "backbone alone".into(),
        metrics: evaluate(&set.batch, &set.batch.traj, None)?,
        mean_iterations: 0.0,
        mflops: 0.0,
        scenes_per_second: set.batch.scenes() as f64 / backbone_seconds.max(1e-9),
    }];

    let reductions = if options.reductions.is_empty() {
        vec![ScoreReduce::default()]
    } else {
        options.reductions.clone()
    };
    let stop_rules = if options.stop_rules.is_empty() {
        vec![DEFAULT_STOP]
    } else {
        options.stop_rules.clone()
    };
    let automatic = options.thresholds.is_empty();
    let thresholds = if automatic {
        automatic_thresholds(&mut engine, &set, reductions[0])?
    } else {
        options.thresholds.clone()
    };
    // Budget runs: 1..I for Fig. 4's curve and the table's budgets, each once.
    let mut budgets: Vec<f32> = (1..=iterations).map(|b| b as f32).collect();
    for &b in &options.budgets {
        if !budgets.contains(&b) {
            budgets.push(b);
        }
    }
    let adaptive_runs = thresholds.len() * reductions.len() * stop_rules.len();
    let runs = (iterations + adaptive_runs + budgets.len()) as u64 * set.batch.scenes() as u64;
    let progress = bar(options.progress, runs, "refining");
    let mut fixed = Vec::with_capacity(iterations);
    let mut fixed_curve = Curve {
        label: "fixed: backbone, then 1..I iterations".into(),
        kind: CurveKind::Fixed,
        points: vec![Point {
            setting: 0.0,
            mean_iterations: 0.0,
            metrics: rows[0].metrics,
        }],
    };
    for n in 1..=iterations {
        progress.set_message(format!(
            "fixed, {n} iteration{}",
            if n > 1 { "s" } else { "" }
        ));
        let (out, seconds) = timed_refine(&mut engine, &set.batch, &Policy::fixed(n), &progress)?;
        rows.push(row(
            format!("fixed {n}"),
            &set.batch,
            &out,
            &engine,
            seconds,
        )?);
        fixed_curve
            .points
            .push(curves::point(&set.batch, &out, n as f64)?);
        fixed.push(out);
    }
    let mut all_curves = vec![fixed_curve];
    let mut adaptive = Vec::with_capacity(adaptive_runs);
    for &reduce in &reductions {
        for (&threshold, &stop) in thresholds
            .iter()
            .flat_map(|t| stop_rules.iter().map(move |r| (t, r)))
        {
            // The rule is named where it is not the default or where the rows compare rules.
            let name = if stop == DEFAULT_STOP && stop_rules.len() == 1 {
                format!("{threshold} {reduce}")
            } else {
                format!("{threshold} {reduce} {stop}")
            };
            progress.set_message(format!("adaptive, threshold {name}"));
            let policy = Policy {
                reduce,
                stop,
                ..Policy::adaptive(threshold, iterations)
            };
            let (out, seconds) = timed_refine(&mut engine, &set.batch, &policy, &progress)?;
            rows.push(row(
                format!("adaptive {name}"),
                &set.batch,
                &out,
                &engine,
                seconds,
            )?);
            // The caps below I from this run and the fixed runs (see `curves`).
            let mut points = Vec::with_capacity(iterations);
            for cap in 1..iterations {
                let capped = capped(&set.batch, &out, &fixed, cap)?;
                points.push(curves::point(&set.batch, &capped, cap as f64)?);
            }
            points.push(curves::point(&set.batch, &out, iterations as f64)?);
            all_curves.push(Curve {
                label: format!("adaptive {name}, I' = 1..{iterations}"),
                kind: CurveKind::Adaptive,
                points,
            });
            adaptive.push((threshold, reduce, out));
        }
    }
    let (budget_rows, budget_curve) = budget_runs(
        &mut engine,
        &set.batch,
        options,
        (thresholds[0], reductions[0], stop_rules[0]),
        &budgets,
        &progress,
    )?;
    rows.extend(budget_rows);
    all_curves.push(budget_curve);
    progress.finish_and_clear();

    std::fs::create_dir_all(&options.out_dir).map_err(|source| FileError::WriteIo {
        path: options.out_dir.display().to_string(),
        source,
    })?;
    let drawing = bar(options.progress, 1, "drawing");
    let mut pictures = Vec::new();
    let last_fixed = fixed
        .last()
        .ok_or_else(|| Error::Input("the weights have I = 0".into()))?;
    for scene in plots::pick_scenes(&set, options.pictures) {
        let path = options.out_dir.join(format!("scene-{scene:04}.svg"));
        let chosen = adaptive
            .first()
            .map(|(t, r, o)| format!("adaptive {t} {r} would run {}", o.iterations[scene]));
        plots::scene(&path, &set, scene, last_fixed, chosen.as_deref())?;
        pictures.push(path);
    }
    let path = options.out_dir.join("accuracy-vs-iterations.svg");
    figures::accuracy_vs_iterations(&path, &all_curves)?;
    pictures.push(path);
    let cohorts = cohorts(&set.batch, &fixed);
    let path = options.out_dir.join("quality-scores.svg");
    figures::quality_scores(&path, &cohorts)?;
    pictures.push(path);
    let calibration = calibration(&set.batch, &fixed, reductions[0]);
    let path = options.out_dir.join("calibration.svg");
    draw_calibration(&path, &calibration)?;
    pictures.push(path);
    drawing.finish_and_clear();

    Ok(DemoReport {
        device: engine.describe(),
        provenance,
        rows,
        pictures,
        thresholds,
        automatic_thresholds: automatic,
        transitions: transitions(&set, &fixed),
        curves: all_curves,
        cohorts,
        calibration,
        truth_smoothness: truth_smoothness(&set.batch),
        synth_scenes_per_second: set.batch.scenes() as f64 / synth_seconds.max(1e-9),
    })
}

/// The budget runs (each of `budgets` once, with `threshold` and `reduce`): the rows of
/// `options.budgets` in their order, and Fig. 4's budget curve over the whole budgets 1..I.
fn budget_runs(
    engine: &mut Engine,
    batch: &SceneBatch,
    options: &DemoOptions,
    (threshold, reduce, stop): (f32, ScoreReduce, StopRule),
    budgets: &[f32],
    progress: &ProgressBar,
) -> Result<(Vec<Row>, Curve)> {
    let iterations = engine.config().iterations;
    let mut split = if options.split == BudgetSplit::default() {
        String::new()
    } else {
        format!(", {}", options.split)
    };
    if stop != DEFAULT_STOP {
        split.push_str(&format!(", {stop}"));
    }
    let mut curve = Curve {
        label: format!("budget B = 1..{iterations} ({threshold} {reduce}{split})"),
        kind: CurveKind::Budget,
        points: Vec::new(),
    };
    let mut by_budget = Vec::new();
    for &budget in budgets {
        progress.set_message(format!("budget {budget}"));
        let policy = Policy {
            reduce,
            split: options.split,
            stop,
            ..Policy::adaptive(threshold, iterations).with_budget(budget)
        };
        let (out, seconds) = timed_refine(engine, batch, &policy, progress)?;
        if options.budgets.contains(&budget) {
            let label = format!("budget {budget} ({threshold} {reduce}{split})");
            by_budget.push((budget, row(label, batch, &out, engine, seconds)?));
        }
        if budget.fract() == 0.0 && budget >= 1.0 && budget as usize <= iterations {
            curve
                .points
                .push(curves::point(batch, &out, f64::from(budget))?);
        }
    }
    let mut rows = Vec::new();
    for &b in &options.budgets {
        if let Some(i) = by_budget.iter().position(|(x, _)| *x == b) {
            rows.push(by_budget.remove(i).1);
        }
    }
    Ok((rows, curve))
}

#[cfg(test)]
mod tests {
    use super::significant;

    #[test]
    fn thresholds_keep_three_significant_digits() {
        assert_eq!(significant(0.000_137_66, 3), 0.000_138);
        assert_eq!(significant(0.5, 3), 0.5);
        assert_eq!(significant(0.123_456, 3), 0.123);
        assert_eq!(significant(0.0, 3), 0.0);
    }
}
