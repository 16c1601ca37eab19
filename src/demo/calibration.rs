//! How well the quality score is calibrated, beside the paper's Fig. 5: per state, the mean
//! predicted score of the best mode against the mean training target and their correlation over
//! scenes; a reliability curve (states after the backbone's pooled, predicted scores in ten bins,
//! each bin's mean target); and the AUC of Algorithm 1's stop signal (how much the reduced score
//! fell at an iteration) against the iterations that did not pay (the best mode's summed error fell
//! by at most 1 cm per valid step). The targets and the tracked mode are `cohorts`'.

use std::path::Path;

use plotters::prelude::*;

use super::cohorts::{Track, targets, track};
use super::iterations::TOLERANCE;
use super::plots::{PROPOSAL, REFINED, failed};
use super::table::{TableStyle, layout};
use crate::error::Result;
use crate::metrics::probabilities;
use crate::scene::{RefineOutput, SceneBatch};
use crate::schedule::ScoreReduce;

/// Bins of the reliability curve over [0, 1].
const BINS: usize = 10;

/// One state's calibration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StateCalibration {
    pub state: usize,
    pub predicted: f64,
    pub target: f64,
    /// Pearson correlation of predicted and target over scenes (NaN where either is constant).
    pub correlation: f64,
}

/// One bin of the reliability curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReliabilityBin {
    pub low: f64,
    pub high: f64,
    pub count: usize,
    pub predicted: f64,
    pub target: f64,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Calibration {
    pub scenes: usize,
    pub states: Vec<StateCalibration>,
    pub reliability: Vec<ReliabilityBin>,
    /// AUC of the fall of the reduced score as the signal that an iteration did not pay.
    pub stop_auc: f64,
    /// Share of the iterations (scenes x I) that did not pay.
    pub no_gain_share: f64,
}

fn correlation(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx > 0.0 && syy > 0.0 {
        sxy / (sxx * syy).sqrt()
    } else {
        f64::NAN
    }
}

/// P(signal of a positive > signal of a negative), ties counting half; NaN without both.
fn auc(positive: &[f64], negative: &[f64]) -> f64 {
    if positive.is_empty() || negative.is_empty() {
        return f64::NAN;
    }
    let mut all: Vec<(f64, bool)> = positive.iter().map(|&v| (v, true)).collect();
    all.extend(negative.iter().map(|&v| (v, false)));
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut rank_sum, mut i) = (0.0, 0);
    while i < all.len() {
        let mut j = i;
        while j < all.len() && all[j].0 == all[i].0 {
            j += 1;
        }
        let mid = (i + j + 1) as f64 / 2.0; // the mean of ranks i + 1 ..= j
        rank_sum += mid * all[i..j].iter().filter(|x| x.1).count() as f64;
        i = j;
    }
    let p = positive.len() as f64;
    (rank_sum - p * (p + 1.0) / 2.0) / (p * negative.len() as f64)
}

