//! LeRobot v2.0, v2.1 and v3.0 inputs (written with pyarrow by LeRobot's layout rules, and the real G1
//! v2.1 fixture) ingest to v3.0 datasets that pyarrow and `datasets` read back with the same values.

use dpdata_schemas::lerobot::LeRobotDataset;

use crate::common::{
    dpdata_ok, file_names, fixtures, ingest_json, json, make_input, python, run_python, s,
    state_and_action_config, vector_values,
};

fn round_trip(kind: &str) {
    let Some(python) = python(kind, &["datasets", "pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, kind, dir.path());
    let out = dir.path().join("out");
    let report = ingest_json(&input, None, &out);
    assert_eq!(report["episodes"], 3);
    assert_eq!(report["frames"], 23 + 17 + 30);
    assert_eq!(report["chunk_rows"], (23 - 7) + (17 - 7) + (30 - 7));
    let check = json(&run_python(
        &python,
        "check_dataset.py",
        &[out.to_str().expect("path"), input.to_str().expect("path")],
    ));
    assert_eq!(check["rows"], 70);
    // The video camera (PyAV's lossless H.264) reads with every frame as PyAV decodes it.
    assert_eq!(check["videos"]["observation.images.front"]["frames"], 70);
    assert_eq!(
        check["videos"]["observation.images.front"]["max_abs_diff"],
        0
    );
    assert_eq!(check["datasets_features"]["observation.state"], "List");
    assert_eq!(
        check["datasets_features"]["observation.images.wrist"],
        "Image"
    );
    assert_eq!(
        check["image_shapes"]["observation.images.wrist"],
        serde_json::json!([8, 6, 3])
    );
    // Our own reader sees the same tasks as the source.
    let ours = LeRobotDataset::open(&out).expect("open ours");
    let source = LeRobotDataset::open(&input).expect("open source");
    let tasks = |d: &LeRobotDataset| {
        d.episodes
            .iter()
            .map(|e| e.tasks.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(tasks(&ours), tasks(&source));
    assert_eq!(ours.tasks, vec!["pick the cube", "place the cube"]);
}

#[test]
fn lerobot_v20_round_trips() {
    round_trip("lerobot-v20");
}

#[test]
fn lerobot_v21_round_trips() {
    round_trip("lerobot-v21");
}

#[test]
fn lerobot_v30_round_trips() {
    round_trip("lerobot-v30");
}

#[test]
fn past_a_thousand_episodes_files_roll_and_read_back_in_pyarrow_and_datasets() {
    let Some(python) = python(
        "past_a_thousand_episodes_files_roll",
        &["datasets", "pyarrow"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    // Our writer's LeRobot output rolls too: the input already has two data files.
    let input = dir.path().join("sample");
    dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--episodes",
        "1003",
        "--out",
        s(&input),
    ]);
    let out = dir.path().join("out");
    let report = ingest_json(&input, None, &out);
    assert_eq!(report["episodes"], 1003);
    let names = |folder: &str| file_names(&out.join(folder));
    let two = ["file-000.parquet", "file-001.parquet"];
    assert_eq!(names("data/chunk-000"), two);
    assert_eq!(names("meta/episodes/chunk-000"), two);
    assert_eq!(names("dpdata/chunks"), two);
    let ours = LeRobotDataset::open(&out).expect("open ours");
    let source = LeRobotDataset::open(&input).expect("open source");
    assert!(ours.episodes[999]
        .data_file
        .ends_with("data/chunk-000/file-000.parquet"));
    assert!(ours.episodes[1000]
        .data_file
        .ends_with("data/chunk-000/file-001.parquet"));
    assert_eq!(
        vector_values(&ours, "observation.state"),
        vector_values(&source, "observation.state")
    );
    let check = json(&run_python(
        &python,
        "check_dataset.py",
        &[s(&out), s(&input)],
    ));
    assert_eq!(check["rows"], ours.total_frames() as u64);
    assert_eq!(check["datasets_features"]["observation.image"], "Image");
}

#[test]
fn real_g1_v21_dataset_reads_with_its_values() {
    let Some(fixtures) = fixtures("real_g1_v21_dataset_reads_with_its_values") else {
        return;
    };
    let input = fixtures.join("lerobot/g1-v2.1");
    let dataset = LeRobotDataset::open(&input).expect("open g1");
    assert_eq!(dataset.info.fps, 30);
    assert_eq!(dataset.episodes.len(), 3);
    assert_eq!(dataset.total_frames(), 1215);
    let state = dataset
        .spec
        .features
        .iter()
        .find(|f| f.name == "observation.state")
        .expect("state");
    assert_eq!(state.vector_dim(), Some(26));
    assert_eq!(
        state.names.as_ref().map(Vec::len),
        Some(26),
        "names as a list of lists are flattened"
    );
    assert_eq!(dataset.videos, ["observation.images.cam_high"]);
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("g1");
    // The camera's video of episode 0 is not in the fixture: state and action only.
    let config = state_and_action_config(dir.path());
    let report = ingest_json(&input, Some(&config), &out);
    assert_eq!(report["frames"], 1215);
    // The values we wrote equal the values in the source parquet, frame by frame.
    let ours = LeRobotDataset::open(&out).expect("open ours");
    let source_states = vector_values(
        &dataset.with_features(&["observation.state".into()]),
        "observation.state",
    );
    let our_states = vector_values(&ours, "observation.state");
    assert_eq!(source_states.len(), 1215 * 26);
    assert_eq!(our_states, source_states);
}

/// The G1 fixture lacks the camera video of episode 0: without `--keep-going` the ingest fails
/// naming the episode; with it, episodes 1 and 2 are written whole, frame for frame the source's.
#[test]
fn keep_going_leaves_out_the_g1_episode_without_its_video() {
    let Some(fixtures) = fixtures("keep_going_leaves_out_the_g1_episode_without_its_video") else {
        return;
    };
    let input = fixtures.join("lerobot/g1-v2.1");
    let source = LeRobotDataset::open(&input).expect("open g1");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("g1");
    let failed = crate::common::dpdata(&["ingest", s(&input), "--out", s(&out)]);
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert_eq!(failed.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("episode 0:"), "{stderr}");
    assert!(stderr.contains("--keep-going"), "{stderr}");
    assert!(stderr.contains("dpdata check"), "{stderr}");
    assert!(!out.exists());

    let report = json(&dpdata_ok(&[
        "ingest",
        s(&input),
        "--out",
        s(&out),
        "--keep-going",
        "--json",
    ]));
    let kept = source.episodes[1].length + source.episodes[2].length;
    assert_eq!(report["episodes"], 2);
    assert_eq!(report["frames"], kept as u64);
    let warnings: Vec<&str> = report["inputs"][0]["warnings"]
        .as_array()
        .expect("warnings")
        .iter()
        .filter_map(|w| w.as_str())
        .filter(|w| w.contains("skipped (--keep-going)"))
        .collect();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(warnings[0].starts_with("episode 0 skipped"), "{warnings:?}");
    let ours = LeRobotDataset::open(&out).expect("open ours");
    assert!(ours
        .spec
        .features
        .iter()
        .any(|f| f.name == "observation.images.cam_high"));
    let state = ["observation.state".to_string()];
    let source_states = vector_values(&source.with_features(&state), "observation.state");
    let skipped = source.episodes[0].length * 26;
    assert_eq!(
        vector_values(&ours.with_features(&state), "observation.state"),
        source_states[skipped..]
    );
}
