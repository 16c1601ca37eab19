//! The demo's scene pictures (SVG, with plotters): lanes (and, for real scenes, the map's
//! drivable areas, crossings and lane boundaries and the other agents), history, ground truth and
//! proposals before and after refinement. The paper's figures are in `figures`.

use std::path::Path;

use plotters::prelude::*;

use crate::data::SynthSet;
use crate::data::synth::{MapKind, Turn};
use crate::error::Result;
use crate::scene::{RefineOutput, SceneBatch};
use crate::tensor_file::FileError;

const AREA: RGBColor = RGBColor(242, 242, 238);
const CROSSING: RGBColor = RGBColor(225, 215, 245);
const BOUNDARY: RGBColor = RGBColor(215, 215, 215);
const AGENT: RGBColor = RGBColor(150, 120, 60);
const LANE: RGBColor = RGBColor(190, 190, 190);
const JUNCTION_LANE: RGBColor = RGBColor(235, 180, 120);
const HISTORY: RGBColor = RGBColor(20, 20, 20);
pub(super) const TRUTH: RGBColor = RGBColor(30, 150, 60);
pub(super) const PROPOSAL: RGBColor = RGBColor(70, 110, 220);
pub(super) const REFINED: RGBColor = RGBColor(215, 40, 40);

pub(super) fn failed<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> crate::Error + '_ {
    move |e| {
        FileError::Write {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
        .into()
    }
}

/// Up to `count` scenes worth drawing: first an intersection turn, a T junction, a lane change
/// and a stop, then the lowest indices.
pub fn pick_scenes(set: &SynthSet, count: usize) -> Vec<usize> {
    let wants: [&dyn Fn(usize) -> bool; 4] = [
        &|s| set.scenes[s].kind == MapKind::FourWay && set.scenes[s].behaviour.turn != Turn::None,
        &|s| set.scenes[s].kind == MapKind::TJunction,
        &|s| set.scenes[s].behaviour.lane_change,
        &|s| set.scenes[s].kind == MapKind::CurvedRoad,
    ];
    let mut picked = Vec::new();
    for want in wants {
        if picked.len() >= count {
            break;
        }
        if let Some(s) = (0..set.scenes.len()).find(|&s| want(s) && !picked.contains(&s)) {
            picked.push(s);
        }
    }
    let mut s = 0;
    while picked.len() < count.min(set.scenes.len()) {
        if !picked.contains(&s) {
            picked.push(s);
        }
        s += 1;
    }
    picked
}

fn pairs(flat: &[f32]) -> Vec<(f64, f64)> {
    flat.chunks_exact(2)
        .map(|p| (f64::from(p[0]), f64::from(p[1])))
        .collect()
}

/// Lane polylines of scene `s` of `b` in its agent frame, each with its intersection flag.
fn lane_lines(b: &SceneBatch, s: usize) -> Vec<(bool, Vec<(f64, f64)>)> {
    let [ox, oy] = b.agent_origin[s].map(f64::from);
    let heading = f64::from(b.agent_heading[s]);
    let (sin, cos) = (libm::sin(heading), libm::cos(heading));
    let to_agent = |x: f64, y: f64| {
        let (dx, dy) = (x - ox, y - oy);
        (cos * dx + sin * dy, -sin * dx + cos * dy)
    };
    let mut lines: Vec<(bool, Vec<(f64, f64)>)> = Vec::new();
    let mut end: Option<(f32, f32)> = None;
    for j in b.agent_lanes(s) {
        let [px, py] = b.lanes.positions[j];
        let [vx, vy] = b.lanes.vectors[j];
        let junction = b.lanes.is_intersection[j] == 1;
        let continues = end
            .is_some_and(|(ex, ey)| (ex - px).abs() < 1e-3 && (ey - py).abs() < 1e-3)
            && lines.last().is_some_and(|l| l.0 == junction);
        if !continues {
            lines.push((junction, vec![to_agent(f64::from(px), f64::from(py))]));
        }
        let (qx, qy) = (px + vx, py + vy);
        if let Some(line) = lines.last_mut() {
            line.1.push(to_agent(f64::from(qx), f64::from(qy)));
        }
        end = Some((qx, qy));
    }
    lines
}

