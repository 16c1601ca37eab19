//! Argoverse 2 on real data (`tests/data/`, CC BY-NC-SA 4.0, see the NOTICE there): reading
//! scenarios and maps, the focal scene and its frames, scene identities through `select` and
//! files, the errors a user meets, and the command line end to end (av2, refine, eval, demo,
//! av2-submit) with the submission read back.
//!
//! Reference values were read independently with pandas / pyarrow (tests/data/README.md).

use crate::common::{refine_on_cpu, scratch, smartrefine};

use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::{Compression, ConvertedType, LogicalType, Type as Physical};
use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::record::{Field, RowAccessor};
use parquet::schema::parser::parse_message_type;
use smartrefine::data::av2::{
    Av2Error, ObjectState, PRESENT, Scenario, Track, av2_batch, load, load_all, locate, read_map,
    read_scenario,
};
use smartrefine::data::backbone::Backbone;
use smartrefine::scene::{RefineOutput, read_batch, write_batch};

const AUSTIN: &str = "0a1e6f0a-1817-4a98-b02e-db8c9327d151";
const PITTSBURGH: &str = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca";

/// What pandas says about each scenario.
struct Reference {
    id: &'static str,
    city: &'static str,
    rows: usize,
    tracks: usize,
    steps: usize,
    focal: &'static str,
    object_type: &'static str,
    /// Focal position and heading at step 49.
    now: [f64; 2],
    heading: f64,
    /// Lane segments in the map.
    map_segments: usize,
    /// Lane segments the focal agent drives on (vehicle lanes; bike lanes too for a cyclist)
    /// with a centerline point within 150 m.
    segments: usize,
    /// Their centerline steps (point, next point) starting within 150 m.
    lane_points: usize,
    crossings: usize,
    areas: usize,
}

const REFERENCES: [Reference; 2] = [
    Reference {
        id: AUSTIN,
        city: "austin",
        rows: 2434,
        tracks: 58,
        steps: 110,
        focal: "138951",
        object_type: "vehicle",
        now: [-421.9219115808992, 1445.48246131829],
        heading: 1.489601601953002,
        map_segments: 71,
        segments: 34,
        lane_points: 424,
        crossings: 6,
        areas: 2,
    },
    Reference {
        id: PITTSBURGH,
        city: "pittsburgh",
        rows: 1790,
        tracks: 40,
        steps: 110,
        focal: "89320",
        object_type: "cyclist",
        now: [1949.3979618477363, 635.8674057084376],
        heading: -2.4115441596646754,
        map_segments: 53,
        segments: 53,
        lane_points: 752,
        crossings: 6,
        areas: 3,
    },
];

fn data(parts: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(parts)
}

#[test]
fn scenarios_and_maps_read_as_pandas_reads_them() {
    for r in &REFERENCES {
        let files = locate(&data(&format!("av2/{}", r.id))).unwrap();
        let scenario = read_scenario(&files.scenario).unwrap();
        assert_eq!(scenario.scenario_id, r.id);
        assert_eq!(scenario.city, r.city);
        assert_eq!(scenario.rows, r.rows, "{}", r.id);
        assert_eq!(scenario.tracks.len(), r.tracks, "{}", r.id);
        assert_eq!(scenario.steps(), r.steps, "{}", r.id);
        assert!(scenario.tracks.iter().any(|t| t.id == "AV"));
        let focal = scenario.focal("test").unwrap();
        assert_eq!(focal.id, r.focal);
        assert_eq!(focal.object_type, r.object_type);
        assert_eq!(focal.states.len(), 110, "the focal track has every step");
        let now = focal.at(PRESENT).unwrap();
        for axis in 0..2 {
            assert!(
                (now.position[axis] - r.now[axis]).abs() < 0.005,
                "{}: step-49 position {:?}, pandas says {:?}",
                r.id,
                now.position,
                r.now
            );
        }
        assert!((now.heading - r.heading).abs() < 1e-9);
        assert!(focal.states[..50].iter().all(|s| s.observed));
        assert!(focal.states[50..].iter().all(|s| !s.observed));

        let map = read_map(&files.map).unwrap();
        assert_eq!(map.lanes.len(), r.map_segments);
        assert_eq!(map.crossings.len(), r.crossings);
        assert_eq!(map.drivable_areas.len(), r.areas);
        assert!(map.crossings.iter().all(|c| c.len() == 4));
        assert!(map.lanes.windows(2).all(|w| w[0].id < w[1].id));
    }
}

