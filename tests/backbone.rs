//! The built-in backbone: shapes and ranges, determinism, the kinematics it reads from a
//! history, and its accuracy on a fixed synthetic set.

use smartrefine::data::backbone::{FEATURES, MODES, estimate, propose};
use smartrefine::data::synth::{DT, SynthConfig};
use smartrefine::data::{propose_f32, synthetic_set};
use smartrefine::metrics::evaluate;

/// A history of `h` steps on a circle of radius `r` (straight when infinite) at `speed`,
/// ending at the origin heading along +x.
fn arc(h: usize, speed: f64, r: f64) -> Vec<[f64; 2]> {
    (0..h)
        .map(|i| {
            let back = (h - 1 - i) as f64 * DT * speed;
            if r.is_infinite() {
                [-back, 0.0]
            } else {
                let a = back / r;
                [-r * a.sin(), r * (1.0 - a.cos())]
            }
        })
        .collect()
}

#[test]
fn shapes_ranges_and_probabilities() {
    for (h, t) in [(20, 30), (50, 60)] {
        let p = propose(&arc(h, 9.0, 40.0), None, t);
        assert_eq!(p.traj.len(), MODES * t * 2);
        assert_eq!(p.embed.len(), MODES * FEATURES);
        assert_eq!(p.prob.len(), MODES);
        assert!((p.prob.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(p.traj.iter().chain(&p.embed).all(|v| v.is_finite()));
        assert!(p.embed.iter().all(|v| v.abs() <= 5.0));
        // Each mode's one-hot slot is set in its own feature row.
        for m in 0..MODES {
            assert_eq!(p.embed[m * FEATURES + 24 + m], 1.0);
        }
    }
    // Degenerate inputs still give well-formed output.
    let standing = propose(&vec![[0.0, 0.0]; 20], None, 30);
    assert!(
        standing.traj[..60].iter().all(|&v| v == 0.0),
        "constant velocity at rest stays"
    );
    assert_eq!(propose(&[], None, 30).traj.len(), MODES * 60);
}

#[test]
fn reads_speed_and_yaw_rate_from_the_history() {
    let k = estimate(&arc(20, 10.0, f64::INFINITY), &[true; 20]);
    assert!(
        (k.speed - 10.0).abs() < 1e-9 && k.yaw_rate.abs() < 1e-9,
        "{k:?}"
    );
    let k = estimate(&arc(20, 8.0, 40.0), &[true; 20]);
    assert!((k.speed - 8.0).abs() < 0.05, "{k:?}");
    assert!((k.yaw_rate - 8.0 / 40.0).abs() < 0.01, "{k:?}");
    // Constant velocity continues the line; constant yaw rate continues the circle.
    let p = propose(&arc(20, 10.0, f64::INFINITY), None, 30);
    let end = &p.traj[58..60];
    assert!(
        (end[0] - 30.0).abs() < 1e-4 && end[1].abs() < 1e-4,
        "{end:?}"
    );
    let r = 40.0;
    let p = propose(&arc(20, 8.0, r), None, 30);
    let ctrv = &p.traj[3 * 60..4 * 60];
    let (x, y) = (f64::from(ctrv[58]), f64::from(ctrv[59]));
    let off_circle = (x * x + (y - r) * (y - r)).sqrt() - r;
    assert!(off_circle.abs() < 0.3, "{off_circle} m off the circle");
    // Gaps in the history are skipped.
    let mut valid = [true; 20];
    valid[17] = false;
    valid[18] = false;
    let k = estimate(&arc(20, 10.0, f64::INFINITY), &valid);
    assert!((k.speed - 10.0).abs() < 1e-9);
}

#[test]
fn deterministic_and_reproducible_from_a_batch() {
    let set = synthetic_set(SynthConfig::ARGO1, 30, 4);
    let b = &set.batch;
    let h = b.history_steps().unwrap();
    for s in 0..b.scenes() {
        let history = &b.history.as_ref().unwrap()[s * h * 2..(s + 1) * h * 2];
        let again = propose_f32(history, b.steps);
        assert_eq!(again.traj, b.traj_of(s));
        assert_eq!(again.embed, b.embed_of(s));
        assert_eq!(
            again.prob,
            b.prob.as_ref().unwrap()[s * MODES..(s + 1) * MODES]
        );
    }
}

#[test]
fn accuracy_on_a_fixed_set_is_in_its_measured_band() {
    // Measured on these sets (seed 2024, 400 scenes): argo1 minFDE 1.60 m, av2 6.54 m. The bands
    // leave +-10% for deliberate tuning; a change outside them changes what refinement sees.
    for (config, lo, hi) in [
        (SynthConfig::ARGO1, 1.44, 1.76),
        (SynthConfig::AV2, 5.9, 7.2),
    ] {
        let set = synthetic_set(config, 400, 2024);
        let m = evaluate(&set.batch, &set.batch.traj, None).unwrap();
        eprintln!(
            "{config}: minADE {:.3} minFDE {:.3} MR {:.3} brier {:.3}",
            m.min_ade, m.min_fde, m.miss_rate, m.brier_min_fde
        );
        assert!(
            (lo..hi).contains(&m.min_fde),
            "{config}: minFDE {}",
            m.min_fde
        );
        // Imperfect on purpose: it misses often enough for refinement to matter.
        assert!(m.miss_rate > 0.1, "{config}: MR {}", m.miss_rate);
    }
}
