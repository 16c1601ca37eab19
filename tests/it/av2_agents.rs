//! Argoverse 2's scored agents (`--agents scored`) on the shared scenarios (`tests/data/av2`):
//! which tracks become agents, their frames, the one map per scene, each agent's own proposals,
//! the multi-agent submission (worlds) read back, and the joint metrics against the av2 API.
//!
//! Reference values were read with pandas (`object_category >= 2` rows at `timestep == 49`).

use crate::common::{refine_on_cpu, scratch, smartrefine};

use std::path::{Path, PathBuf};

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::{Field, RowAccessor};
use smartrefine::data::av2::submission::{
    SubmissionWriter, mode_probabilities, world_order, world_probabilities,
};
use smartrefine::data::av2::{
    Av2Error, PRESENT, Scenario, av2_batch, av2_scored_batch, load, load_all, load_all_scored,
    load_scored, locate, read_map, read_scenario, scored_scene,
};
use smartrefine::data::backbone::Backbone;
use smartrefine::scene::{RefineOutput, ShardIndex, read_batch};

const AUSTIN: &str = "0a1e6f0a-1817-4a98-b02e-db8c9327d151";
const PITTSBURGH: &str = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca";

/// A scored track at step 49, as pandas reads it.
struct Scored {
    track: &'static str,
    category: i64,
    object_type: &'static str,
    position: [f64; 2],
    heading: f64,
}

/// Per scenario, its scored tracks valid at step 49: the focal track first, then the others in
/// the file's order.
const SCORED: [(&str, &[Scored]); 2] = [
    (
        PITTSBURGH,
        &[
            Scored {
                track: "89320",
                category: 3,
                object_type: "cyclist",
                position: [1949.3979618477363, 635.8674057084376],
                heading: -2.4115441596646754,
            },
            Scored {
                track: "89205",
                category: 2,
                object_type: "vehicle",
                position: [1991.176170380235, 676.3342680384226],
                heading: -2.4359138132430944,
            },
            Scored {
                track: "89247",
                category: 2,
                object_type: "pedestrian",
                position: [1954.9972573823288, 640.6153293271606],
                heading: -2.473710680065191,
            },
        ],
    ),
    (
        AUSTIN,
        &[
            Scored {
                track: "138951",
                category: 3,
                object_type: "vehicle",
                position: [-421.9219115808992, 1445.48246131829],
                heading: 1.489601601953002,
            },
            Scored {
                track: "139344",
                category: 2,
                object_type: "vehicle",
                position: [-428.1876802635862, 1354.4275310165137],
                heading: 1.592964505606048,
            },
        ],
    ),
];

fn data(parts: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(parts)
}

fn folders() -> Vec<PathBuf> {
    SCORED
        .iter()
        .map(|(id, _)| data(&format!("av2/{id}")))
        .collect()
}

#[test]
fn the_scored_agents_are_the_focal_and_scored_tracks_valid_at_the_present() {
    for (id, want) in SCORED {
        let (_, scene) = load_scored(&data(&format!("av2/{id}"))).unwrap();
        assert_eq!(scene.agents.len(), want.len(), "{id}");
        assert_eq!(scene.left_out, 0, "every scored track has a row at step 49");
        let focal = &want[0];
        for (agent, w) in scene.agents.iter().zip(want) {
            let id_of = &agent.identity;
            assert_eq!(
                (id_of.scenario_id.as_str(), id_of.track_id.as_str()),
                (id, w.track)
            );
            assert_eq!(
                id_of.world_offset, focal.position,
                "the scene frame's origin"
            );
            assert_eq!(
                (agent.category, agent.object_type.as_str()),
                (w.category, w.object_type)
            );
            assert_eq!(agent.heading, w.heading as f32);
            let scene_frame = [
                (w.position[0] - focal.position[0]) as f32,
                (w.position[1] - focal.position[1]) as f32,
            ];
            assert_eq!(agent.origin, scene_frame);
            // Its own frame: the present is its origin, its past behind it.
            let now = agent.history[PRESENT];
            assert!(now[0].hypot(now[1]) < 1e-4, "{id} {}: {now:?}", w.track);
            assert_eq!(agent.history.len(), 50);
            assert!(agent.history_valid.iter().all(|&v| v));
            let future = agent.future.as_ref().expect("the val split has futures");
            assert_eq!(future.len(), 60);
            assert!(agent.future_valid.iter().all(|&v| v));
        }
    }
}