#[test]
fn focal_scenes_sit_on_their_lanes() {
    for r in &REFERENCES {
        let loaded = load(&data(&format!("av2/{}", r.id))).unwrap();
        let scene = &loaded.scene;
        assert_eq!(scene.identity.scenario_id, r.id);
        assert_eq!(scene.identity.track_id, r.focal);
        assert_eq!(scene.identity.world_offset, r.now);
        assert_eq!(scene.heading, r.heading as f32);
        assert_eq!(scene.lane_segments, r.segments);
        assert_eq!(scene.lanes.len(), r.lane_points);
        assert!(scene.lanes.traffic_control.iter().all(|&c| c == 0));
        let junction = scene.lanes.is_intersection.iter().filter(|&&f| f == 1);
        assert!(junction.count() > 0);
        // Lane points are in the scene frame (world minus the offset), all within 150 m.
        assert!(
            scene
                .lanes
                .positions
                .iter()
                .all(|p| p[0].hypot(p[1]) <= 150.0 + 1e-3)
        );
        // The history ends at the origin and the whole future is there.
        assert_eq!(scene.history.len(), 50);
        assert_eq!(scene.history[49], [0.0, 0.0]);
        assert!(scene.history_valid.iter().all(|&v| v));
        assert_eq!(scene.future.as_ref().map(Vec::len), Some(60));
        assert!(scene.future_valid.iter().all(|&v| v));

        // Every focal history point (agent frame, turned back into the scene frame) lies within
        // 2 m of a lane centerline point; pandas measures at most 1.15 m.
        let (sin, cos) = f64::from(scene.heading).sin_cos();
        for (step, p) in scene.history.iter().enumerate() {
            let q = [cos * p[0] - sin * p[1], sin * p[0] + cos * p[1]];
            let nearest = scene
                .lanes
                .positions
                .iter()
                .map(|l| (f64::from(l[0]) - q[0]).hypot(f64::from(l[1]) - q[1]))
                .fold(f64::INFINITY, f64::min);
            assert!(nearest < 2.0, "{} step {step}: {nearest:.2} m", r.id);
        }
        // The agent frame agrees with the world: the focal track's step-0 position.
        let focal = loaded.scenario.focal("test").unwrap();
        let back = scene.world_to_agent(focal.states[0].position);
        assert!((back[0] - scene.history[0][0]).abs() < 1e-9);
        assert!((back[1] - scene.history[0][1]).abs() < 1e-9);
    }
}

#[test]
fn a_history_only_scenario_has_no_ground_truth() {
    let dir = data(&format!("av2-history-only/{PITTSBURGH}"));
    let files = locate(&dir).unwrap();
    let scenario = read_scenario(&files.scenario).unwrap();
    assert_eq!(scenario.rows, 751);
    assert_eq!(scenario.tracks.len(), 25);
    assert_eq!(scenario.steps(), 50);
    let loaded = load(&dir).unwrap();
    let r = &REFERENCES[1];
    assert_eq!(loaded.scene.identity.world_offset, r.now);
    assert_eq!(loaded.scene.lanes.len(), r.lane_points);
    assert!(loaded.scene.future.is_none());
    let batch = av2_batch(std::slice::from_ref(&loaded.scene), Backbone::Lanes);
    assert!(batch.gt.is_none() && batch.gt_valid.is_none());
    assert_eq!(batch.history_steps(), Some(50));
    // The same history gives the same proposals as the full scenario.
    let full = load(&data(&format!("av2/{PITTSBURGH}"))).unwrap();
    assert_eq!(av2_batch(&[full.scene], Backbone::Lanes).traj, batch.traj);
}

#[test]
fn real_scenes_get_lane_proposals() {
    // Both focal agents (a car in Austin, a cyclist on a bike lane in Pittsburgh) are on a lane
    // of their type: every proposal follows the lane graph (feature 24 marks a lane proposal),
    // and the car's lanes are vehicle lanes only.
    for r in &REFERENCES {
        let loaded = load(&data(&format!("av2/{}", r.id))).unwrap();
        let scene = &loaded.scene;
        assert!(!scene.graph.lanes.is_empty(), "{}", r.id);
        let batch = av2_batch(std::slice::from_ref(scene), Backbone::Lanes);
        for m in 0..batch.modes {
            assert_eq!(
                batch.embed[m * batch.embed_dim + 24],
                1.0,
                "{} mode {m}",
                r.id
            );
        }
        let kinematic = av2_batch(std::slice::from_ref(scene), Backbone::Kinematic);
        assert_ne!(kinematic.traj, batch.traj);
        assert_eq!(batch.metadata["backbone"], "lanes");
    }
}

