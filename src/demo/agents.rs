//! `demo --agents N`: the whole system on multi-agent scenes. Synthetic scenes of interacting
//! drivers over one map each (`data::synth::traffic_set`), every agent with its own proposals;
//! the backbone, fixed, adaptive and budget runs side by side with the per-agent metrics
//! (averaged over agents) and the joint ones of the Argoverse 2 multi-agent track (worlds, the
//! actor collision rate), iterations per agent and agents per second; pictures of whole scenes
//! in the scene frame, one colour per agent, the best world of the refined output drawn bold.

use std::path::{Path, PathBuf};
use std::time::Instant;

use plotters::prelude::*;

use super::TableStyle;
use super::table::layout;
use crate::data::backbone::Backbone;
use crate::data::synth::set::traffic_set;
use crate::data::synth::{AgentCount, SynthConfig};
use crate::engine::{Device, Engine};
use crate::error::Result;
use crate::metrics::{JointMetrics, JointSum, Metrics, MetricsSum, scene_joint};
use crate::model::Weights;
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::Policy;
use crate::tensor_file::FileError;

/// What `demo --agents` runs.
#[derive(Debug, Clone)]
pub struct AgentsDemoOptions {
    pub config: SynthConfig,
    pub scenes: usize,
    pub seed: u64,
    pub agents: AgentCount,
    pub backbone: Backbone,
    pub weights: PathBuf,
    pub device: Device,
    pub out_dir: PathBuf,
    /// Scene pictures to draw.
    pub pictures: usize,
}

/// One row of the table.
#[derive(Debug, Clone)]
pub struct AgentsRow {
    pub name: String,
    pub per_agent: Metrics,
    pub joint: JointMetrics,
    /// Mean iterations per agent.
    pub iterations: f64,
    /// Agents refined per second (None for the backbone row).
    pub agents_per_sec: Option<f64>,
}

/// What `demo --agents` measured and drew.
#[derive(Debug, Clone)]
pub struct AgentsReport {
    pub scenes: usize,
    pub agents: usize,
    pub device: String,
    pub rows: Vec<AgentsRow>,
    pub pictures: Vec<PathBuf>,
}

/// Runs the demo on `options.scenes` synthetic multi-agent scenes.
pub fn run_agents(options: &AgentsDemoOptions) -> Result<AgentsReport> {
    let weights = Weights::load(&options.weights)?;
    let set = traffic_set(
        options.config,
        options.scenes,
        options.seed,
        options.agents,
        options.backbone,
        &mut |_| {},
    );
    let batch = &set.batch;
    batch
        .check_model(&weights.config)
        .map_err(|p| crate::Error::input("demo scenes", p))?;
    let pictures = Pictures {
        out_dir: &options.out_dir,
        count: options.pictures,
        name: &|s| format!("agents-scene-{s:04}"),
        caption: &|s| format!("scene {s}"),
    };
    refine_agents(batch, Engine::new(weights, options.device)?, &pictures)
}

/// Which scene pictures a multi-agent run draws, where, and under which names.
pub(crate) struct Pictures<'a> {
    pub out_dir: &'a Path,
    /// Scenes to draw, those with the most agents first.
    pub count: usize,
    /// Scene `s`'s file name, without `.svg`.
    pub name: &'a dyn Fn(usize) -> String,
    /// What the caption calls scene `s`.
    pub caption: &'a dyn Fn(usize) -> String,
}

