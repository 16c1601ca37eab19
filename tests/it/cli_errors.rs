//! Bad input: every case exits with code 2 and one line naming the file, the tensor and the
//! problem, and leaves no output behind (an existing output file stays as it was).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::*;
use safetensors::Dtype;

const BIN: &str = env!("CARGO_BIN_EXE_smartrefine");

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn refine(weights: &Path, scenes: &Path, out: &Path) -> Run {
    let o = Command::new(BIN)
        .args(["refine", "--device", "cpu", "--fixed", "--weights"])
        .arg(weights)
        .arg("--scenes")
        .arg(scenes)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    Run {
        code: o.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Writes the argo1 scenes with `edit` applied, runs refine on them and checks the failure.
fn rejects(test: &str, edit: impl FnOnce(&mut RawFile), must_mention: &[&str]) {
    let dir = scratch(test);
    let scenes = dir.join("scenes.safetensors");
    let mut raw = RawFile::load(&fixture("argo1.scenes.safetensors"));
    edit(&mut raw);
    raw.save(&scenes);
    expect_failure(
        &fixture("argo1.weights.safetensors"),
        &scenes,
        &dir,
        must_mention,
    );
}

fn expect_failure(weights: &Path, scenes: &Path, dir: &Path, must_mention: &[&str]) {
    let out: PathBuf = dir.join("out.safetensors");
    let r = refine(weights, scenes, &out);
    assert_eq!(r.code, 2, "exit code; stderr: {}", r.stderr);
    let lines: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line of error, got: {}", r.stderr);
    for word in must_mention {
        assert!(
            lines[0].contains(word),
            "`{}` does not mention `{word}`",
            lines[0]
        );
    }
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    assert!(!out.exists(), "no output may be written");
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left behind");
}

#[test]
fn missing_file() {
    let dir = scratch("missing_file");
    expect_failure(
        &fixture("argo1.weights.safetensors"),
        &dir.join("nope.safetensors"),
        &dir,
        &["nope.safetensors", "cannot read"],
    );
}

#[test]
fn truncated_file() {
    let dir = scratch("truncated_file");
    let bytes = std::fs::read(fixture("argo1.scenes.safetensors")).unwrap();
    let scenes = dir.join("cut.safetensors");
    std::fs::write(&scenes, &bytes[..bytes.len() / 2]).unwrap();
    expect_failure(
        &fixture("argo1.weights.safetensors"),
        &scenes,
        &dir,
        &["cut.safetensors", "not a valid safetensors file"],
    );
}

#[test]
fn not_a_safetensors_file() {
    let dir = scratch("not_safetensors");
    let scenes = dir.join("notes.txt");
    std::fs::write(&scenes, "these are not tensors\n").unwrap();
    expect_failure(
        &fixture("argo1.weights.safetensors"),
        &scenes,
        &dir,
        &["notes.txt", "not a valid safetensors file"],
    );
}

/// Scene files edited one way each: the case's scratch name, the edit, what the error must say.
type Edit = fn(&mut RawFile);

/// The raw bytes of tensor `name`.
fn bytes<'a>(r: &'a mut RawFile, name: &str) -> &'a mut Vec<u8> {
    &mut r.tensors.iter_mut().find(|t| t.0 == name).unwrap().3
}