#[test]
fn scene_identities_survive_select_and_files() {
    let dirs: Vec<PathBuf> = REFERENCES
        .iter()
        .map(|r| data(&format!("av2/{}", r.id)))
        .collect();
    let loaded = load_all(&dirs, &mut |_| {});
    assert!(loaded.skipped.is_empty());
    let batch = av2_batch(&loaded.scenes, Backbone::Lanes);
    batch.validate().unwrap();
    let swapped = batch.select(&[1, 0]);
    let ids = swapped.ids.as_ref().unwrap();
    assert_eq!(ids[0].scenario_id, PITTSBURGH);
    assert_eq!(ids[1].scenario_id, AUSTIN);
    assert_eq!(ids[1].world_offset, REFERENCES[0].now);
    let path = scratch("ids").join("scenes.safetensors");
    write_batch(&swapped, &path).unwrap();
    let back = read_batch(&path).unwrap();
    assert_eq!(back, swapped, "ids and offsets round-trip exactly");
    assert!(!back.metadata.contains_key("scene_ids"));
}

/// A snappy-compressed parquet writer of `schema` (parquet message syntax) at `path`.
fn snappy_writer(path: &Path, schema: &str) -> SerializedFileWriter<std::fs::File> {
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    SerializedFileWriter::new(
        std::fs::File::create(path).unwrap(),
        Arc::new(parse_message_type(schema).unwrap()),
        Arc::new(props),
    )
    .unwrap()
}

/// A made-up scenario parquet: `rows` of (track, category, step, x, y).
fn write_scenario(path: &Path, id: &str, rows: &[(&str, i64, i64, f64, f64)]) {
    let schema = "message schema {
        OPTIONAL BYTE_ARRAY track_id (UTF8);
        OPTIONAL BYTE_ARRAY object_type (UTF8);
        OPTIONAL INT64 object_category;
        OPTIONAL INT64 timestep;
        OPTIONAL DOUBLE position_x;
        OPTIONAL DOUBLE position_y;
        OPTIONAL DOUBLE heading;
        OPTIONAL BYTE_ARRAY scenario_id (UTF8);
    }";
    let mut writer = snappy_writer(path, schema);
    let mut group = writer.next_row_group().unwrap();
    let defs = vec![1i16; rows.len()];
    let strings = |f: &dyn Fn(&(&str, i64, i64, f64, f64)) -> String| -> Vec<ByteArray> {
        rows.iter()
            .map(|r| ByteArray::from(f(r).as_str()))
            .collect()
    };
    let mut column = 0;
    while let Some(mut col) = group.next_column().unwrap() {
        match column {
            0 => col.typed::<ByteArrayType>().write_batch(
                &strings(&|r| r.0.to_string()),
                Some(&defs),
                None,
            ),
            1 => col.typed::<ByteArrayType>().write_batch(
                &strings(&|_| "vehicle".into()),
                Some(&defs),
                None,
            ),
            2 | 3 => {
                let v: Vec<i64> = rows
                    .iter()
                    .map(|r| if column == 2 { r.1 } else { r.2 })
                    .collect();
                col.typed::<Int64Type>().write_batch(&v, Some(&defs), None)
            }
            4..=6 => {
                let v: Vec<f64> = rows
                    .iter()
                    .map(|r| match column {
                        4 => r.3,
                        5 => r.4,
                        _ => 0.0,
                    })
                    .collect();
                col.typed::<DoubleType>().write_batch(&v, Some(&defs), None)
            }
            _ => col.typed::<ByteArrayType>().write_batch(
                &strings(&|_| id.to_string()),
                Some(&defs),
                None,
            ),
        }
        .unwrap();
        col.close().unwrap();
        column += 1;
    }
    group.close().unwrap();
    writer.close().unwrap();
}

/// A scenario folder holding `rows` and the Austin map.
fn made_up(name: &str, rows: &[(&str, i64, i64, f64, f64)]) -> PathBuf {
    let dir = scratch(name).join("scenario");
    std::fs::create_dir_all(&dir).unwrap();
    write_scenario(&dir.join("scenario_made-up.parquet"), "made-up", rows);
    std::fs::copy(
        data(&format!("av2/{AUSTIN}/log_map_archive_{AUSTIN}.json")),
        dir.join("log_map_archive_made-up.json"),
    )
    .unwrap();
    dir
}