#[test]
fn the_focal_agent_is_the_focal_scene_and_the_map_covers_every_agent() {
    for (id, want) in SCORED {
        let dir = data(&format!("av2/{id}"));
        let focal = load(&dir).unwrap().scene;
        let (_, scored) = load_scored(&dir).unwrap();
        let first = &scored.agents[0];
        assert_eq!(first.identity, focal.identity);
        assert_eq!(first.origin, [0.0, 0.0]);
        assert_eq!(
            (&first.history, &first.history_valid),
            (&focal.history, &focal.history_valid)
        );
        assert_eq!(
            (&first.future, &first.future_valid),
            (&focal.future, &focal.future_valid)
        );
        assert_eq!(first.graph, focal.graph);
        // Every focal lane point is in the scene's map (which may hold more: other agents' lanes).
        let points: std::collections::HashSet<[u32; 2]> = scored
            .lanes
            .positions
            .iter()
            .map(|p| p.map(f32::to_bits))
            .collect();
        assert!(scored.lanes.len() >= focal.lanes.len());
        assert!(
            focal
                .lanes
                .positions
                .iter()
                .all(|p| points.contains(&p.map(f32::to_bits)))
        );
        // Every agent has lane points near it (a pedestrian sees the vehicle lanes).
        for (agent, w) in scored.agents.iter().zip(want) {
            let nearest = scored
                .lanes
                .positions
                .iter()
                .map(|p| (p[0] - agent.origin[0]).hypot(p[1] - agent.origin[1]))
                .fold(f32::INFINITY, f32::min);
            assert!(nearest < 10.0, "{id} {}: {nearest} m", w.track);
        }
    }
}

#[test]
fn a_scored_batch_has_each_agents_own_proposals_over_one_map_per_scene() {
    let dirs = folders();
    let loaded = load_all_scored(&dirs, &mut |_| {});
    assert!(loaded.skipped.is_empty());
    let (batch, offsets) = av2_scored_batch(&loaded.scenes, Backbone::Lanes);
    assert_eq!(
        offsets,
        vec![0, 3, 5],
        "3 agents in Pittsburgh, 2 in Austin"
    );
    let a = 5;
    assert_eq!(batch.agent_heading.len(), a);
    assert_eq!(batch.traj.len(), a * 6 * 60 * 2);
    assert_eq!(batch.embed.len(), a * 6 * 128);
    assert_eq!(batch.prob.as_ref().unwrap().len(), a * 6);
    assert_eq!(batch.history.as_ref().unwrap().len(), a * 50 * 2);
    assert_eq!(batch.gt.as_ref().unwrap().len(), a * 60 * 2);
    assert_eq!(
        batch.metadata.get("agents").map(String::as_str),
        Some("scored")
    );
    let lanes: Vec<usize> = loaded.scenes.iter().map(|s| s.lanes.len()).collect();
    assert_eq!(batch.lane_offsets, vec![0, lanes[0], lanes[0] + lanes[1]]);
    assert_eq!(
        batch.lanes.len(),
        lanes[0] + lanes[1],
        "the map once per scene"
    );
    let ids = batch.ids.as_ref().unwrap();
    let tracks: Vec<&str> = ids.iter().map(|i| i.track_id.as_str()).collect();
    assert_eq!(tracks, ["89320", "89205", "89247", "138951", "139344"]);

    // Each agent's proposals are the backbone's for it alone: the focal agents' equal the focal
    // batch's rows, and the others differ from them.
    let focal = av2_batch(&load_all(&dirs, &mut |_| {}).scenes, Backbone::Lanes);
    let n = 6 * 60 * 2;
    for (scene, &first) in offsets[..2].iter().enumerate() {
        assert_eq!(batch.traj_of(first), focal.traj_of(scene));
        assert_eq!(batch.embed_of(first), focal.embed_of(scene));
        assert_eq!(
            batch.gt.as_ref().unwrap()[first * 120..][..120],
            focal.gt.as_ref().unwrap()[scene * 120..][..120]
        );
    }
    assert_ne!(batch.traj[n..2 * n], batch.traj[..n]);
    // The proposals start where each agent is (its frame's origin).
    for agent in 0..a {
        let t = batch.traj_of(agent);
        assert!(t[0].hypot(t[1]) < 3.0, "agent {agent}: first step at {t:?}");
    }
}

