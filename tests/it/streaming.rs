//! Files a chunk of scenes at a time: `refine`, `eval` and `av2-submit` give the same outputs
//! whatever `--chunk` is (the output file to the byte, the metrics to the bit, the submission
//! row for row), the same as the library on the whole batch; a chunk that fails leaves nothing
//! behind; a budget holds in every chunk.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::*;
use parquet::file::reader::{FileReader, SerializedFileReader};
use smartrefine::data::synth::SynthConfig;
use smartrefine::data::synthetic_set;
use smartrefine::engine::{Device, Engine};
use smartrefine::model::Weights;
use smartrefine::scene::{RefineOutput, SceneFile, chunk_ranges, read_batch, write_batch};
use smartrefine::schedule::Policy;

const BIN: &str = env!("CARGO_BIN_EXE_smartrefine");

fn run(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(BIN).args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `refine` on the CPU with the av2 weights over `scenes`; the caller adds the rest.
fn refine_args(scenes: &Path) -> Vec<&str> {
    vec![
        "refine",
        "--device",
        "cpu",
        "--weights",
        WEIGHTS,
        "--scenes",
        s(scenes),
    ]
}

fn ok(args: &[&str]) -> String {
    let (code, stdout, stderr) = run(args);
    assert_eq!(code, 0, "{args:?}: {stderr}");
    stdout
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// 23 synthetic av2 scenes (the shipped av2 weights' shape), written to `dir`.
fn av2_scenes(dir: &Path) -> PathBuf {
    let path = dir.join("scenes.safetensors");
    write_batch(&synthetic_set(SynthConfig::AV2, 23, 7).batch, &path).unwrap();
    path
}

const WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/av2-lanes.safetensors");

#[test]
fn refine_and_eval_do_not_depend_on_the_chunk() {
    let dir = scratch("refine");
    let scenes = av2_scenes(&dir);
    for policy in [&["--fixed"][..], &[][..]] {
        let mut files = Vec::new();
        let mut reports = Vec::new();
        for chunk in ["1", "5", "23", "4096"] {
            let out = dir.join(format!("out-{chunk}.safetensors"));
            let mut args = vec!["refine", "--device", "cpu", "--weights", WEIGHTS];
            args.extend(["--scenes", s(&scenes), "--out", s(&out), "--chunk", chunk]);
            args.extend(policy);
            ok(&args);
            files.push(std::fs::read(&out).unwrap());
            let eval = ["eval", "--scenes", s(&scenes), "--pred", s(&out), "--json"];
            reports.push(ok(&[&eval[..], &["--chunk", chunk]].concat()));
        }
        assert!(
            files.windows(2).all(|w| w[0] == w[1]),
            "{policy:?}: files differ"
        );
        assert!(
            reports.windows(2).all(|w| w[0] == w[1]),
            "{policy:?}: {reports:?}"
        );

        // The same as the library on the whole batch.
        let batch = read_batch(&scenes).unwrap();
        let weights = Weights::load(Path::new(WEIGHTS)).unwrap();
        let iterations = weights.config.iterations;
        let mut engine = Engine::new(weights, Device::Cpu).unwrap();
        let policy = if policy.is_empty() {
            Policy::default_adaptive(iterations)
        } else {
            Policy::fixed(iterations)
        };
        let whole = engine.refine(&batch, &policy).unwrap();
        let read = RefineOutput::read(&dir.join("out-1.safetensors")).unwrap();
        assert_eq!(
            bits(&read),
            bits(&whole),
            "{policy:?}: the library's output"
        );
    }
}

/// Every number of an output as bits (outputs hold NaN where nothing ran).
fn bits(o: &RefineOutput) -> Vec<u32> {
    let f = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let i = |v: &[i32]| v.iter().map(|&x| x as u32).collect::<Vec<_>>();
    [
        f(&o.traj),
        f(&o.scale),
        f(&o.pi),
        f(&o.scores),
        i(&o.iterations),
        i(&o.edges),
    ]
    .concat()
}

#[test]
fn chunks_read_what_the_whole_file_holds() {
    let dir = scratch("chunks");
    let scenes = av2_scenes(&dir);
    let whole = read_batch(&scenes).unwrap();
    let file = SceneFile::open(&scenes).unwrap();
    assert_eq!(file.scenes(), 23);
    for range in chunk_ranges(23, 4) {
        let chunk = file.chunk(range.clone()).unwrap();
        let indices: Vec<usize> = range.collect();
        assert_eq!(chunk, whole.select(&indices));
    }
    assert_eq!(file.chunk(0..23).unwrap(), whole);
}

#[test]
fn submissions_do_not_depend_on_the_chunk() {
    let dir = scratch("submit");
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/av2");
    let scenes = dir.join("real.safetensors");
    let pred = dir.join("real.pred.safetensors");
    ok(&["av2", "--root", root, "--out", s(&scenes)]);
    ok(&[&refine_args(&scenes)[..], &["--out", s(&pred)]].concat());
    let rows = |chunk: &str| -> Vec<String> {
        let out = dir.join(format!("sub-{chunk}.parquet"));
        ok(&[
            "av2-submit",
            "--scenes",
            s(&scenes),
            "--pred",
            s(&pred),
            "--out",
            s(&out),
            "--chunk",
            chunk,
        ]);
        let reader = SerializedFileReader::new(std::fs::File::open(&out).unwrap()).unwrap();
        reader
            .get_row_iter(None)
            .unwrap()
            .map(|row| row.unwrap().to_string())
            .collect()
    };
    let (one, all) = (rows("1"), rows("4096"));
    assert_eq!(one.len(), 12);
    assert_eq!(one, all);
}

#[test]
fn a_failing_chunk_leaves_nothing_behind() {
    let dir = scratch("failing");
    let scenes = av2_scenes(&dir);
    // A NaN in the last scene's proposals: the first chunks refine, the last fails.
    let mut raw = RawFile::load(&scenes);
    let (shape, mut traj) = raw.get_f32("traj");
    let last = traj.len() - 1;
    traj[last] = f32::NAN;
    raw.set_f32("traj", shape, &traj);
    raw.save(&scenes);
    let out = dir.join("out.safetensors");
    std::fs::write(&out, b"an earlier output").unwrap();
    let args = refine_args(&scenes);
    let (code, _, stderr) = run(&[&args[..], &["--out", s(&out), "--chunk", "5"]].concat());
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("scenes 20..23") && stderr.contains("traj"),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"an earlier output");
    let leftovers = std::fs::read_dir(&dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".tmp")
        })
        .count();
    assert_eq!(leftovers, 0);
}