#[test]
fn errors_a_user_meets_name_the_problem() {
    let [x, y] = REFERENCES[0].now;
    let track = |id: &'static str, category: i64, steps: std::ops::Range<i64>, dx: f64| {
        steps
            .map(move |t| (id, category, t, x + dx + t as f64 * 0.1, y))
            .collect::<Vec<_>>()
    };

    // A map missing beside the scenario.
    let dir = scratch("no-map").join(AUSTIN);
    std::fs::create_dir_all(&dir).unwrap();
    let name = format!("scenario_{AUSTIN}.parquet");
    std::fs::copy(data(&format!("av2/{AUSTIN}/{name}")), dir.join(&name)).unwrap();
    let e = load(&dir).unwrap_err();
    assert!(matches!(e, Av2Error::MissingMap { .. }), "{e}");
    assert!(e.to_string().contains("no map beside the scenario"), "{e}");
    assert!(
        e.to_string()
            .contains(&format!("log_map_archive_{AUSTIN}.json"))
    );

    // No focal track.
    let dir = made_up("no-focal", &track("7", 2, 0..110, 0.0));
    let e = load(&dir).unwrap_err();
    assert!(matches!(e, Av2Error::NoFocalTrack { .. }), "{e}");
    assert!(
        e.to_string().contains("no track has object_category 3"),
        "{e}"
    );

    // A focal track with a gap at the present.
    let mut rows = track("7", 3, 0..49, 0.0);
    rows.extend(track("7", 3, 50..110, 0.0));
    let dir = made_up("gap", &rows);
    let e = load(&dir).unwrap_err();
    assert!(
        matches!(
            e,
            Av2Error::GapAtPresent {
                step: 49,
                observed: 49,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("no row at step 49"), "{e}");

    // Gaps elsewhere are fine: filled for storage, masked for the backbone, missing future
    // steps not valid.
    let mut rows = track("7", 3, 10..40, 0.0);
    rows.extend(track("7", 3, 45..100, 0.0));
    let scene = load(&made_up("gaps", &rows)).unwrap().scene;
    assert_eq!(scene.history_valid.iter().filter(|&&v| v).count(), 35);
    assert!(!scene.history_valid[0] && !scene.history_valid[42]);
    assert_eq!(scene.future_valid.iter().filter(|&&v| v).count(), 50);
    let step = 0.1 * (scene.heading as f64).cos();
    assert!(
        (scene.history[42][0] - (-7.0 * step)).abs() < 1e-6,
        "linear fill"
    );

    // A map with no lanes near the agent (the agent 5 km away from the map).
    let dir = made_up("far", &track("7", 3, 0..110, 5000.0));
    let e = load(&dir).unwrap_err();
    assert!(matches!(e, Av2Error::NoLanesNearby { .. }), "{e}");
    assert!(
        e.to_string().contains("within 150 m of the focal agent"),
        "{e}"
    );

    // A file that is not parquet.
    let dir = scratch("not-parquet").join("x");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("scenario_x.parquet"), b"not parquet").unwrap();
    std::fs::write(dir.join("log_map_archive_x.json"), b"{}").unwrap();
    let e = load(&dir).unwrap_err();
    assert!(matches!(e, Av2Error::Parquet { .. }), "{e}");

    // A run over good and bad folders keeps the good ones.
    let good = data(&format!("av2/{AUSTIN}"));
    let loaded = load_all(&[dir.clone(), good], &mut |_| {});
    assert_eq!(loaded.scenes.len(), 1);
    assert_eq!(loaded.skipped.len(), 1);
    assert_eq!(loaded.skipped[0].0, dir);
}