/// (scenario, track, probability, xs, ys) rows of a submission.
type Row = (String, String, f64, Vec<f64>, Vec<f64>);

fn read_rows(bytes: Vec<u8>) -> Vec<Row> {
    let path = scratch("rows").join("submission.parquet");
    std::fs::write(&path, bytes).unwrap();
    read_submission(&path)
}

fn read_submission(path: &Path) -> Vec<Row> {
    let reader = SerializedFileReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let list = |row: &parquet::record::Row, i: usize| -> Vec<f64> {
        row.get_list(i)
            .unwrap()
            .elements()
            .iter()
            .map(|f| match f {
                Field::Double(v) => *v,
                other => panic!("list element {other:?}"),
            })
            .collect()
    };
    reader
        .get_row_iter(None)
        .unwrap()
        .map(|row| {
            let row = row.unwrap();
            (
                row.get_string(0).unwrap().clone(),
                row.get_string(1).unwrap().clone(),
                row.get_double(2).unwrap(),
                list(&row, 3),
                list(&row, 4),
            )
        })
        .collect()
}

#[test]
fn a_multi_agent_submission_holds_k_worlds_per_scenario() {
    let loaded = load_all_scored(&folders(), &mut |_| {});
    let (batch, offsets) = av2_scored_batch(&loaded.scenes, Backbone::Lanes);
    let probabilities = mode_probabilities(&batch, None);
    let mut writer = SubmissionWriter::new(Vec::new()).unwrap();
    writer
        .append_agents(&batch, &offsets, &batch.traj, &probabilities)
        .unwrap();
    assert_eq!((writer.scenarios, writer.rows), (2, 5 * 6));
    let rows = read_rows(writer.finish().unwrap());
    assert_eq!(rows.len(), 30);
    let mut at = 0;
    for (s, (id, want)) in SCORED.iter().enumerate() {
        let focal = offsets[s];
        let first = &probabilities[focal * 6..][..6];
        let worlds = world_order(first);
        let world_p = world_probabilities(first, &worlds);
        for (agent, w) in want.iter().enumerate() {
            for (world, &mode) in worlds.iter().enumerate() {
                let row = &rows[at];
                at += 1;
                assert_eq!((row.0.as_str(), row.1.as_str()), (*id, w.track));
                assert_eq!(row.2, world_p[world]);
                assert!((row.2 - first[mode]).abs() <= 4.0 * f64::EPSILON * first[mode]);
                if world > 0 {
                    assert!(
                        row.2 < rows[at - 2].2,
                        "worlds by probability, highest first"
                    );
                }
                // World coordinates of the agent's own mode: near it at the first step.
                let d = (row.3[0] - w.position[0]).hypot(row.4[0] - w.position[1]);
                assert!(d < 3.0, "{id} {}: {d} m", w.track);
                let t = &batch.traj_of(focal + agent)[mode * 120..][..2];
                let (sin, cos) = f64::from(w.heading as f32).sin_cos();
                let origin = batch.agent_origin[focal + agent];
                let want_x = want[0].position[0] + f64::from(origin[0]) + cos * f64::from(t[0])
                    - sin * f64::from(t[1]);
                assert!((row.3[0] - want_x).abs() < 1e-9);
            }
        }
        let total: f64 = world_p.iter().sum();
        assert!((total - 1.0).abs() < 1e-12);
        if s == 0 {
            // The cyclist's backbone gives two modes one probability: written apart.
            assert_eq!(first[worlds[4]], first[worlds[5]]);
            assert_eq!(world_p[5], world_p[4].next_down());
        }
    }
}