#[test]
fn a_budget_holds_in_every_chunk() {
    let dir = scratch("budget");
    let scenes = av2_scenes(&dir);
    let out = dir.join("out.safetensors");
    let args = refine_args(&scenes);
    ok(&[
        &args[..],
        &["--out", s(&out), "--chunk", "5", "--budget", "1.5"],
    ]
    .concat());
    let iterations = RefineOutput::read(&out).unwrap().iterations;
    for range in chunk_ranges(23, 5) {
        let spent: i32 = iterations[range.clone()].iter().sum();
        let allowed = (1.5 * range.len() as f64 + 1e-6).floor() as i32;
        assert!(spent <= allowed, "scenes {range:?}: {spent} > {allowed}");
    }
}

/// Copies the shipped scenarios into `root` beside a broken one (its parquet cut in half).
fn root_with_a_broken_scenario(dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/av2");
    let root = dir.join("root");
    let mut names: Vec<_> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    names.sort();
    for (i, scenario) in names.iter().enumerate() {
        let to = root.join(scenario.file_name().unwrap());
        std::fs::create_dir_all(&to).unwrap();
        for f in std::fs::read_dir(scenario).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, to.join(f.file_name().unwrap())).unwrap();
        }
        if i == 0 {
            // A broken copy sorted between the two good ones.
            let broken = root.join(format!(
                "{}-broken",
                scenario.file_name().unwrap().to_string_lossy()
            ));
            std::fs::create_dir_all(&broken).unwrap();
            for f in std::fs::read_dir(scenario).unwrap() {
                let f = f.unwrap().path();
                let mut bytes = std::fs::read(&f).unwrap();
                if f.extension().is_some_and(|x| x == "parquet") {
                    bytes.truncate(bytes.len() / 2);
                }
                std::fs::write(broken.join(f.file_name().unwrap()), bytes).unwrap();
            }
        }
    }
    root
}