/// Writes `scenario` as a scenario parquet with every column the reader uses, the optional ones
/// (`observed`, `focal_track_id`, `city`) included: one row per track and state.
fn write_scenario_copy(path: &Path, scenario: &Scenario) {
    let schema = "message schema {
        OPTIONAL BOOLEAN observed;
        OPTIONAL BYTE_ARRAY track_id (UTF8);
        OPTIONAL BYTE_ARRAY object_type (UTF8);
        OPTIONAL INT64 object_category;
        OPTIONAL INT64 timestep;
        OPTIONAL DOUBLE position_x;
        OPTIONAL DOUBLE position_y;
        OPTIONAL DOUBLE heading;
        OPTIONAL BYTE_ARRAY scenario_id (UTF8);
        OPTIONAL BYTE_ARRAY focal_track_id (UTF8);
        OPTIONAL BYTE_ARRAY city (UTF8);
    }";
    let rows: Vec<(&Track, &ObjectState)> = scenario
        .tracks
        .iter()
        .flat_map(|t| t.states.iter().map(move |s| (t, s)))
        .collect();
    let mut writer = snappy_writer(path, schema);
    let mut group = writer.next_row_group().unwrap();
    let defs = vec![1i16; rows.len()];
    let strings = |f: &dyn Fn(usize) -> String| -> Vec<ByteArray> {
        (0..rows.len())
            .map(|r| ByteArray::from(f(r).as_str()))
            .collect()
    };
    let focal = scenario.focal_track_id.clone().unwrap_or_default();
    let mut column = 0;
    while let Some(mut col) = group.next_column().unwrap() {
        match column {
            0 => {
                let v: Vec<bool> = rows.iter().map(|(_, s)| s.observed).collect();
                col.typed::<BoolType>().write_batch(&v, Some(&defs), None)
            }
            1 => col.typed::<ByteArrayType>().write_batch(
                &strings(&|r| rows[r].0.id.clone()),
                Some(&defs),
                None,
            ),
            2 => col.typed::<ByteArrayType>().write_batch(
                &strings(&|r| rows[r].0.object_type.clone()),
                Some(&defs),
                None,
            ),
            3 | 4 => {
                let v: Vec<i64> = rows
                    .iter()
                    .map(|(t, s)| {
                        if column == 3 {
                            t.category
                        } else {
                            s.timestep as i64
                        }
                    })
                    .collect();
                col.typed::<Int64Type>().write_batch(&v, Some(&defs), None)
            }
            5..=7 => {
                let v: Vec<f64> = rows
                    .iter()
                    .map(|(_, s)| match column {
                        5 => s.position[0],
                        6 => s.position[1],
                        _ => s.heading,
                    })
                    .collect();
                col.typed::<DoubleType>().write_batch(&v, Some(&defs), None)
            }
            8 => col.typed::<ByteArrayType>().write_batch(
                &strings(&|_| scenario.scenario_id.clone()),
                Some(&defs),
                None,
            ),
            9 => col.typed::<ByteArrayType>().write_batch(
                &strings(&|_| focal.clone()),
                Some(&defs),
                None,
            ),
            _ => col.typed::<ByteArrayType>().write_batch(
                &strings(&|_| scenario.city.clone()),
                Some(&defs),
                None,
            ),
        }
        .unwrap();
        col.close().unwrap();
        column += 1;
    }
    group.close().unwrap();
    writer.close().unwrap();
}

/// How a copy of a real scenario folder is broken, as users break them.
enum Break {
    /// The map is missing.
    RemoveMap,
    /// The scenario is rewritten with a change.
    Rewrite(fn(&mut Scenario)),
    /// The map of another scenario (the other city's, 2.6 km from the focal agent).
    MapOf(&'static str),
}

/// The broken copies: folder, scenario, how it is broken, what the message must say.
const BROKEN: [(&str, &str, Break, &str); 4] = [
    (
        "missing-map",
        AUSTIN,
        Break::RemoveMap,
        "no map beside the scenario",
    ),
    (
        "no-focal",
        PITTSBURGH,
        Break::Rewrite(|s| {
            for track in &mut s.tracks {
                if track.category == 3 {
                    track.category = 2;
                }
            }
        }),
        "no focal track: no track has object_category 3",
    ),
    (
        "gap-at-49",
        AUSTIN,
        Break::Rewrite(|s| {
            for track in &mut s.tracks {
                if track.category == 3 {
                    track.states.retain(|state| state.timestep != PRESENT);
                }
            }
        }),
        "focal track 138951 has no row at step 49",
    ),
    (
        "other-city-map",
        AUSTIN,
        Break::MapOf(PITTSBURGH),
        "within 150 m of the focal agent at step 49",
    ),
];

#[test]
fn command_line_names_each_bad_scenario_and_processes_the_others() {
    // Copies of the real scenario folders under one root, four of them broken as users break
    // them.
    let root = scratch("bad-copies");
    let copy = |name: &str, id: &str, map_of: &str| -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        let scenario = format!("scenario_{id}.parquet");
        std::fs::copy(data(&format!("av2/{id}/{scenario}")), dir.join(&scenario)).unwrap();
        let map = format!("log_map_archive_{map_of}.json");
        std::fs::copy(data(&format!("av2/{map_of}/{map}")), dir.join(map)).unwrap();
        dir
    };
    let rewrite = |dir: &Path, id: &str, change: &dyn Fn(&mut Scenario)| {
        let path = dir.join(format!("scenario_{id}.parquet"));
        let mut scenario = read_scenario(&path).unwrap();
        change(&mut scenario);
        write_scenario_copy(&path, &scenario);
    };
    copy("good-austin", AUSTIN, AUSTIN);
    // Rewritten unchanged: the writer keeps everything the reader sees.
    let good = copy("good-pittsburgh", PITTSBURGH, PITTSBURGH);
    rewrite(&good, PITTSBURGH, &|_| {});
    let original = read_scenario(&data(&format!(
        "av2/{PITTSBURGH}/scenario_{PITTSBURGH}.parquet"
    )));
    let rewritten = read_scenario(&good.join(format!("scenario_{PITTSBURGH}.parquet")));
    assert_eq!(rewritten.unwrap(), original.unwrap());