/// Everything one scene picture shows, in the scene's agent frame (metres), bottom layer first.
#[derive(Debug, Clone, Default)]
pub struct ScenePicture {
    pub caption: String,
    /// Drivable-area outlines (filled).
    pub areas: Vec<Vec<(f64, f64)>>,
    /// Pedestrian-crossing polygons (filled).
    pub crossings: Vec<Vec<(f64, f64)>>,
    /// Lane boundaries (thin lines).
    pub boundaries: Vec<Vec<(f64, f64)>>,
    /// Lane centerlines, each with its intersection flag.
    pub lanes: Vec<(bool, Vec<(f64, f64)>)>,
    /// Other agents' observed past, the last point now.
    pub agents: Vec<Vec<(f64, f64)>>,
    pub history: Vec<(f64, f64)>,
    /// The observed future (empty without ground truth).
    pub truth: Vec<(f64, f64)>,
    pub proposals: Vec<Vec<(f64, f64)>>,
    pub refined: Vec<Vec<(f64, f64)>>,
    /// The smallest side of the view (metres).
    pub min_span: f64,
}

impl ScenePicture {
    /// Lanes, history, ground truth (its valid steps), proposals and `refined`'s trajectories of
    /// scene `s` of batch `b`.
    pub fn from_batch(b: &SceneBatch, s: usize, refined: &RefineOutput) -> Self {
        let (k, t) = (b.modes, b.steps);
        let h = b.history_steps().unwrap_or(0);
        let history = b
            .history
            .as_deref()
            .map(|v| pairs(&v[s * h * 2..(s + 1) * h * 2]))
            .unwrap_or_default();
        let truth =
            b.gt.as_deref()
                .map(|g| {
                    pairs(&g[s * t * 2..(s + 1) * t * 2])
                        .into_iter()
                        .enumerate()
                        .filter(|&(i, _)| b.gt_valid.as_ref().is_none_or(|v| v[s * t + i] == 1))
                        .map(|(_, p)| p)
                        .collect()
                })
                .unwrap_or_default();
        let proposals = pairs(b.traj_of(s)).chunks(t).map(<[_]>::to_vec).collect();
        let per = k * t * 2;
        let refined = pairs(&refined.traj[s * per..(s + 1) * per])
            .chunks(t)
            .map(<[_]>::to_vec)
            .collect();
        Self {
            lanes: lane_lines(b, s),
            history,
            truth,
            proposals,
            refined,
            min_span: 20.0,
            ..Self::default()
        }
    }
}

/// Scene `s` of a synthetic set: lanes, history, ground truth, the backbone's proposals and
/// `refined`'s output (with `note` on the schedule added to the caption).
pub fn scene(
    path: &Path,
    set: &SynthSet,
    s: usize,
    refined: &RefineOutput,
    note: Option<&str>,
) -> Result<()> {
    let info = &set.scenes[s];
    let what = match (
        info.behaviour.turn,
        info.behaviour.lane_change,
        info.behaviour.stops,
    ) {
        (Turn::Left, ..) => "turns left",
        (Turn::Right, ..) => "turns right",
        (_, true, _) => "changes lanes",
        (_, _, true) => "stops at a control",
        _ => "drives on",
    };
    let mut picture = ScenePicture::from_batch(&set.batch, s, refined);
    picture.caption = format!(
        "scene {s}: {}, agent {what}; refined: {}",
        info.kind.name(),
        iterations_note(refined.iterations[s], note)
    );
    draw_scene(path, &picture)
}

/// "N iteration(s)" and the schedule note, for captions.
pub fn iterations_note(iterations: i32, note: Option<&str>) -> String {
    format!(
        "{iterations} iteration{}{}",
        if iterations == 1 { "" } else { "s" },
        note.map(|n| format!(" ({n})")).unwrap_or_default()
    )
}