/// The backbone row, then fixed, adaptive and budget runs of `engine` on the multi-agent `batch`
/// (already checked against the engine's model), scored per agent and jointly; draws the
/// adaptive run's scenes.
pub(crate) fn refine_agents(
    batch: &SceneBatch,
    mut engine: Engine,
    pictures: &Pictures,
) -> Result<AgentsReport> {
    let iterations = engine.config().iterations;
    let mut rows = vec![score("backbone", batch, &batch.traj, None, 0.0, None)?];
    let runs = [
        (
            format!("SmartRefine, fixed {iterations}"),
            Policy::fixed(iterations),
        ),
        (
            "SmartRefine, adaptive (default)".to_string(),
            Policy::default_adaptive(iterations),
        ),
        (
            "SmartRefine, budget 2 per agent".to_string(),
            Policy::default_adaptive(iterations).with_budget(2.0),
        ),
    ];
    let mut adaptive = None;
    for (i, (name, policy)) in runs.iter().enumerate() {
        let started = Instant::now();
        let out = engine.refine(batch, policy)?;
        let seconds = started.elapsed().as_secs_f64();
        let mean =
            out.iterations.iter().map(|&i| f64::from(i)).sum::<f64>() / out.agents().max(1) as f64;
        let rate = out.agents() as f64 / seconds.max(1e-9);
        rows.push(score(
            name,
            batch,
            &out.traj,
            Some(&out.pi),
            mean,
            Some(rate),
        )?);
        if i == 1 {
            adaptive = Some(out);
        }
    }
    std::fs::create_dir_all(pictures.out_dir).map_err(|e| FileError::WriteIo {
        path: pictures.out_dir.display().to_string(),
        source: e,
    })?;
    let mut drawn = Vec::new();
    if let Some(out) = &adaptive {
        // The scenes with the most agents make the clearest pictures.
        let mut order: Vec<usize> = (0..batch.scenes()).collect();
        order.sort_by_key(|&s| std::cmp::Reverse(batch.agent_range(s).len()));
        for &s in order.iter().take(pictures.count) {
            let path = pictures.out_dir.join(format!("{}.svg", (pictures.name)(s)));
            draw_world(&path, batch, out, s, &(pictures.caption)(s))?;
            drawn.push(path);
        }
    }
    Ok(AgentsReport {
        scenes: batch.scenes(),
        agents: batch.agents(),
        device: engine.describe(),
        rows,
        pictures: drawn,
    })
}

fn score(
    name: &str,
    batch: &SceneBatch,
    traj: &[f32],
    pi: Option<&[f32]>,
    iterations: f64,
    agents_per_sec: Option<f64>,
) -> Result<AgentsRow> {
    let mut per_agent = MetricsSum::default();
    per_agent.add(batch, traj, pi)?;
    let mut joint = JointSum::default();
    joint.add_batch(batch, traj, pi)?;
    Ok(AgentsRow {
        name: name.to_string(),
        per_agent: per_agent.metrics(),
        joint: joint.metrics(),
        iterations,
        agents_per_sec,
    })
}

/// The table of `report`, per-agent metrics then joint ones.
pub fn render_agents_table(report: &AgentsReport, style: TableStyle) -> String {
    let header = [
        "run",
        "minADE",
        "minFDE",
        "MR",
        "avgMinADE",
        "avgMinFDE",
        "actorMR",
        "collisions",
        "iter/agent",
        "agents/s",
    ];
    let cells: Vec<Vec<String>> = report
        .rows
        .iter()
        .map(|r| {
            vec![
                r.name.clone(),
                format!("{:.3}", r.per_agent.min_ade),
                format!("{:.3}", r.per_agent.min_fde),
                format!("{:.3}", r.per_agent.miss_rate),
                format!("{:.3}", r.joint.avg_min_ade),
                format!("{:.3}", r.joint.avg_min_fde),
                format!("{:.3}", r.joint.actor_miss_rate),
                format!("{:.3}", r.joint.actor_collision_rate),
                format!("{:.2}", r.iterations),
                r.agents_per_sec.map_or("-".into(), |a| format!("{a:.0}")),
            ]
        })
        .collect();
    layout(&header, &cells, style)
}

/// One colour per agent (cycled).
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// `[T, 2]` agent-frame points of agent `a` in the scene frame.
fn to_scene(batch: &SceneBatch, a: usize, points: &[f32]) -> Vec<(f64, f64)> {
    let [ox, oy] = batch.agent_origin[a].map(f64::from);
    let (sin, cos) = f64::from(batch.agent_heading[a]).sin_cos();
    points
        .chunks_exact(2)
        .map(|p| {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            (ox + cos * x - sin * y, oy + sin * x + cos * y)
        })
        .collect()
}

