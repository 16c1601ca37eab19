//! Multi-agent scene batches: agents that share their scene's map compute exactly what they
//! compute as one-agent scenes with that map (bit for bit, on the CPU paths, fixed, adaptive and
//! under a budget); files with `agent_offsets` round-trip and stream by whole scenes; a broken
//! multi-agent batch is refused naming the tensor, by the engine and by the file reader; and the
//! official model run agent by agent (tests/fixtures/agents) is reproduced.

use crate::common::{assert_official, assert_same, fixture, grouped, scenes, scratch};
use crate::cpu_adaptive::check_against_official;
use smartrefine::Error;
use smartrefine::engine::{Device, Engine};
use smartrefine::model::Weights;
use smartrefine::scene::{SceneBatch, SceneFile, read_batch, write_batch};
use smartrefine::schedule::{Policy, ScoreReduce, StopRule};

/// 32 agents of bench32 in scenes of 1 to 5 agents.
const SIZES: [usize; 10] = [1, 3, 2, 5, 4, 1, 4, 3, 5, 4];

fn engine(device: Device) -> Engine {
    let weights = Weights::load(&fixture("bench32.weights.safetensors")).expect("weights");
    Engine::new(weights, device).expect("engine")
}

#[test]
fn agents_sharing_a_map_equal_one_agent_scenes_on_every_cpu_path() {
    let multi = grouped(&scenes("bench32"), &SIZES);
    let alone = multi.one_agent_scenes();
    assert_eq!((multi.scenes(), multi.agents()), (10, 32));
    assert_eq!((alone.scenes(), alone.agents()), (32, 32));
    assert!(
        multi.lanes.len() < alone.lanes.len(),
        "the map is held once per scene, not once per agent"
    );
    for device in [Device::Reference, Device::Cpu] {
        let mut engine = engine(device);
        for (name, policy) in [
            ("fixed", Policy::fixed(5)),
            ("adaptive", Policy::default_adaptive(5)),
            ("budget 2", Policy::default_adaptive(5).with_budget(2.0)),
        ] {
            let a = engine.refine(&multi, &policy).expect("multi-agent");
            let b = engine.refine(&alone, &policy).expect("one agent per scene");
            assert_eq!(a.agents(), 32);
            assert_same(&format!("{device} {name}"), &a, &b);
            if name == "budget 2" {
                let spent: i32 = a.iterations.iter().sum();
                assert!(
                    spent <= 64,
                    "a budget of 2 spends at most 2 x 32 agent-iterations"
                );
            }
        }
    }
}

/// The official model agent by agent (tests/fixtures/agents: scenes of 1, 3 and 6 agents over
/// shared lanes, the official code run once per agent as a one-agent scene with its scene's
/// lanes, scripts/make_agents_fixture.py): the reference and fused paths refine the multi-agent
/// batch to those outputs, fixed and adaptive (each agent stopping where Algorithm 1 on the
/// official scores stops it).
#[test]
fn agents_sharing_a_map_reproduce_the_official_model_agent_by_agent() {
    let batch = scenes("agents");
    let sizes: Vec<usize> = (0..batch.scenes())
        .map(|s| batch.agent_range(s).len())
        .collect();
    assert_eq!(sizes, [1, 3, 6]);
    let weights = Weights::load(&fixture("agents.weights.safetensors")).expect("weights");
    let adaptive = Policy {
        reduce: ScoreReduce::Mean,
        stop: StopRule::Fall,
        ..Policy::adaptive(0.7, 5)
    };
    for device in [Device::Reference, Device::Cpu] {
        let mut engine = Engine::new(weights.clone(), device).expect("engine");
        let out = engine.refine(&batch, &Policy::fixed(5)).expect("fixed");
        assert_eq!(out.agents(), 10);
        assert_official(&format!("agents {device}"), &out, "agents");
        let out = engine.refine(&batch, &adaptive).expect("adaptive");
        // (skipped, stopped early, ran all 5), worked out from the official scores.
        assert_eq!(check_against_official("agents", &out, &adaptive), (3, 7, 0));
    }
}

#[test]
fn a_multi_agent_file_round_trips_and_streams_by_whole_scenes() {
    let multi = grouped(&scenes("bench32"), &SIZES);
    let path = scratch("multi-agent").join("scenes.safetensors");
    write_batch(&multi, &path).expect("write");
    assert_eq!(read_batch(&path).expect("read"), multi);
    let file = SceneFile::open(&path).expect("open");
    assert_eq!((file.scenes(), file.agents()), (10, 32));
    let chunk = file.chunk(3..6).expect("chunk");
    assert_eq!(chunk, multi.select(&[3, 4, 5]));
    assert_eq!(chunk.agents(), 5 + 4 + 1);
    assert_eq!(file.agent_range(3..6), 6..16);
}

