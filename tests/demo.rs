//! The command line end to end on synthetic scenes: `synth` writes a batch that `eval` and
//! `refine` take as it is, and `demo` prints its table and writes every picture.

use std::path::PathBuf;
use std::process::Command;

fn smartrefine(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_smartrefine"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("smartrefine-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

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
    let (ok, _, err) = smartrefine(&[
        "refine",
        "--weights",
        "weights/av2-untrained.safetensors",
        "--device",
        "cpu",
        "--scenes",
        s,
        "--out",
        pred.to_str().unwrap(),
        "--fixed",
    ]);
    assert!(ok, "{err}");
    let (ok, out, err) = smartrefine(&["eval", "--scenes", s, "--pred", pred.to_str().unwrap()]);
    assert!(ok && out.contains("scenes        6"), "{out}{err}");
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
        out.contains("weights/argo1-synth.safetensors")
            && out.contains("TRAINED on synthetic argo1 scenes")
            && !out.contains("UNTRAINED"),
        "uses the shipped trained weights and says so:\n{out}"
    );
    for row in [
        "run",
        "backbone alone",
        "fixed 1",
        "fixed 5",
        "adaptive 0.5",
        "MFLOPs/scene",
        "scenes/s",
    ] {
        assert!(out.contains(row), "table lacks `{row}`:\n{out}");
    }
    let pictures: Vec<PathBuf> = out
        .lines()
        .map(str::trim)
        .filter(|l| l.ends_with(".svg"))
        .map(PathBuf::from)
        .collect();
    assert_eq!(pictures.len(), 4, "two scenes, accuracy and scores:\n{out}");
    for name in ["accuracy-vs-iterations.svg", "quality-scores.svg"] {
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