#[test]
fn edited_scene_files_are_rejected_naming_the_problem() {
    let cases: [(&str, Edit, &[&str]); 10] = [
        (
            "missing_tensor",
            |r| {
                r.remove("lane_vectors");
            },
            &["scenes.safetensors", "lane_vectors", "missing"],
        ),
        (
            "wrong_dtype",
            |r| {
                let (shape, data) = r.get_f32("lane_positions");
                let l = shape[0];
                r.set_f32("lane_turn_direction", vec![l], &data[..l]);
            },
            &["lane_turn_direction", "dtype F32", "U8"],
        ),
        (
            "wrong_shape",
            |r| {
                let (shape, data) = r.get_f32("agent_origin");
                r.set_f32("agent_origin", vec![shape[0] * 2], &data);
            },
            &["agent_origin", "shape [16]", "expected [8, 2]"],
        ),
        (
            "embed_width",
            |r| {
                let (shape, data) = r.get_f32("embed");
                let half: Vec<f32> = data
                    .chunks(shape[2])
                    .flat_map(|c| c[..64].to_vec())
                    .collect();
                r.set_f32("embed", vec![shape[0], shape[1], 64], &half);
            },
            &["embed", "D = 64", "D = 128"],
        ),
        (
            "offsets_start",
            |r| {
                let t = bytes(r, "lane_offsets");
                t[..8].copy_from_slice(&1i64.to_le_bytes());
            },
            &["lane_offsets", "starts at"],
        ),
        (
            "offsets_decrease",
            |r| {
                let t = bytes(r, "lane_offsets");
                t[16..24].copy_from_slice(&1i64.to_le_bytes());
            },
            &["lane_offsets", "decreases"],
        ),
        (
            "offsets_past",
            |r| {
                let t = bytes(r, "lane_offsets");
                let n = t.len();
                t[n - 8..].copy_from_slice(&100_000i64.to_le_bytes());
            },
            &["lane_offsets", "past L"],
        ),
        (
            "nan_coordinates",
            |r| {
                let (shape, mut data) = r.get_f32("lane_positions");
                data[7] = f32::NAN;
                r.set_f32("lane_positions", shape, &data);
            },
            &["lane_positions", "NaN", "finite"],
        ),
        (
            "inf_embedding",
            |r| {
                let (shape, mut data) = r.get_f32("embed");
                data[3] = f32::INFINITY;
                r.set_f32("embed", shape, &data);
            },
            &["embed", "inf", "finite"],
        ),
        (
            "turn_direction",
            |r| {
                let t = bytes(r, "lane_turn_direction");
                t[5] = 3;
            },
            &["lane_turn_direction", "element 5 is 3", "at most 2"],
        ),
    ];
    for (name, edit, must_mention) in cases {
        rejects(name, edit, must_mention);
    }
}

#[test]
fn steps_disagree_with_the_weights() {
    let dir = scratch("steps_disagree");
    expect_failure(
        &fixture("argo1.weights.safetensors"),
        &fixture("av2.scenes.safetensors"),
        &dir,
        &["av2.scenes.safetensors", "traj", "T = 60", "T = 30"],
    );
}

#[test]
fn modes_disagree_with_weights_that_name_their_k() {
    let dir = scratch("modes_disagree");
    let weights = dir.join("k5.weights.safetensors");
    let mut w = RawFile::load(&fixture("argo1.weights.safetensors"));
    w.metadata.insert("num_modes".into(), "5".into());
    w.save(&weights);
    expect_failure(
        &weights,
        &fixture("argo1.scenes.safetensors"),
        &dir,
        &["traj", "K = 6", "K = 5"],
    );
}

#[test]
fn lane_offsets_as_int32_are_accepted() {
    let dir = scratch("offsets_i32");
    let scenes = dir.join("scenes.safetensors");
    let mut raw = RawFile::load(&fixture("argo1.scenes.safetensors"));
    let t = raw
        .tensors
        .iter()
        .find(|t| t.0 == "lane_offsets")
        .unwrap()
        .clone();
    let as_i32: Vec<u8> =
        t.3.chunks(8)
            .flat_map(|c| (i64::from_le_bytes(c.try_into().unwrap()) as i32).to_le_bytes())
            .collect();
    raw.set("lane_offsets", Dtype::I32, t.2, as_i32);
    raw.save(&scenes);
    let r = refine(
        &fixture("argo1.weights.safetensors"),
        &scenes,
        &dir.join("out.safetensors"),
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
}

#[test]
fn an_existing_output_survives_a_failed_run() {
    let dir = scratch("existing_output");
    let out = dir.join("out.safetensors");
    std::fs::write(&out, b"previous result").unwrap();
    let r = refine(
        &fixture("argo1.weights.safetensors"),
        &fixture("av2.scenes.safetensors"),
        &out,
    );
    assert_eq!(r.code, 2);
    assert_eq!(std::fs::read(&out).unwrap(), b"previous result");
}

#[test]
fn empty_batch_gives_a_valid_empty_output() {
    let dir = scratch("empty_batch");
    let scenes = dir.join("empty.safetensors");
    let mut raw = RawFile::load(&fixture("argo1.scenes.safetensors"));
    raw.set_f32("traj", vec![0, 6, 30, 2], &[])
        .set_f32("embed", vec![0, 6, 128], &[])
        .set_f32("agent_origin", vec![0, 2], &[])
        .set_f32("agent_heading", vec![0], &[])
        .set_f32("lane_positions", vec![0, 2], &[])
        .set_f32("lane_vectors", vec![0, 2], &[])
        .set_f32("gt", vec![0, 30, 2], &[])
        .set("lane_is_intersection", Dtype::U8, vec![0], vec![])
        .set("lane_turn_direction", Dtype::U8, vec![0], vec![])
        .set("lane_traffic_control", Dtype::U8, vec![0], vec![])
        .set(
            "lane_offsets",
            Dtype::I64,
            vec![1],
            0i64.to_le_bytes().to_vec(),
        );
    raw.save(&scenes);
    let out = dir.join("out.safetensors");
    let r = refine(&fixture("argo1.weights.safetensors"), &scenes, &out);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("refined 0 scenes"), "{}", r.stdout);
    let o = smartrefine::scene::RefineOutput::read(&out).unwrap();
    assert_eq!(
        (o.agents(), o.modes, o.steps, o.segments, o.max_iterations),
        (0, 6, 30, 2, 5)
    );
}

