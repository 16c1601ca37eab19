//! The command line end to end on synthetic scenes: `synth` writes a batch that `eval` and
//! `refine` take as it is, and `demo` prints its tables and writes every picture; the demo's
//! Fig. 4 points for capped adaptive runs equal real capped runs.

use crate::common::{refine_on_cpu, repo, scratch, smartrefine};

use std::path::PathBuf;

#[test]
fn synth_batches_feed_refine_and_eval() {
    let dir = scratch("synth");
    let scenes = dir.join("scenes.safetensors");
    let pred = dir.join("pred.safetensors");
    let s = scenes.to_str().unwrap();
    let (ok, out, err) = smartrefine(&[
        "synth", "--config", "av2", "--scenes", "6", "--seed", "3", "--out", s,
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("6 scenes (av2: H = 50, T = 60"), "{out}");
    let (ok, out, err) = smartrefine(&["eval", "--scenes", s]);
    assert!(ok && out.contains("minFDE"), "{out}{err}");
    let (ok, _, err) = refine_on_cpu(
        "weights/av2-untrained.safetensors",
        s,
        pred.to_str().unwrap(),
        &["--fixed"],
    );
    assert!(ok, "{err}");
    let (ok, out, err) = smartrefine(&["eval", "--scenes", s, "--pred", pred.to_str().unwrap()]);
    assert!(ok && out.contains("scenes        6"), "{out}{err}");
    assert!(out.contains("smoothness") && out.contains("(gt)"), "{out}");
    let (ok, out, err) = smartrefine(&[
        "eval",
        "--scenes",
        s,
        "--pred",
        pred.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    for key in ["minFDE", "smoothness", "smoothness_gt"] {
        assert!(
            json[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {out}"
        );
    }
    // The wrong horizon for the weights is a clear error, not a panic.
    let (ok, _, err) = smartrefine(&[
        "refine",
        "--weights",
        "weights/argo1-untrained.safetensors",
        "--scenes",
        s,
        "--out",
        pred.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("T = 60"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_prints_the_table_and_writes_every_picture() {
    let dir = scratch("demo");
    let (ok, out, err) = smartrefine(&[
        "demo",
        "--scenes",
        "6",
        "--pictures",
        "2",
        "--device",
        "cpu",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "demo failed:\n{out}\n{err}");
    assert!(
        out.contains("weights/argo1-lanes.safetensors")
            && out.contains("TRAINED on synthetic argo1 scenes with the lanes backbone")
            && out.contains("lanes backbone), weights")
            && !out.contains("UNTRAINED")
            && !out.contains("trained behind the"),
        "uses the shipped trained weights and says so:\n{out}"
    );
    for row in [
        "run",
        "backbone alone",
        "fixed 1",
        "fixed 5",
        "adaptive 0.5 max",
        "budget 2 (0.5 max)",
        "smoothness",
        "MFLOPs/scene",
        "scenes/s",
        "ground truth: smoothness",
        "adaptive 0.5 max, I' = 1..5",
        "budget B = 1..5",
        "low (target < 0.2)",
        "high (target > 0.8)",
        "iteration 5",
        "5 vs 4",
        "calibration of the quality score",
        "correlation",
        "AUC",
    ] {
        assert!(out.contains(row), "output lacks `{row}`:\n{out}");
    }
    let pictures: Vec<PathBuf> = out
        .lines()
        .map(str::trim)
        .filter(|l| l.ends_with(".svg"))
        .map(PathBuf::from)
        .collect();
    assert_eq!(
        pictures.len(),
        5,
        "two scenes, accuracy, scores and calibration:\n{out}"
    );
    for name in [
        "accuracy-vs-iterations.svg",
        "quality-scores.svg",
        "calibration.svg",
    ] {
        assert!(
            pictures.contains(&dir.join(name)),
            "{name} missing from\n{out}"
        );
    }
    for p in &pictures {
        let text = std::fs::read_to_string(p).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("</svg>") && text.len() > 2000,
            "{}",
            p.display()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_budget_rows_follow_the_budget_list() {
    let dir = scratch("demo-budgets");
    let (ok, out, err) = smartrefine(&[
        "demo",
        "--scenes",
        "5",
        "--pictures",
        "0",
        "--device",
        "cpu",
        "--threshold",
        "0.5",
        "--score-reduce",
        "top",
        "--budget",
        "0.5,3",
        "--budget-split",
        "even",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "demo failed:\n{out}\n{err}");
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("budget ") && !l.starts_with("budget B"))
        .collect();
    assert_eq!(rows.len(), 2, "two budget rows:\n{out}");
    assert!(rows[0].starts_with("budget 0.5 "), "{out}");
    assert!(rows[1].starts_with("budget 3 "), "{out}");
    // 0.5 x 5 scenes: floor(2.5) = 2 scene-iterations, 0.40 per scene (no scene stops or is
    // skipped at its first iteration with these weights).
    assert!(rows[0].contains(" 0.40 "), "{}", rows[0]);
    assert!(out.contains("budget B = 1..5 (0.5 top, even)"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn capped_adaptive_points_equal_real_capped_runs() {
    use smartrefine::data::synth::SynthConfig;
    use smartrefine::data::synthetic_set;
    use smartrefine::demo::capped;
    use smartrefine::engine::{Device, Engine};
    use smartrefine::model::Weights;
    use smartrefine::schedule::{Policy, ScoreReduce};

    let weights = Weights::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/weights/argo1-synth.safetensors"
    )))
    .unwrap();
    let n = weights.config.iterations;
    let set = synthetic_set(SynthConfig::ARGO1, 40, 3);
    let mut engine = Engine::new(weights, Device::Cpu).unwrap();
    let fixed: Vec<_> = (1..=n)
        .map(|i| engine.refine(&set.batch, &Policy::fixed(i)).unwrap())
        .collect();
    for reduce in [ScoreReduce::Min, ScoreReduce::Weighted] {
        let full = Policy {
            reduce,
            ..Policy::adaptive(0.5, n)
        };
        let uncapped = engine.refine(&set.batch, &full).unwrap();
        for cap in 1..n {
            let want = engine
                .refine(
                    &set.batch,
                    &Policy {
                        max_iterations: cap,
                        ..full.clone()
                    },
                )
                .unwrap();
            let got = capped(&set.batch, &uncapped, &fixed, cap).unwrap();
            let what = format!("{reduce} capped at {cap}");
            assert_eq!(got.iterations, want.iterations, "{what}");
            assert_eq!(got.edges, want.edges, "{what}");
            assert_eq!(got.traj, want.traj, "{what}");
            assert_eq!(got.pi, want.pi, "{what}");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got.scores), bits(&want.scores), "{what}");
            assert_eq!(bits(&got.scale), bits(&want.scale), "{what}");
        }
    }
}

#[test]
fn demo_says_when_the_weights_are_untrained() {
    let dir = scratch("demo-untrained");
    let (ok, out, err) = smartrefine(&[
        "demo",
        "--scenes",
        "4",
        "--pictures",
        "0",
        "--device",
        "cpu",
        "--weights",
        "weights/argo1-untrained.safetensors",
        "--markdown",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "demo failed:\n{out}\n{err}");
    assert!(
        out.contains("UNTRAINED") && !out.contains("TRAINED on"),
        "says that the weights are untrained:\n{out}"
    );
    assert!(
        out.lines().any(|l| l.starts_with("| fixed 5 ")),
        "--markdown prints Markdown rows:\n{out}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `demo --av2 DIR --agents scored`: every scored agent of the two shared scenarios, the
/// multi-agent table and one picture per scenario; `--agents` takes a count only for synthetic
/// scenes and `focal` / `scored` only with `--av2`.
#[test]
fn demo_refines_every_scored_agent_of_real_scenarios() {
    let dir = scratch("demo-av2-agents");
    let av2 = repo("tests/data/av2");
    let av2 = av2.to_str().unwrap();
    let out_dir = dir.to_str().unwrap();
    let (ok, out, err) = smartrefine(&[
        "demo", "--av2", av2, "--agents", "scored", "--device", "cpu", "--out", out_dir,
    ]);
    assert!(ok, "{out}\n{err}");
    assert!(out.contains("2 scenes, 5 agents"), "{out}");
    for line in [
        "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca  pittsburgh       3       3",
        "1 cyclist, 1 vehicle, 1 pedestrian",
        "0a1e6f0a-1817-4a98-b02e-db8c9327d151  austin           2       2",
    ] {
        assert!(out.contains(line), "no `{line}` in\n{out}");
    }
    for run in [
        "backbone",
        "SmartRefine, fixed 5",
        "SmartRefine, adaptive (default)",
    ] {
        let row = out.lines().find(|l| l.starts_with(run)).expect(run);
        let numbers: Vec<f64> = row[run.len()..]
            .split_whitespace()
            .filter_map(|v| v.parse().ok())
            .collect();
        assert!(numbers.len() >= 8, "{row}");
        assert!(
            numbers[..7].iter().all(|v| v.is_finite() && *v >= 0.0),
            "{row}"
        );
    }
    for id in [
        "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca",
        "0a1e6f0a-1817-4a98-b02e-db8c9327d151",
    ] {
        let path = dir.join(format!("av2-agents-{id}.svg"));
        assert!(out.contains(path.to_str().unwrap()), "{out}");
        let svg = std::fs::read_to_string(&path).unwrap();
        for label in ["history (dot: now)", "ground truth", "the best world"] {
            assert!(svg.contains(label), "{id}: no `{label}` in the picture");
        }
    }
    // The combinations that mean nothing are refused, saying what to pass.
    let (ok, _, err) = smartrefine(&["demo", "--av2", av2, "--agents", "8", "--out", out_dir]);
    assert!(
        !ok && err.contains("--av2 takes --agents focal or scored"),
        "{err}"
    );
    let (ok, _, err) = smartrefine(&["demo", "--agents", "scored", "--out", out_dir]);
    assert!(!ok && err.contains("add --av2 DIR"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