/// The calibration of the scores of the fixed runs (`fixed[n - 1]`: n iterations on every
/// scene; the last holds every state's scores), Algorithm 1's signal reduced with `reduce`.
pub fn calibration(batch: &SceneBatch, fixed: &[RefineOutput], reduce: ScoreReduce) -> Calibration {
    let Some(last) = fixed.last() else {
        return Calibration::default();
    };
    let k = batch.modes;
    let mut states: Vec<&[f32]> = vec![&batch.traj];
    states.extend(fixed.iter().map(|o| o.traj.as_slice()));
    let prob = probabilities(batch, None);
    let width = (last.max_iterations + 1) * k;
    let tracks: Vec<(usize, Track)> = (0..batch.scenes())
        .filter_map(|s| track(batch, s, &states, last).map(|t| (s, t)))
        .collect();
    let n = states.len();
    let mut out = Calibration {
        scenes: tracks.len(),
        ..Calibration::default()
    };
    let goals: Vec<Vec<f64>> = tracks.iter().map(|(_, t)| targets(t)).collect();
    for i in 0..n {
        let p: Vec<f64> = tracks.iter().map(|(_, t)| t.states[i].1).collect();
        let t: Vec<f64> = goals.iter().map(|g| g[i]).collect();
        let m = p.len().max(1) as f64;
        out.states.push(StateCalibration {
            state: i,
            predicted: p.iter().sum::<f64>() / m,
            target: t.iter().sum::<f64>() / m,
            correlation: correlation(&p, &t),
        });
    }
    let mut bins = vec![(0usize, 0.0, 0.0); BINS];
    for ((_, t), g) in tracks.iter().zip(&goals) {
        for (&(_, q), &goal) in t.states.iter().zip(g).skip(1) {
            let b = ((q * BINS as f64).floor().max(0.0) as usize).min(BINS - 1);
            bins[b].0 += 1;
            bins[b].1 += q;
            bins[b].2 += goal;
        }
    }
    out.reliability = bins
        .iter()
        .enumerate()
        .filter(|(_, b)| b.0 > 0)
        .map(|(j, b)| ReliabilityBin {
            low: j as f64 / BINS as f64,
            high: (j + 1) as f64 / BINS as f64,
            count: b.0,
            predicted: b.1 / b.0 as f64,
            target: b.2 / b.0 as f64,
        })
        .collect();
    let (mut no_gain, mut gain) = (Vec::new(), Vec::new());
    for (s, t) in &tracks {
        // Mode probabilities for the reduction: the batch's (only `Top` and `Weighted` read them).
        let p = &prob[s * k..(s + 1) * k];
        let reduced = |i: usize| f64::from(reduce.apply(&last.scores[s * width + i * k..][..k], p));
        let tolerance = f64::from(TOLERANCE) * t.valid_steps as f64;
        for i in 1..n {
            let fall = reduced(i - 1) - reduced(i);
            if t.states[i].0 < t.states[i - 1].0 - tolerance {
                gain.push(fall);
            } else {
                no_gain.push(fall);
            }
        }
    }
    out.no_gain_share = no_gain.len() as f64 / (no_gain.len() + gain.len()).max(1) as f64;
    out.stop_auc = auc(&no_gain, &gain);
    out
}

/// The calibration as a table: one row per state, then the AUC line.
pub fn render_calibration(c: &Calibration, style: TableStyle) -> String {
    let header = ["state", "predicted score", "target score", "correlation"];
    let cells: Vec<Vec<String>> = c
        .states
        .iter()
        .map(|s| {
            vec![
                if s.state == 0 {
                    "backbone".into()
                } else {
                    format!("iteration {}", s.state)
                },
                format!("{:.3}", s.predicted),
                format!("{:.3}", s.target),
                format!("{:.3}", s.correlation),
            ]
        })
        .collect();
    format!(
        "{}\nstop decision (the reduced score falls) against iterations that do not pay (best-mode \
         error down by at most 1 cm per step, {:.1}% of them): AUC {:.3}\n",
        layout(&header, &cells, style),
        100.0 * c.no_gain_share,
        c.stop_auc
    )
}

type DrawResult = std::result::Result<(), DrawingAreaErrorKind<std::io::Error>>;