#[test]
fn bad_weights_name_the_tensor_and_both_shapes() {
    let dir = scratch("bad_weights");
    let weights = dir.join("w.safetensors");
    let mut w = RawFile::load(&fixture("argo1.weights.safetensors"));
    let (_, data) = w.get_f32("target_al_encoder.1.lin_v.weight");
    w.set_f32("target_al_encoder.1.lin_v.weight", vec![32, 128], &data);
    w.save(&weights);
    expect_failure(
        &weights,
        &fixture("argo1.scenes.safetensors"),
        &dir,
        &[
            "w.safetensors",
            "target_al_encoder.1.lin_v.weight",
            "[32, 128]",
            "[64, 64]",
        ],
    );
}

/// `refine` with extra options on the argo1 fixtures.
fn refine_with(options: &[&str], out: &Path) -> Run {
    let o = Command::new(BIN)
        .args(["refine", "--device", "cpu", "--weights"])
        .arg(fixture("argo1.weights.safetensors"))
        .arg("--scenes")
        .arg(fixture("argo1.scenes.safetensors"))
        .arg("--out")
        .arg(out)
        .args(options)
        .output()
        .unwrap();
    Run {
        code: o.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

#[test]
fn a_negative_or_non_finite_budget_is_refused() {
    let dir = scratch("bad_budget");
    let out = dir.join("out.safetensors");
    for bad in ["-1", "NaN", "inf", "-0.5"] {
        let r = refine_with(&["--budget", bad], &out);
        assert_eq!(r.code, 2, "--budget {bad}: stderr {}", r.stderr);
        let lines: Vec<&str> = r.stderr.lines().collect();
        assert_eq!(lines.len(), 1, "one line of error, got: {}", r.stderr);
        assert!(
            lines[0].contains("--budget") && lines[0].contains("at least 0"),
            "{}",
            lines[0]
        );
        assert!(!out.exists(), "no output for --budget {bad}");
    }
    // The demo refuses before it generates anything.
    let o = Command::new(BIN)
        .args([
            "demo", "--scenes", "2", "--device", "cpu", "--budget", "2,-3",
        ])
        .arg("--out")
        .arg(dir.join("demo"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--budget -3"), "{stderr}");
    assert!(!dir.join("demo").exists());
}

#[test]
fn a_budget_bounds_the_iterations_refine_reports() {
    let dir = scratch("cli-budget");
    let out = dir.join("out.safetensors");
    let r = refine_with(
        &["--budget", "1.5", "--fixed", "--score-reduce", "top"],
        &out,
    );
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout.contains("(budget 1.5: 12 of 12 agent-iterations)"),
        "{}",
        r.stdout
    );
    let o = smartrefine::scene::RefineOutput::read(&out).unwrap();
    assert_eq!(o.iterations.iter().sum::<i32>(), 12, "floor(1.5 x 8)");
    let r = refine_with(&["--score-reduce", "median"], &out);
    assert_eq!(r.code, 2);
    assert!(
        r.stderr.contains("mean, max, min, top or weighted"),
        "{}",
        r.stderr
    );
}

/// Output into a pipe that closes early (`smartrefine info | head -1`) ends the command quietly:
/// no panic message, whatever the exit.
#[test]
fn a_closed_output_pipe_is_not_a_panic() {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = Command::new(BIN)
        .args(["info", "--weights"])
        .arg(fixture("argo1.weights.safetensors"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 1];
    let mut stdout = child.stdout.take().unwrap();
    stdout.read_exact(&mut first).unwrap();
    drop(stdout);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "stderr: {stderr}");
}