#[test]
fn shards_give_what_one_batch_gives() {
    let dir = scratch("shards");
    let root = root_with_a_broken_scenario(&dir);
    let (one, shards) = (dir.join("one.safetensors"), dir.join("shards"));
    let (code, _, stderr) = run(&["av2", "--root", s(&root), "--out", s(&one)]);
    assert_eq!(code, 0, "{stderr}");
    let (code, stdout, stderr) = run(&[
        "av2",
        "--root",
        s(&root),
        "--out",
        s(&shards),
        "--shard-size",
        "2",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stderr.contains("skipped") && stderr.contains("-broken"),
        "names the broken one: {stderr}"
    );
    assert!(stdout.contains("2 scenes in 2 shards"), "{stdout}");
    let index = smartrefine::scene::ShardIndex::read(&shards).unwrap();
    assert_eq!(index.scenes, 2);
    assert_eq!(index.skipped.len(), 1);

    // The shards hold the single batch's scenes, in order.
    let whole = read_batch(&one).unwrap();
    let files = smartrefine::scene::scene_inputs(&[shards.clone()]).unwrap();
    let mut start = 0;
    for file in &files {
        let part = read_batch(file).unwrap();
        let indices: Vec<usize> = (start..start + part.scenes()).collect();
        assert_eq!(part, whole.select(&indices));
        start += part.scenes();
    }
    assert_eq!(start, whole.scenes());

    // Refined, scored and submitted over the shards as over the batch.
    let (pred_one, preds) = (dir.join("one.pred.safetensors"), dir.join("preds"));
    ok(&[&refine_args(&one)[..], &["--out", s(&pred_one)]].concat());
    ok(&[&refine_args(&shards)[..], &["--out", s(&preds)]].concat());
    let eval_one = ok(&[
        "eval",
        "--scenes",
        s(&one),
        "--pred",
        s(&pred_one),
        "--json",
    ]);
    let eval_shards = ok(&[
        "eval",
        "--scenes",
        s(&shards),
        "--pred",
        s(&preds),
        "--json",
    ]);
    assert_eq!(eval_one, eval_shards);
    let rows = |scenes: &Path, pred: &Path, name: &str| -> Vec<String> {
        let out = dir.join(name);
        ok(&[
            "av2-submit",
            "--scenes",
            s(scenes),
            "--pred",
            s(pred),
            "--out",
            s(&out),
        ]);
        let reader = SerializedFileReader::new(std::fs::File::open(&out).unwrap()).unwrap();
        reader
            .get_row_iter(None)
            .unwrap()
            .map(|r| r.unwrap().to_string())
            .collect()
    };
    let glob = dir.join("shards/shard-*.safetensors");
    assert_eq!(
        rows(&one, &pred_one, "one.parquet"),
        rows(&shards, &preds, "shards.parquet")
    );
    assert_eq!(
        rows(&one, &pred_one, "one.parquet"),
        rows(&glob, &preds, "glob.parquet")
    );

    // --strict fails on the broken scenario and writes nothing.
    let strict = dir.join("strict");
    let (code, _, _) = run(&[
        "av2",
        "--root",
        s(&root),
        "--out",
        s(&strict),
        "--shard-size",
        "2",
        "--strict",
    ]);
    assert_eq!(code, 2);
    assert!(!strict.exists());
}
