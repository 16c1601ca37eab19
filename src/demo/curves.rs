//! The data of the paper's Fig. 4: minFDE against mean iterations, one curve for fixed
//! refinement (the backbone, then 1..I iterations), one per adaptive configuration over the
//! iteration caps I' = 1..I (each point: the run with `--max-iterations I'`), and one over
//! compute budgets.
//!
//! An adaptive run capped at I' is derived exactly from the uncapped run and the fixed runs,
//! without refining again: scene s of the capped run runs min(n_s, I') iterations (n_s: the
//! uncapped run's; the skip rule does not depend on the cap and the stop rule looks only back),
//! and a scene's state after n iterations is the fixed-n run's (scenes are independent of the
//! batch they are in). `tests/demo.rs` checks this against real capped runs.

use super::table::{TableStyle, layout};
use crate::error::{Error, Result};
use crate::metrics::{Metrics, evaluate};
use crate::scene::{RefineOutput, SceneBatch};

/// What a curve varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CurveKind {
    /// The backbone, then fixed 1..I iterations.
    Fixed,
    /// One adaptive configuration over the caps I' = 1..I.
    Adaptive,
    /// Budgets of B iterations per scene.
    Budget,
}

/// One run of a curve.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// What the run varies: the iterations (fixed), the cap I' (adaptive) or the budget B.
    pub setting: f64,
    pub mean_iterations: f64,
    pub metrics: Metrics,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    pub label: String,
    pub kind: CurveKind,
    pub points: Vec<Point>,
}

/// The point of `out` at `setting`.
pub fn point(batch: &SceneBatch, out: &RefineOutput, setting: f64) -> Result<Point> {
    let s = out.agents().max(1) as f64;
    Ok(Point {
        setting,
        mean_iterations: out.iterations.iter().map(|&i| f64::from(i)).sum::<f64>() / s,
        metrics: evaluate(batch, &out.traj, Some(&out.pi))?,
    })
}

/// The adaptive run `adaptive` (uncapped: `fixed.len()` iterations at most) capped at `cap`
/// iterations, from the fixed runs (`fixed[n - 1]`: n iterations on every scene).
pub fn capped(
    batch: &SceneBatch,
    adaptive: &RefineOutput,
    fixed: &[RefineOutput],
    cap: usize,
) -> Result<RefineOutput> {
    let (s, k) = (adaptive.agents(), adaptive.modes);
    let (t, n) = (adaptive.steps, adaptive.segments);
    let full = adaptive.max_iterations;
    if cap == 0 || cap > full || fixed.len() < full || batch.scenes() != s {
        return Err(Error::Input(format!(
            "cannot cap a run of {full} iterations at {cap} from {} fixed runs",
            fixed.len()
        )));
    }
    let mut out = RefineOutput::new(s, k, t, n, cap);
    let per = k * t * 2;
    for scene in 0..s {
        let ran = (adaptive.iterations[scene].max(0) as usize).min(cap);
        out.iterations[scene] = ran as i32;
        let scores = &adaptive.scores[scene * (full + 1) * k..][..(ran + 1) * k];
        out.scores[scene * (cap + 1) * k..][..(ran + 1) * k].copy_from_slice(scores);
        let (traj, scale, pi) = match ran {
            0 => (
                &adaptive.traj[scene * per..][..per],
                &adaptive.scale[scene * per..][..per],
                &adaptive.pi[scene * k..][..k],
            ),
            r => {
                let f = &fixed[r - 1];
                let edges = &f.edges[scene * r * n * k..][..r * n * k];
                out.edges[scene * cap * n * k..][..r * n * k].copy_from_slice(edges);
                (
                    &f.traj[scene * per..][..per],
                    &f.scale[scene * per..][..per],
                    &f.pi[scene * k..][..k],
                )
            }
        };
        out.traj[scene * per..][..per].copy_from_slice(traj);
        out.scale[scene * per..][..per].copy_from_slice(scale);
        out.pi[scene * k..][..k].copy_from_slice(pi);
    }
    Ok(out)
}