#[test]
fn a_broken_multi_agent_submission_is_named_and_writes_nothing() {
    let loaded = load_all_scored(&folders(), &mut |_| {});
    let (batch, offsets) = av2_scored_batch(&loaded.scenes, Backbone::Lanes);
    let probabilities = mode_probabilities(&batch, None);
    let attempt = |batch: &smartrefine::scene::SceneBatch, offsets: &[usize]| {
        let mut writer = SubmissionWriter::new(Vec::new()).unwrap();
        let err = writer
            .append_agents(batch, offsets, &batch.traj, &probabilities)
            .unwrap_err()
            .to_string();
        assert_eq!(writer.rows, 0, "{err}");
        err
    };
    assert!(attempt(&batch, &[0, 3, 4]).contains("agent_offsets: must run from 0 to the 5"));
    assert!(attempt(&batch, &[0, 3, 3, 5]).contains("scene 1 has no agent"));
    assert!(attempt(&batch, &[0, 4, 5]).contains("holds agents of two scenarios"));
    let mut twice = batch.clone();
    twice.ids.as_mut().unwrap()[2].track_id = "89205".into();
    assert!(attempt(&twice, &offsets).contains("track 89205 is two agents of its scene"));
    let mut lost = batch.clone();
    lost.traj[7] = f32::NAN;
    assert!(attempt(&lost, &offsets).contains("non-finite point"));
    // A scenario in two chunks.
    let mut writer = SubmissionWriter::new(Vec::new()).unwrap();
    writer
        .append_agents(&batch, &offsets, &batch.traj, &probabilities)
        .unwrap();
    let err = writer
        .append_agents(&batch, &offsets, &batch.traj, &probabilities)
        .unwrap_err();
    assert!(err.to_string().contains("appears twice"), "{err}");
}

#[test]
fn a_scored_track_without_the_present_is_left_out_and_a_focal_one_is_an_error() {
    let files = locate(&data(&format!("av2/{AUSTIN}"))).unwrap();
    let scenario = read_scenario(&files.scenario).unwrap();
    let map = read_map(&files.map).unwrap();
    let build = |scenario| scored_scene(scenario, &map, "scenario", "map");
    let track = |scenario: &Scenario, id: &str| scenario.tracks.iter().position(|t| t.id == id);

    let mut gap = scenario.clone();
    let i = track(&gap, "139344").unwrap();
    gap.tracks[i].states.retain(|s| s.timestep != PRESENT);
    let scene = build(&gap).unwrap();
    assert_eq!((scene.agents.len(), scene.left_out), (1, 1));

    let mut lost = scenario.clone();
    let i = track(&lost, "139344").unwrap();
    let at = lost.tracks[i]
        .states
        .iter()
        .position(|s| s.timestep == PRESENT)
        .unwrap();
    lost.tracks[i].states[at].heading = f64::NAN;
    assert_eq!(
        build(&lost).unwrap().left_out,
        1,
        "a heading that is not finite"
    );

    // A track of category 2 with a row at step 49 is an agent, whatever its type.
    let mut more = scenario.clone();
    let fragment = more
        .tracks
        .iter()
        .position(|t| t.category < 2 && t.at(PRESENT).is_some())
        .unwrap();
    more.tracks[fragment].category = 2;
    let id = more.tracks[fragment].id.clone();
    let scene = build(&more).unwrap();
    let tracks: Vec<&str> = scene
        .agents
        .iter()
        .map(|a| a.identity.track_id.as_str())
        .collect();
    assert_eq!(tracks.len(), 3);
    assert_eq!(tracks[0], "138951", "the focal track first");
    assert!(tracks.contains(&id.as_str()));

    let mut focal_gap = scenario.clone();
    let i = track(&focal_gap, "138951").unwrap();
    focal_gap.tracks[i].states.retain(|s| s.timestep != PRESENT);
    assert!(matches!(
        build(&focal_gap),
        Err(Av2Error::GapAtPresent { track, .. }) if track == "138951"
    ));
}