/// Left: mean predicted (solid) and target (dashed) score of every scene's best mode per state,
/// with the correlation; right: the reliability curve against the diagonal.
pub fn draw_calibration(path: &Path, c: &Calibration) -> Result<()> {
    let fail = failed(path);
    let root = SVGBackend::new(path, (1200, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(&fail)?;
    let panels = root.split_evenly((1, 2));
    per_state(&panels[0], c).map_err(&fail)?;
    reliability(&panels[1], c).map_err(&fail)?;
    root.present().map_err(&fail)?;
    Ok(())
}

fn per_state(
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    c: &Calibration,
) -> DrawResult {
    let last = c.states.len().saturating_sub(1).max(1) as f64;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("quality score of the best mode, all {} scenes", c.scenes),
            ("sans-serif", 19),
        )
        .margin(14)
        .x_label_area_size(42)
        .y_label_area_size(52)
        .build_cartesian_2d(-0.2..last + 0.2, 0.0..1.25)?;
    chart
        .configure_mesh()
        .x_desc("state (0: backbone, i: after iteration i)")
        .y_desc("mean score")
        .x_labels(last as usize + 2)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .draw()?;
    let predicted: Vec<(f64, f64)> = c
        .states
        .iter()
        .map(|s| (s.state as f64, s.predicted))
        .collect();
    let target: Vec<(f64, f64)> = c
        .states
        .iter()
        .map(|s| (s.state as f64, s.target))
        .collect();
    let solid = REFINED.stroke_width(3);
    chart
        .draw_series(LineSeries::new(predicted.clone(), solid))?
        .label("predicted")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], solid));
    chart.draw_series(
        predicted
            .iter()
            .map(|&p| Circle::new(p, 4, REFINED.filled())),
    )?;
    let dashed = PROPOSAL.stroke_width(2);
    chart
        .draw_series(DashedLineSeries::new(target, 8, 5, dashed))?
        .label("target (training's definition)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], dashed));
    chart.draw_series(c.states.iter().map(|s| {
        Text::new(
            format!("r={:.2}", s.correlation),
            (s.state as f64 - 0.15, 0.06),
            ("sans-serif", 13).into_font(),
        )
    }))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

fn reliability(
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    c: &Calibration,
) -> DrawResult {
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("reliability, states 1..I (stop AUC {:.3})", c.stop_auc),
            ("sans-serif", 19),
        )
        .margin(14)
        .x_label_area_size(42)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc("predicted score (bins of 0.1, mean)")
        .y_desc("mean target in the bin")
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .draw()?;
    let grey = RGBColor(150, 150, 150).stroke_width(1);
    chart.draw_series(LineSeries::new(vec![(0.0, 0.0), (1.0, 1.0)], grey))?;
    let curve: Vec<(f64, f64)> = c
        .reliability
        .iter()
        .map(|b| (b.predicted, b.target))
        .collect();
    chart.draw_series(LineSeries::new(curve.clone(), REFINED.stroke_width(3)))?;
    chart.draw_series(curve.iter().map(|&p| Circle::new(p, 4, REFINED.filled())))?;
    chart.draw_series(c.reliability.iter().map(|b| {
        Text::new(
            format!("{}", b.count),
            (b.predicted + 0.01, b.target - 0.04),
            ("sans-serif", 12).into_font(),
        )
    }))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auc_counts_ties_half() {
        assert_eq!(auc(&[3.0, 4.0], &[1.0, 2.0]), 1.0);
        assert_eq!(auc(&[1.0], &[2.0]), 0.0);
        assert_eq!(auc(&[1.0], &[1.0]), 0.5);
        assert!((auc(&[1.0, 3.0], &[2.0]) - 0.5).abs() < 1e-12);
        assert!(auc(&[], &[1.0]).is_nan());
    }

    #[test]
    fn correlation_of_lines() {
        assert!((correlation(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]) - 1.0).abs() < 1e-12);
        assert!((correlation(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(correlation(&[1.0, 1.0], &[0.0, 1.0]).is_nan());
    }

    /// One mode, one step; scene 0: errors 3, 1, 2 (targets 0, 1, 0.5), scene 1: 0.5, 1, 2.
    #[test]
    fn per_state_means_bins_and_the_stop_signal() {
        let mut b = SceneBatch::empty(1, 1, 1);
        b.agent_heading = vec![0.0; 2];
        b.gt = Some(vec![0.0; 4]);
        b.traj = vec![3.0, 0.0, 0.5, 0.0];
        let scores = [0.1, 0.9, 0.4, 0.8, 0.6, 0.3];
        let fixed: Vec<RefineOutput> = [[1.0, 1.0], [2.0, 2.0]]
            .iter()
            .enumerate()
            .map(|(i, x)| {
                let mut o = RefineOutput::new(2, 1, 1, 1, i + 1);
                o.traj = vec![x[0], 0.0, x[1], 0.0];
                o.scores = scores[..2 * (i + 2)].to_vec();
                if i == 1 {
                    o.scores = scores.to_vec();
                }
                o
            })
            .collect();
        let c = calibration(&b, &fixed, ScoreReduce::Max);
        assert_eq!(c.scenes, 2);
        // State 1: predicted 0.9 (scene 0) and 0.6 (scene 1); targets 1 and ~0.667.
        assert!((c.states[1].predicted - 0.75).abs() < 1e-6);
        assert!((c.states[1].target - (1.0 + 2.0 / 3.0) / 2.0).abs() < 1e-5);
        assert!((c.states[1].correlation - 1.0).abs() < 1e-9);
        // Bins of states 1..2: 0.9, 0.4 (scene 0), 0.6, 0.3 (scene 1).
        assert_eq!(c.reliability.iter().map(|b| b.count).sum::<usize>(), 4);
        // Iterations: scene 0 gains at 1 (fall -0.8), not at 2 (fall 0.5); scene 1 gains at
        // neither (falls 0.2, 0.3): no-gain signals 0.5, 0.2, 0.3 against the gain's -0.8.
        assert!((c.no_gain_share - 0.75).abs() < 1e-12);
        assert_eq!(c.stop_auc, 1.0);
        let text = render_calibration(&c, TableStyle::Text);
        assert!(text.contains("AUC 1.000"), "{text}");
    }
}