/// Draws `picture` as an SVG at `path`, in a square view around everything the agent did and
/// was predicted to do.
pub fn draw_scene(path: &Path, picture: &ScenePicture) -> Result<()> {
    let p = picture;
    let all = p
        .history
        .iter()
        .chain(&p.truth)
        .chain(p.proposals.iter().flatten())
        .chain(p.refined.iter().flatten());
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let span = (x1 - x0).max(y1 - y0).max(p.min_span) + 16.0;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (x0, x1, y0, y1) = (
        cx - span / 2.0,
        cx + span / 2.0,
        cy - span / 2.0,
        cy + span / 2.0,
    );

    let fail = failed(path);
    let root = SVGBackend::new(path, (760, 820)).into_drawing_area();
    root.fill(&WHITE).map_err(&fail)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&p.caption, ("sans-serif", 17))
        .margin(12)
        .x_label_area_size(34)
        .y_label_area_size(44)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(&fail)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE)
        .x_desc("x along the agent's heading (m)")
        .y_desc("y (m)")
        .draw()
        .map_err(&fail)?;
    let inside =
        |&(x, y): &(f64, f64)| x >= x0 - 5.0 && x <= x1 + 5.0 && y >= y0 - 5.0 && y <= y1 + 5.0;
    // Polygons are clipped to a margin around the view so that far vertices do not bend them.
    let clip = |polygon: &[(f64, f64)]| -> Vec<(f64, f64)> {
        let m = span;
        polygon
            .iter()
            .map(|&(x, y)| (x.clamp(x0 - m, x1 + m), y.clamp(y0 - m, y1 + m)))
            .collect()
    };
    for area in &p.areas {
        chart
            .draw_series(std::iter::once(Polygon::new(clip(area), AREA.filled())))
            .map_err(&fail)?;
    }
    for crossing in p.crossings.iter().filter(|c| c.iter().any(inside)) {
        chart
            .draw_series(std::iter::once(Polygon::new(
                clip(crossing),
                CROSSING.filled(),
            )))
            .map_err(&fail)?;
    }
    for line in p.boundaries.iter().filter(|l| l.iter().any(inside)) {
        chart
            .draw_series(LineSeries::new(line.clone(), BOUNDARY.stroke_width(1)))
            .map_err(&fail)?;
    }
    for (junction, line) in &p.lanes {
        if !line.iter().any(inside) {
            continue;
        }
        let color = if *junction { JUNCTION_LANE } else { LANE };
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(&fail)?;
    }
    for (i, past) in p.agents.iter().filter(|a| a.iter().any(inside)).enumerate() {
        let series = chart
            .draw_series(LineSeries::new(past.clone(), AGENT.stroke_width(2)))
            .map_err(&fail)?;
        if i == 0 {
            series.label("other agents (past, now)").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], AGENT.stroke_width(2))
            });
        }
        if let Some(&now) = past.last() {
            chart
                .draw_series(std::iter::once(Circle::new(now, 3, AGENT.filled())))
                .map_err(&fail)?;
        }
    }
    for (m, r) in p.refined.iter().enumerate() {
        let series = chart
            .draw_series(LineSeries::new(
                std::iter::once((0.0, 0.0)).chain(r.iter().copied()),
                REFINED.stroke_width(2),
            ))
            .map_err(&fail)?;
        if m == 0 {
            series.label("refined").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], REFINED.stroke_width(2))
            });
        }
    }
    for (m, q) in p.proposals.iter().enumerate() {
        let series = chart
            .draw_series(LineSeries::new(
                std::iter::once((0.0, 0.0)).chain(q.iter().copied()),
                PROPOSAL.stroke_width(2),
            ))
            .map_err(&fail)?;
        if m == 0 {
            series.label("backbone proposals").legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], PROPOSAL.stroke_width(2))
            });
        }
    }
    if !p.truth.is_empty() {
        chart
            .draw_series(LineSeries::new(
                std::iter::once((0.0, 0.0)).chain(p.truth.iter().copied()),
                TRUTH.stroke_width(3),
            ))
            .map_err(&fail)?
            .label("ground truth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], TRUTH.stroke_width(3)));
    }
    chart
        .draw_series(LineSeries::new(
            p.history.iter().copied(),
            HISTORY.stroke_width(3),
        ))
        .map_err(&fail)?
        .label("history")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], HISTORY.stroke_width(3)));
    chart
        .draw_series(std::iter::once(Circle::new(
            (0.0, 0.0),
            4,
            HISTORY.filled(),
        )))
        .map_err(&fail)?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(&fail)?;
    root.present().map_err(&fail)?;
    Ok(())
}