#[test]
fn command_line_reads_scored_agents_refines_them_and_submits_worlds() {
    let dir = scratch("cli-scored");
    let path = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let (scenes, pred, sub) = (path("scored.st"), path("pred.st"), path("sub.parquet"));
    let root = data("av2");
    let root = root.to_str().unwrap();
    let (ok, out, err) = smartrefine(&[
        "av2", "--root", root, "--agents", "scored", "--out", &scenes,
    ]);
    assert!(ok, "{err}");
    assert!(
        out.contains(
            "2 scenes of 5 scored agents (5 with ground truth, 0 history only; 0 scored tracks \
             without step 49 left out)"
        ),
        "{out}"
    );
    let batch = read_batch(Path::new(&scenes)).unwrap();
    let loaded = load_all_scored(&folders(), &mut |_| {});
    let (mut direct, offsets) = av2_scored_batch(&loaded.scenes, Backbone::Lanes);
    direct.agent_offsets = Some(offsets);
    assert_eq!(batch, direct, "the file holds the library's batch");
    assert_eq!((batch.scenes(), batch.agents()), (2, 5));

    // `--agents focal` is the default and today's batch.
    let (focal, default) = (path("focal.st"), path("default.st"));
    let (ok, _, err) = smartrefine(&["av2", "--root", root, "--agents", "focal", "--out", &focal]);
    assert!(ok, "{err}");
    let (ok, out, err) = smartrefine(&["av2", "--root", root, "--out", &default]);
    assert!(
        ok && out.contains("2 scenes (2 with ground truth, 0 history only)"),
        "{err}"
    );
    let focal = read_batch(Path::new(&focal)).unwrap();
    assert_eq!(focal, read_batch(Path::new(&default)).unwrap());
    assert_eq!(focal.agent_offsets, None);
    assert_eq!(
        focal,
        av2_batch(&load_all(&folders(), &mut |_| {}).scenes, Backbone::Lanes)
    );

    // Refined agent by agent, submitted as worlds ordered by the focal agent's refined modes.
    let weights = "weights/av2-untrained.safetensors";
    let (ok, _, err) = refine_on_cpu(weights, &scenes, &pred, &["--fixed"]);
    assert!(ok, "{err}");
    let refined = RefineOutput::read(Path::new(&pred)).unwrap();
    assert_eq!(refined.traj.len(), 5 * 6 * 60 * 2);
    let (ok, out, err) = smartrefine(&[
        "av2-submit",
        "--scenes",
        &scenes,
        "--pred",
        &pred,
        "--out",
        &sub,
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("2 scenarios, 30 rows"), "{out}");
    let rows = read_submission(Path::new(&sub));
    let probabilities = mode_probabilities(&batch, Some(&refined.pi));
    let mut at = 0;
    for (s, (id, want)) in SCORED.iter().enumerate() {
        let focal = [0, 3][s];
        let first = &probabilities[focal * 6..][..6];
        let world_p = world_probabilities(first, &world_order(first));
        for w in want.iter() {
            for &p in &world_p {
                let row = &rows[at];
                at += 1;
                assert_eq!((row.0.as_str(), row.1.as_str()), (*id, w.track));
                assert_eq!(row.2, p);
            }
        }
    }
    assert_eq!(at, rows.len());

    // Shards hold whole scenes with their agents.
    let shards = path("shards");
    let (ok, out, err) = smartrefine(&[
        "av2",
        "--root",
        root,
        "--agents",
        "scored",
        "--shard-size",
        "1",
        "--out",
        &shards,
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("2 scenes in 2 shards"), "{out}");
    let index = ShardIndex::read(Path::new(&shards)).unwrap();
    let first = read_batch(&Path::new(&shards).join(&index.shards[0].file)).unwrap();
    assert_eq!(first.agent_offsets, Some(vec![0, 3]));
    assert_eq!(first.traj, batch.traj[..3 * 6 * 60 * 2]);
}

/// The joint metrics of the scored agents of the two real scenarios (their lanes-backbone
/// proposals, the focal agent's `prob` as the world probabilities) equal the av2 API's
/// (tests/fixtures/joint_metrics_av2.json, written by scripts/joint_metrics_av2.py with the av2
/// package): per scene (every world's FDE, ADE and brier-FDE, the best world, misses,
/// collisions) and as `eval --json` prints them.
#[test]
fn joint_metrics_of_the_scored_scenarios_equal_the_av2_api() {
    let text = std::fs::read_to_string(crate::common::fixture("joint_metrics_av2.json")).unwrap();
    let want: serde_json::Value = serde_json::from_str(&text).unwrap();
    let close = |ours: f64, theirs: &serde_json::Value, what: &str| {
        let theirs = theirs.as_f64().unwrap();
        assert!(
            (ours - theirs).abs() <= 1e-6 * theirs.abs().max(1.0),
            "{what}: ours {ours}, av2 {theirs}"
        );
    };
    let loaded = load_all_scored(&folders(), &mut |_| {});
    let (mut batch, offsets) = av2_scored_batch(&loaded.scenes, Backbone::Lanes);
    batch.agent_offsets = Some(offsets.clone());
    let prob = smartrefine::metrics::probabilities(&batch, None);
    let input = smartrefine::metrics::JointInput {
        modes: batch.modes,
        steps: batch.steps,
        agent_offsets: &offsets,
        traj: &batch.traj,
        prob: &prob,
        gt: batch.gt.as_deref().unwrap(),
        gt_valid: batch.gt_valid.as_deref(),
        agent_origin: &batch.agent_origin,
        agent_heading: &batch.agent_heading,
    };
    for (s, (id, _)) in SCORED.iter().enumerate() {
        let scene = &want["scenes"][s];
        assert_eq!(scene["scenario_id"], *id);
        let ours = smartrefine::metrics::scene_joint(&input, s).expect("a future to score");
        for (name, values) in [
            ("world_fde", &ours.world_fde),
            ("world_ade", &ours.world_ade),
            ("world_brier_fde", &ours.world_brier_fde),
        ] {
            for (k, v) in values.iter().enumerate() {
                close(*v, &scene[name][k], &format!("{id} {name}[{k}]"));
            }
        }
        for (name, v) in [
            ("best_world", ours.best_world),
            ("agents", ours.agents),
            ("missed", ours.missed),
            ("collided", ours.collided),
        ] {
            assert_eq!(scene[name].as_u64(), Some(v as u64), "{id} {name}");
        }
    }
    let dir = scratch("av2-joint-metrics");
    let scenes = dir.join("scored.safetensors");
    let s = scenes.to_str().unwrap();
    let root = data("av2");
    let (ok, _, err) = smartrefine(&[
        "av2",
        "--root",
        root.to_str().unwrap(),
        "--agents",
        "scored",
        "--out",
        s,
    ]);
    assert!(ok, "{err}");
    let (ok, out, err) = smartrefine(&["eval", "--scenes", s, "--json"]);
    assert!(ok, "{err}");
    let got: serde_json::Value = serde_json::from_str(&out).unwrap();
    let metrics = &want["metrics"];
    assert_eq!(got["agents"], metrics["agents"]);
    for (ours, theirs) in [
        ("avgMinFDE", "avg_min_fde"),
        ("avgMinADE", "avg_min_ade"),
        ("actorMR", "actor_miss_rate"),
        ("avgBrierMinFDE", "avg_brier_min_fde"),
        ("actor_collision_rate", "actor_collision_rate"),
    ] {
        close(got[ours].as_f64().unwrap(), &metrics[theirs], ours);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