/// The curves as a table: one row per curve, one column per setting (1..), each cell
/// "minFDE (mean iterations)"; the fixed curve's backbone point is in the results table.
pub fn render_curves(curves: &[Curve], style: TableStyle) -> String {
    let columns = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.setting))
        .filter(|&x| x > 0.0)
        .fold(Vec::<f64>::new(), |mut all, x| {
            if !all.contains(&x) {
                all.push(x);
            }
            all
        });
    let mut columns = columns;
    columns.sort_by(f64::total_cmp);
    let names: Vec<String> = std::iter::once("curve (I' or B:)".to_string())
        .chain(columns.iter().map(|x| format!("{x}")))
        .collect();
    let header: Vec<&str> = names.iter().map(String::as_str).collect();
    let cells: Vec<Vec<String>> = curves
        .iter()
        .map(|c| {
            std::iter::once(c.label.clone())
                .chain(columns.iter().map(|&x| {
                    c.points
                        .iter()
                        .find(|p| p.setting == x)
                        .map_or("-".to_string(), |p| {
                            format!("{:.3} ({:.2})", p.metrics.min_fde, p.mean_iterations)
                        })
                }))
                .collect()
        })
        .collect();
    layout(&header, &cells, style)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point_at(setting: f64, fde: f64) -> Point {
        Point {
            setting,
            mean_iterations: setting,
            metrics: Metrics {
                min_fde: fde,
                ..Metrics::default()
            },
        }
    }

    #[test]
    fn curves_table_has_a_column_per_setting() {
        let curves = [
            Curve {
                label: "fixed".into(),
                kind: CurveKind::Fixed,
                points: vec![point_at(0.0, 2.0), point_at(1.0, 1.5), point_at(2.0, 1.25)],
            },
            Curve {
                label: "budget".into(),
                kind: CurveKind::Budget,
                points: vec![point_at(1.0, 1.4)],
            },
        ];
        let text = render_curves(&curves, TableStyle::Text);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        assert!(lines[0].contains("curve") && lines[0].trim_end().ends_with('2'));
        assert!(lines[2].contains("1.500 (1.00)") && lines[2].contains("1.250 (2.00)"));
        assert!(lines[3].contains("1.400 (1.00)") && lines[3].trim_end().ends_with('-'));
    }

    #[test]
    fn capping_takes_each_scene_to_the_fixed_state_at_its_count() {
        let (k, t, n) = (1, 1, 1);
        let fixed: Vec<RefineOutput> = (1..=3)
            .map(|i| {
                let mut o = RefineOutput::new(2, k, t, n, i);
                o.traj = vec![i as f32; 2 * 2];
                o.pi = vec![10.0 * i as f32; 2];
                o.iterations = vec![i as i32; 2];
                o.edges = vec![i as i32; 2 * i];
                o
            })
            .collect();
        let mut adaptive = RefineOutput::new(2, k, t, n, 3);
        adaptive.iterations = vec![3, 0];
        adaptive.traj = vec![3.0, 3.0, -1.0, -1.0];
        adaptive.scores = vec![0.1, 0.2, 0.3, 0.4, 0.5, f32::NAN, f32::NAN, f32::NAN];
        let batch = {
            let mut b = SceneBatch::empty(k, t, 1);
            b.agent_heading = vec![0.0; 2];
            b
        };
        let c = capped(&batch, &adaptive, &fixed, 2).unwrap();
        assert_eq!(c.iterations, vec![2, 0]);
        assert_eq!(c.traj, vec![2.0, 2.0, -1.0, -1.0]);
        assert_eq!(c.pi[0], 20.0);
        assert_eq!(&c.scores[..4], &[0.1, 0.2, 0.3, 0.5]);
        assert!(c.scores[4..].iter().all(|v| v.is_nan()));
        assert_eq!(c.edges, vec![2, 2, 0, 0]);
        assert!(capped(&batch, &adaptive, &fixed, 4).is_err());
    }
}