#[test]
fn a_one_agent_file_is_written_as_it_was() {
    let path = fixture("bench32.scenes.safetensors");
    let batch = read_batch(&path).expect("read");
    assert!(!batch.is_multi_agent());
    let copy = scratch("one-agent-copy").join("scenes.safetensors");
    write_batch(&batch, &copy).expect("write");
    let (a, b) = (
        smartrefine::tensor_file::TensorFile::open(&path).expect("open"),
        smartrefine::tensor_file::TensorFile::open(&copy).expect("open"),
    );
    let mut names: Vec<&str> = a.names().collect();
    names.sort_unstable();
    let mut copied: Vec<&str> = b.names().collect();
    copied.sort_unstable();
    assert_eq!(names, copied, "no tensor added (no agent_offsets)");
    for name in names {
        assert_eq!(a.shape(name), b.shape(name), "{name}");
    }
}

fn refused(batch: &SceneBatch) -> (String, String) {
    let mut engine = engine(Device::Cpu);
    match engine.refine(batch, &Policy::fixed(1)) {
        Err(Error::Tensor {
            tensor, problem, ..
        }) => (tensor, problem),
        other => panic!("expected a tensor error, got {other:?}"),
    }
}

#[test]
fn broken_multi_agent_batches_are_refused_naming_the_tensor() {
    let good = grouped(&scenes("bench32"), &SIZES);
    let mut cases: Vec<(&str, SceneBatch, &str)> = Vec::new();
    let mut b = good.clone();
    b.agent_offsets = Some(vec![0, 3, 2, 32]);
    b.lane_offsets = vec![0, 10, 20, b.lanes.len()];
    cases.push(("offsets not ascending", b, "decreases"));
    let mut b = good.clone();
    let mut offsets = b.agent_offsets.clone().unwrap();
    offsets[2] = offsets[1];
    b.agent_offsets = Some(offsets);
    cases.push(("a scene with no agent", b, "no agent"));
    let mut b = good.clone();
    let mut offsets = b.agent_offsets.clone().unwrap();
    *offsets.last_mut().unwrap() = 31;
    b.agent_offsets = Some(offsets);
    cases.push(("an agent count that disagrees", b, "A = 32 agents"));
    let mut b = good.clone();
    b.agent_heading.pop();
    cases.push(("a per-agent tensor one short", b, "elements"));
    let mut b = good.clone();
    b.lane_offsets.pop();
    cases.push(("lane offsets of another scene count", b, "elements"));
    for (what, batch, words) in cases {
        let (tensor, problem) = refused(&batch);
        let want = match what {
            "a per-agent tensor one short" => "traj",
            "lane offsets of another scene count" => "lane_offsets",
            _ => "agent_offsets",
        };
        assert_eq!(tensor, want, "{what}: {problem}");
        assert!(problem.contains(words), "{what}: {problem}");
    }
}

/// `bench --one-agent-baseline` on a multi-agent file: agents/s, the map's bytes per scene, and
/// the same agents as one-agent scenes (each with a copy of its scene's lanes) beside them.
#[test]
fn bench_reports_agents_and_the_one_agent_baseline() {
    let weights = fixture("agents.weights.safetensors");
    let scenes = fixture("agents.scenes.safetensors");
    let (ok, out, err) = crate::common::smartrefine(&[
        "bench",
        "--weights",
        weights.to_str().unwrap(),
        "--scenes",
        scenes.to_str().unwrap(),
        "--device",
        "cpu",
        "--fixed",
        "--repeat",
        "2",
        "--one-agent-baseline",
        "--json",
    ]);
    assert!(ok, "{err}");
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        (json["scenes"].as_u64(), json["agents"].as_u64()),
        (Some(3), Some(10))
    );
    assert!(
        json["agents_per_sec"].as_f64().is_some_and(|v| v > 0.0),
        "{out}"
    );
    // 240, 240 and 294 lane points of 19 bytes, once per scene; one copy per agent alone.
    let bytes = 19.0 * (240 + 240 + 294) as f64;
    assert_eq!(json["map_bytes_per_scene"].as_f64(), Some(bytes / 3.0));
    let baseline = &json["one_agent_baseline"];
    assert_eq!(baseline["lane_point_bytes"].as_f64(), Some(bytes));
    assert_eq!(
        baseline["one_agent_lane_point_bytes"].as_u64(),
        Some(19 * (240 + 3 * 240 + 6 * 294))
    );
    assert_eq!(baseline["same_neighbours"], true);
    let ratio = baseline["time_ratio"].as_f64().unwrap();
    assert!(ratio.is_finite() && ratio > 0.0, "{out}");
    // Without the flag, no baseline.
    let (ok, out, _) = crate::common::smartrefine(&[
        "bench",
        "--weights",
        weights.to_str().unwrap(),
        "--scenes",
        scenes.to_str().unwrap(),
        "--device",
        "cpu",
        "--repeat",
        "1",
        "--json",
    ]);
    assert!(ok);
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(json["one_agent_baseline"].is_null(), "{out}");
}