    for (folder, id, broken, _) in &BROKEN {
        match broken {
            Break::RemoveMap => {
                let dir = copy(folder, id, id);
                std::fs::remove_file(dir.join(format!("log_map_archive_{id}.json"))).unwrap();
            }
            Break::Rewrite(change) => rewrite(&copy(folder, id, id), id, change),
            Break::MapOf(other) => {
                copy(folder, id, other);
            }
        }
    }

    let out = root.join("scenes.safetensors");
    let (ok, stdout, err) = smartrefine(&[
        "av2",
        "--root",
        root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("2 scenes"), "{stdout}");
    assert!(
        stdout.contains("4 of 6 scenario folders skipped"),
        "{stdout}"
    );
    let skipped: Vec<&str> = err.lines().filter(|l| l.starts_with("skipped: ")).collect();
    assert_eq!(skipped.len(), 4, "{err}");
    for (folder, id, _, problem) in &BROKEN {
        let scenario = format!("{folder}/scenario_{id}.parquet");
        let line = skipped
            .iter()
            .find(|l| l.contains(&scenario))
            .unwrap_or_else(|| panic!("no message names {scenario}: {err}"));
        assert!(line.contains(problem), "{folder}: {line}");
    }
    let batch = read_batch(&out).unwrap();
    let ids: Vec<String> = batch
        .ids
        .as_ref()
        .unwrap()
        .iter()
        .map(|i| i.scenario_id.clone())
        .collect();
    assert_eq!(ids, [AUSTIN, PITTSBURGH]);

    // The demo skips the same folders and draws the others.
    let pictures = root.join("pictures");
    let (ok, stdout, err) = smartrefine(&[
        "demo",
        "--av2",
        root.to_str().unwrap(),
        "--device",
        "cpu",
        "--out",
        pictures.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert_eq!(
        err.lines().filter(|l| l.starts_with("skipped: ")).count(),
        4,
        "{err}"
    );
    assert!(
        stdout.contains(AUSTIN) && stdout.contains(PITTSBURGH),
        "{stdout}"
    );
    for id in [AUSTIN, PITTSBURGH] {
        assert!(pictures.join(format!("av2-{id}.svg")).is_file(), "{id}");
    }
}

/// Reads a submission back with the parquet crate: (scenario, track, probability, xs, ys) rows.
fn read_submission(path: &Path) -> Vec<(String, String, f64, Vec<f64>, Vec<f64>)> {
    let reader = SerializedFileReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let schema = reader.metadata().file_metadata().schema_descr();
    let columns: Vec<(String, Physical, Option<LogicalType>, ConvertedType)> = schema
        .columns()
        .iter()
        .map(|c| {
            (
                c.path().string(),
                c.physical_type(),
                c.logical_type_ref().cloned(),
                c.converted_type(),
            )
        })
        .collect();
    let names: Vec<&str> = columns.iter().map(|c| c.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "scenario_id",
            "track_id",
            "probability",
            "predicted_trajectory_x.list.element",
            "predicted_trajectory_y.list.element"
        ]
    );
    for c in &columns[..2] {
        assert_eq!(c.1, Physical::BYTE_ARRAY);
        assert_eq!(c.2, Some(LogicalType::String));
    }
    for c in &columns[2..] {
        assert_eq!(c.1, Physical::DOUBLE);
    }
    let root = schema.root_schema().get_fields();
    for list in &root[3..] {
        assert_eq!(list.get_basic_info().converted_type(), ConvertedType::LIST);
    }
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
fn command_line_end_to_end_on_real_scenes() {
    let dir = scratch("cli");
    let scenes = dir.join("scenes.safetensors");
    let pred = dir.join("pred.safetensors");
    let sub = dir.join("submission.parquet");
    let proposals = dir.join("proposals.parquet");
    let (s, p, o, q) = (
        scenes.to_str().unwrap(),
        pred.to_str().unwrap(),
        sub.to_str().unwrap(),
        proposals.to_str().unwrap(),
    );
    let root = data("av2");
    let (ok, out, err) = smartrefine(&["av2", "--root", root.to_str().unwrap(), "--out", s]);
    assert!(ok, "{err}");
    assert!(
        out.contains("2 scenes (2 with ground truth, 0 history only)"),
        "{out}"
    );
    let batch = read_batch(&scenes).unwrap();
    assert_eq!(
        (batch.scenes(), batch.modes, batch.steps, batch.embed_dim),
        (2, 6, 60, 128)
    );
    assert_eq!(
        batch.lanes.len(),
        424 + 752,
        "vehicle lanes for the car, all for the cyclist"
    );
    let ids = batch.ids.as_ref().unwrap();
    assert_eq!(ids[0].scenario_id, PITTSBURGH, "folders in name order");
    assert_eq!(ids[1].track_id, "138951");

    let (ok, _, err) = refine_on_cpu("weights/av2-untrained.safetensors", s, p, &["--fixed"]);
    assert!(ok, "{err}");
    let refined = RefineOutput::read(&pred).unwrap();
    assert_eq!(refined.traj.len(), 2 * 6 * 60 * 2);
    assert!(
        refined
            .traj
            .iter()
            .chain(&refined.pi)
            .all(|v| v.is_finite())
    );
    assert_eq!(refined.iterations, vec![5, 5]);
    let (ok, out, err) = smartrefine(&["eval", "--scenes", s, "--pred", p]);
    assert!(ok && out.contains("scenes        2"), "{out}{err}");

    let (ok, out, err) = smartrefine(&["av2-submit", "--scenes", s, "--pred", p, "--out", o]);
    assert!(ok, "{err}");
    assert!(out.contains("2 scenarios, 12 rows"), "{out}");
    let rows = read_submission(&sub);
    assert_eq!(rows.len(), 12);
    for (scene, r) in REFERENCES.iter().rev().enumerate() {
        let mine: Vec<_> = rows.iter().filter(|row| row.0 == r.id).collect();
        assert_eq!(mine.len(), 6);
        assert!(mine.iter().all(|row| row.1 == r.focal));
        let total: f64 = mine.iter().map(|row| row.2).sum();
        assert!((total - 1.0).abs() < 1e-12, "{total}");
        let logits = &refined.pi[scene * 6..(scene + 1) * 6];
        let max = logits.iter().copied().fold(f32::MIN, f32::max);
        let exp: Vec<f64> = logits.iter().map(|&l| f64::from(l - max).exp()).collect();
        let sum: f64 = exp.iter().sum();
        for (m, row) in mine.iter().enumerate() {
            assert!(
                (row.2 - exp[m] / sum).abs() < 1e-12,
                "softmax of the refined logits"
            );
            assert_eq!((row.3.len(), row.4.len()), (60, 60));
            // World coordinates: the agent frame turned and moved back.
            let t = &refined.traj[((scene * 6 + m) * 60) * 2..][..2];
            let h = f64::from(r.heading as f32);
            let (sin32, cos32) = h.sin_cos();
            let want = [
                r.now[0] + cos32 * f64::from(t[0]) - sin32 * f64::from(t[1]),
                r.now[1] + sin32 * f64::from(t[0]) + cos32 * f64::from(t[1]),
            ];
            assert!((row.3[0] - want[0]).abs() < 1e-9 && (row.4[0] - want[1]).abs() < 1e-9);
        }
    }

    // The backbone's own proposals: the first step is within a few metres of the agent.
    let (ok, _, err) = smartrefine(&["av2-submit", "--scenes", s, "--out", q]);
    assert!(ok, "{err}");
    for row in read_submission(&proposals) {
        let r = REFERENCES.iter().find(|r| r.id == row.0).unwrap();
        let d = (row.3[0] - r.now[0]).hypot(row.4[0] - r.now[1]);
        assert!(d < 3.0, "{}: first step {d:.2} m from the agent", row.0);
    }

    // A submission needs identities: the fixture batch has none.
    let (ok, _, err) = smartrefine(&[
        "av2-submit",
        "--scenes",
        "tests/fixtures/av2.scenes.safetensors",
        "--out",
        o,
    ]);
    assert!(!ok && err.contains("no scene identities"), "{err}");
}

#[test]
fn command_line_skips_bad_folders_and_fails_only_when_nothing_is_left() {
    let dir = scratch("skips");
    let out = dir.join("scenes.safetensors");
    let o = out.to_str().unwrap();
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let good = data(&format!("av2/{AUSTIN}"));
    let (ok, stdout, err) = smartrefine(&[
        "av2",
        "--scenario",
        good.to_str().unwrap(),
        empty.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("skipped") && err.contains("no scenario file"),
        "{err}"
    );
    assert!(
        stdout.contains("1 of 2 scenario folders skipped"),
        "{stdout}"
    );
    assert_eq!(read_batch(&out).unwrap().scenes(), 1);
    let (ok, _, err) = smartrefine(&[
        "av2",
        "--scenario",
        good.to_str().unwrap(),
        empty.to_str().unwrap(),
        "--out",
        o,
        "--strict",
    ]);
    assert!(!ok && err.contains("--strict"), "{err}");
    let _ = std::fs::remove_file(&out);
    let (ok, _, err) = smartrefine(&["av2", "--scenario", empty.to_str().unwrap(), "--out", o]);
    assert!(!ok && err.contains("nothing written"), "{err}");
    assert!(!out.exists());
}

#[test]
fn history_only_scenes_refine_and_submit_but_do_not_score() {
    let dir = scratch("history-only");
    let scenes = dir.join("scenes.safetensors");
    let pred = dir.join("pred.safetensors");
    let sub = dir.join("submission.parquet");
    let (s, p, o) = (
        scenes.to_str().unwrap(),
        pred.to_str().unwrap(),
        sub.to_str().unwrap(),
    );
    let root = data("av2-history-only");
    let (ok, out, err) = smartrefine(&["av2", "--root", root.to_str().unwrap(), "--out", s]);
    assert!(ok, "{err}");
    assert!(
        out.contains("1 scenes (0 with ground truth, 1 history only)"),
        "{out}"
    );
    let (ok, _, err) = refine_on_cpu("weights/av2-untrained.safetensors", s, p, &[]);
    assert!(ok, "{err}");
    let refined = RefineOutput::read(&pred).unwrap();
    assert_eq!(refined.traj.len(), 6 * 60 * 2);
    assert!(refined.traj.iter().all(|v| v.is_finite()));
    let (ok, _, err) = smartrefine(&["eval", "--scenes", s, "--pred", p]);
    assert!(!ok && err.contains("nothing to score"), "{err}");
    let (ok, _, err) = smartrefine(&["av2-submit", "--scenes", s, "--pred", p, "--out", o]);
    assert!(ok, "{err}");
    let rows = read_submission(&sub);
    assert_eq!(rows.len(), 6);
    assert!((rows.iter().map(|r| r.2).sum::<f64>() - 1.0).abs() < 1e-12);
    assert!(rows.iter().all(|r| r.0 == PITTSBURGH && r.1 == "89320"));
}

#[test]
fn demo_draws_real_scenes_over_their_maps() {
    let dir = scratch("av2-demo");
    let (ok, out, err) = smartrefine(&[
        "demo",
        "--av2",
        data("av2").to_str().unwrap(),
        "--device",
        "cpu",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        out.contains("TRAINED on synthetic av2 scenes with the lanes backbone")
            && out.contains("real Argoverse 2 scenes")
            && out.contains("minFDE"),
        "{out}"
    );
    assert!(
        out.contains(AUSTIN) && out.contains("cyclist 89320"),
        "{out}"
    );
    for id in [AUSTIN, PITTSBURGH] {
        let svg = std::fs::read_to_string(dir.join(format!("av2-{id}.svg"))).unwrap();
        assert!(svg.contains("<polygon"), "drivable areas and crossings");
        for label in [
            "other agents",
            "ground truth",
            "backbone proposals",
            "refined",
            "history",
        ] {
            assert!(svg.contains(label), "{id}: no `{label}` in the picture");
        }
    }
    // Without a future the picture has no ground truth and the table says why.
    let (ok, out, err) = smartrefine(&[
        "demo",
        "--av2",
        data("av2-history-only").to_str().unwrap(),
        "--device",
        "cpu",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("no ground truth"), "{out}");
    let svg = std::fs::read_to_string(dir.join(format!("av2-{PITTSBURGH}.svg"))).unwrap();
    assert!(!svg.contains("ground truth") && svg.contains("refined"));
}

/// The Austin scenario re-saved with zstd compression (what polars and pyarrow write by default;
/// `tests/data/av2-zstd`, made with `pyarrow.parquet.write_table(..., compression="zstd")`) reads
/// as the original does.
#[test]
fn zstd_compressed_scenarios_read_as_the_original() {
    let zstd = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/av2-zstd")
        .join(AUSTIN);
    let original = load_all(&[data(&format!("av2/{AUSTIN}"))], &mut |_| {});
    let resaved = load_all(&[zstd], &mut |_| {});
    assert!(resaved.skipped.is_empty(), "{:?}", resaved.skipped);
    assert_eq!(
        av2_batch(&resaved.scenes, Backbone::Lanes),
        av2_batch(&original.scenes, Backbone::Lanes)
    );
}