/// Scene `s` (`name` in the caption): its lanes, and per agent (one colour each) its history (a
/// wide pale band, a dot now), ground truth (dashed black) and every refined mode, the best
/// world's drawn bold; a legend.
pub fn draw_world(
    path: &Path,
    batch: &SceneBatch,
    out: &RefineOutput,
    s: usize,
    name: &str,
) -> Result<()> {
    let fail = |e: DrawingAreaErrorKind<std::io::Error>| FileError::Write {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let (k, t) = (batch.modes, batch.steps);
    let h = batch.history_steps().unwrap_or(0);
    let agents = batch.agent_range(s);
    let offsets: Vec<usize> = vec![0, agents.len()];
    let sub = batch.select(&[s]);
    let prob = crate::metrics::probabilities(&sub, Some(&out.pi[agents.start * k..agents.end * k]));
    let input = crate::metrics::JointInput {
        modes: k,
        steps: t,
        agent_offsets: &offsets,
        traj: &out.traj[agents.start * k * t * 2..agents.end * k * t * 2],
        prob: &prob,
        gt: sub.gt.as_deref().unwrap_or(&[]),
        gt_valid: sub.gt_valid.as_deref(),
        agent_origin: &sub.agent_origin,
        agent_heading: &sub.agent_heading,
    };
    let world = if sub.gt.is_some() {
        scene_joint(&input, 0).map(|j| j.best_world)
    } else {
        None
    };

    let mut tracks: Vec<(
        usize,
        Vec<(f64, f64)>,
        Vec<(f64, f64)>,
        Vec<Vec<(f64, f64)>>,
    )> = Vec::new();
    for (i, a) in agents.clone().enumerate() {
        let history = batch
            .history
            .as_deref()
            .map(|v| to_scene(batch, a, &v[a * h * 2..(a + 1) * h * 2]))
            .unwrap_or_default();
        let truth = batch
            .gt
            .as_deref()
            .map(|g| to_scene(batch, a, &g[a * t * 2..(a + 1) * t * 2]))
            .unwrap_or_default();
        let modes = out.traj[a * k * t * 2..(a + 1) * k * t * 2]
            .chunks_exact(t * 2)
            .map(|m| to_scene(batch, a, m))
            .collect();
        tracks.push((i, history, truth, modes));
    }
    let all = tracks
        .iter()
        .flat_map(|(_, h, g, m)| h.iter().chain(g).chain(m.iter().flatten()));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (-20.0, 20.0, -20.0, 20.0);
    }
    let span = (x1 - x0).max(y1 - y0).max(30.0) + 12.0;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (x0, x1, y0, y1) = (
        cx - span / 2.0,
        cx + span / 2.0,
        cy - span / 2.0,
        cy + span / 2.0,
    );

    let root = SVGBackend::new(path, (820, 860)).into_drawing_area();
    root.fill(&WHITE).map_err(fail)?;
    let caption = format!(
        "{name}: {} agents, adaptive refinement{}",
        agents.len(),
        world.map_or(String::new(), |w| format!("; bold: world {w}, the best"))
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 17))
        .margin(12)
        .x_label_area_size(34)
        .y_label_area_size(44)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(fail)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("x, scene frame (m)")
        .y_desc("y (m)")
        .draw()
        .map_err(fail)?;
    let lane = RGBColor(200, 200, 200);
    for j in batch.lane_range(s) {
        let [px, py] = batch.lanes.positions[j].map(f64::from);
        let [vx, vy] = batch.lanes.vectors[j].map(f64::from);
        let inside = px > x0 - 5.0 && px < x1 + 5.0 && py > y0 - 5.0 && py < y1 + 5.0;
        if inside {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(px, py), (px + vx, py + vy)],
                    lane.stroke_width(2),
                )))
                .map_err(fail)?;
        }
    }
    for (i, history, truth, modes) in &tracks {
        let color = PALETTE[i % PALETTE.len()];
        // The first agent's series carry the legend's entries (in its colour).
        let legend = *i == 0;
        for (m, mode) in modes.iter().enumerate() {
            let bold = world == Some(m);
            let style = if bold {
                color.stroke_width(3)
            } else {
                color.mix(0.35).stroke_width(1)
            };
            let start = history.last().copied();
            let series = chart
                .draw_series(LineSeries::new(
                    start.into_iter().chain(mode.iter().copied()),
                    style,
                ))
                .map_err(fail)?;
            if legend && (bold || (world.is_none() && m == 0)) {
                let label = if bold {
                    "refined modes (bold: the best world)"
                } else {
                    "refined modes"
                };
                series
                    .label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            }
        }
        if !truth.is_empty() {
            let start = history.last().copied();
            let line: Vec<(f64, f64)> = start.into_iter().chain(truth.iter().copied()).collect();
            let series = chart
                .draw_series(DashedLineSeries::new(line, 4, 3, BLACK.stroke_width(1)))
                .map_err(fail)?;
            if legend {
                series.label("ground truth (dashed)").legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1))
                });
            }
        }
        // The past as a wide pale band, so that it does not read as a prediction.
        let band = color.mix(0.45).stroke_width(7);
        let series = chart
            .draw_series(LineSeries::new(history.iter().copied(), band))
            .map_err(fail)?;
        if legend && !history.is_empty() {
            series
                .label("history (dot: now)")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], band));
        }
        if let Some(&now) = history.last() {
            chart
                .draw_series(std::iter::once(Circle::new(now, 4, color.filled())))
                .map_err(fail)?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(fail)?;
    root.present().map_err(fail)?;
    Ok(())
}
