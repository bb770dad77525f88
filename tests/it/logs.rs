//! Log ingest: decoders against rosbags, synchronization against independently written logs and
//! independently computed grids, the sample task's logs, rosbag2 fixtures, truncation, bad input.

use std::path::Path;

use dpdata_media::images::decode;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_tasks::sample_task::SampleTask;
use serde_json::Value;

use crate::common::{
    by_topic, dpdata, dpdata_ok, fixtures, ingest_json, json, python, run_python, s, vector_values,
};

#[test]
fn every_message_of_94_types_decodes_to_what_rosbags_decodes() {
    let (Some(fixtures), Some(python)) = (fixtures("94 types"), python("94 types", &["rosbags"]))
    else {
        return;
    };
    let bag = fixtures
        .join("rosbag2/geocamxyz-rosbags-rs/tests/test_bags/test_bag_mcap/test_bag_mcap.mcap");
    let dir = tempfile::tempdir().expect("tempdir");
    let reference = dir.path().join("rosbags.jsonl");
    run_python(&python, "rosbags_dump.py", &[s(&bag), s(&reference)]);
    let theirs = by_topic(&std::fs::read_to_string(&reference).expect("reference"));
    let ours = by_topic(&dpdata_ok(&["cat", s(&bag)]));
    assert_eq!(ours.len(), 94, "topics");
    assert_eq!(
        ours.keys().collect::<Vec<_>>(),
        theirs.keys().collect::<Vec<_>>()
    );
    let mut compared = 0;
    for (topic, messages) in &theirs {
        let mine = &ours[topic];
        assert_eq!(mine.len(), messages.len(), "{topic}: message count");
        for (a, b) in mine.iter().zip(messages) {
            assert!(b.get("error").is_none(), "rosbags failed on {topic}: {b}");
            assert_eq!(a["log_time"], b["log_time"], "{topic}");
            assert_eq!(
                a["message"], b["message"],
                "{topic} at {}: dpdata vs rosbags",
                a["log_time"]
            );
            compared += 1;
        }
    }
    assert_eq!(compared, 188);
    eprintln!("94 types: {compared} messages equal to rosbags 0.11.9, field by field");
}

#[test]
fn the_94_types_as_ros1_decode_to_what_rosbags_decodes() {
    let (Some(fixtures), Some(python)) = (
        fixtures("94 types ROS 1"),
        python("94 types ROS 1", &["mcap", "rosbags"]),
    ) else {
        return;
    };
    let bag = fixtures
        .join("rosbag2/geocamxyz-rosbags-rs/tests/test_bags/test_bag_mcap/test_bag_mcap.mcap");
    let dir = tempfile::tempdir().expect("tempdir");
    let (ros1, reference) = (dir.path().join("ros1.mcap"), dir.path().join("ros1.jsonl"));
    run_python(
        &python,
        "make_ros1_mcap.py",
        &[s(&bag), s(&ros1), s(&reference)],
    );
    let theirs = by_topic(&std::fs::read_to_string(&reference).expect("reference"));
    let ours = by_topic(&dpdata_ok(&["cat", s(&ros1)]));
    let empty_ros2_member = serde_json::json!({ "structure_needs_at_least_one_member": 0 });
    let mut compared = 0;
    for (topic, messages) in &theirs {
        for (a, b) in ours[topic].iter().zip(messages) {
            if b.get("error").is_some() {
                // rosbags cannot read back its own ROS 1 conversion of TFMessage (a Header without seq).
                assert!(topic.contains("tf_message"), "{topic}: {b}");
                continue;
            }
            if b["message"] == empty_ros2_member {
                // A ROS 1 empty message has no bytes; rosbags shows the member its ROS 2 class has.
                assert_eq!(a["message"], serde_json::json!({}), "{topic}");
            } else {
                assert_eq!(a["message"], b["message"], "{topic} at {}", a["log_time"]);
            }
            compared += 1;
        }
    }
    assert!(compared >= 186, "{compared} compared");
    eprintln!("94 types as ROS 1: {compared} messages equal to rosbags' deserialize_ros1");
}

/// Ingests `inputs` with `config`, checks the frames against `expected.json` with
/// check_mcap_frames.py and returns its summary line and the ingest report.
fn ingest_and_check(python: &Path, dir: &Path, inputs: &[&str]) -> (String, Value) {
    let out = dir.join("dataset");
    let mut args = vec!["ingest"];
    args.extend(inputs);
    let config = dir.join("dpdata.toml");
    args.extend(["--config", s(&config), "--out", s(&out), "--json"]);
    let report = json(&dpdata_ok(&args));
    let checked = run_python(
        python,
        "check_mcap_frames.py",
        &[s(&dir.join("expected.json")), s(&out)],
    );
    (checked, report)
}

#[test]
fn multi_rate_logs_from_independent_writers_sync_to_the_expected_grid() {
    let Some(python) = python("multi-rate logs", &["mcap", "mcap_ros2", "pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    run_python(&python, "make_mcap_logs.py", &[s(dir.path())]);
    let (ep0, ep1) = (dir.path().join("ep0.mcap"), dir.path().join("ep1.mcap"));
    let (checked, report) = ingest_and_check(&python, dir.path(), &[s(&ep0), s(&ep1)]);
    assert!(checked.contains("max abs error 0 "), "{checked}");
    let expected: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("expected.json")).expect("expected"))
            .expect("json");
    for (input, episode) in report["inputs"]
        .as_array()
        .expect("inputs")
        .iter()
        .zip(expected["episodes"].as_array().expect("episodes"))
    {
        let sync = &input["log"]["sync"];
        assert_eq!(sync["ticks"], episode["ticks_total"]);
        assert_eq!(sync["stale_ticks"], episode["dropped"]);
        assert_eq!(input["frames"], episode["frames"]);
        assert_eq!(
            input["log"]["topics"]["/joint_states"]["skipped"],
            serde_json::json!({})
        );
    }
    assert!(
        expected["episodes"][1]["dropped"].as_u64() > Some(0),
        "the dropout drops ticks"
    );
    eprintln!("multi-rate: {}", checked.trim().replace('\n', "; "));
}

#[test]
fn json_logs_split_on_gaps_with_actions_from_the_next_state() {
    let Some(python) = python("json logs", &["mcap", "pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    run_python(&python, "make_json_log.py", &[s(dir.path())]);
    let log = dir.path().join("teleop.mcap");
    let (checked, report) = ingest_and_check(&python, dir.path(), &[s(&log)]);
    assert!(checked.contains("max abs error 0 "), "{checked}");
    assert_eq!(
        report["episodes"], 2,
        "two demonstrations split on the pause"
    );
    assert_eq!(report["inputs"][0]["log"]["sync"]["windows"], 2);
}

#[test]
fn camera_topics_decode_to_the_pixels_written() {
    let Some(python) = python("camera topics", &["mcap_ros2", "pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    run_python(&python, "make_image_log.py", &["write", s(dir.path())]);
    let out = dir.path().join("dataset");
    let config = dir.path().join("dpdata.toml");
    let report = ingest_json(&dir.path().join("cameras.mcap"), Some(&config), &out);
    assert_eq!(report["frames"], 9);
    let checked = run_python(
        &python,
        "make_image_log.py",
        &["check", s(dir.path()), s(&out)],
    );
    assert!(
        checked.contains("bgr 0, rgba 0") && checked.contains("png 0"),
        "{checked}"
    );
    eprintln!("cameras: {}", checked.trim());
}

/// `image_format`: `jpeg` stores a JPEG per frame, within JPEG's error of the pixels written and
/// read by HF `datasets` as images; `source` keeps the JPEG and PNG messages' bytes unchanged and
/// stores the raw topics as lossless PNG. Both are byte-identical across ingests, whichever SIMD
/// code libjpeg-turbo runs.
#[test]
fn camera_frames_are_stored_as_jpeg_or_as_the_source_stores_them() {
    let Some(python) = python(
        "camera_frames_are_stored_as_jpeg_or_as_the_source_stores_them",
        &["mcap_ros2", "pyarrow", "datasets"],
    ) else {
        return;
    };
    for format in ["jpeg", "source"] {
        let dir = tempfile::tempdir().expect("tempdir");
        run_python(
            &python,
            "make_image_log.py",
            &["write", s(dir.path()), format],
        );
        let (log, config) = (
            dir.path().join("cameras.mcap"),
            dir.path().join("dpdata.toml"),
        );
        let out = dir.path().join("dataset");
        let report = ingest_json(&log, Some(&config), &out);
        assert_eq!(report["frames"], 9, "{format}");
        let checked = run_python(
            &python,
            "make_image_log.py",
            &["check", s(dir.path()), s(&out), format],
        );
        eprintln!("cameras as {format}: {}", checked.trim());
        // Again, and with libjpeg-turbo held to its portable C and to SSE2: the same bytes on every
        // CPU (its own switches, read once per process).
        for simd in [None, Some("JSIMD_FORCENONE"), Some("JSIMD_FORCESSE2")] {
            let again = dir
                .path()
                .join(format!("again-{}", simd.unwrap_or("default")));
            let mut ingest = std::process::Command::new(env!("CARGO_BIN_EXE_dpdata"));
            ingest.args([
                "ingest",
                s(&log),
                "--config",
                s(&config),
                "--out",
                s(&again),
            ]);
            if let Some(switch) = simd {
                ingest.env(switch, "1");
            }
            let status = ingest.status().expect("run dpdata");
            assert!(status.success(), "{format} {simd:?}: {status}");
            assert!(
                crate::common::tree_bytes(&out) == crate::common::tree_bytes(&again),
                "{format} {simd:?}: two ingests differ"
            );
        }
        let read = json(&run_python(
            &python,
            "check_dataset.py",
            &[s(&out), s(&out)],
        ));
        assert_eq!(
            read["datasets_features"]["observation.images.jpeg"], "Image",
            "{read}"
        );
        assert_eq!(
            read["image_shapes"]["observation.images.bgr"],
            serde_json::json!([12, 20, 3])
        );
    }
}

#[test]
fn sample_logs_give_the_demonstrations_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&[
        "sample-data",
        "--out",
        s(&logs),
        "--episodes",
        "8",
        "--seed",
        "3",
    ]);
    let out = dir.path().join("dataset");
    let preset = crate::common::root().join("presets/sample.toml");
    let report = ingest_json(&logs, Some(&preset), &out);
    assert_eq!(report["episodes"], 8);
    let demos = SampleTask::default().demos(8, 3);
    let dataset = LeRobotDataset::open(&out).expect("open");
    let actions = vector_values(&dataset, "action");
    let states = vector_values(&dataset, "observation.state");
    let (mut frame, mut worst_state) = (0, 0f32);
    for (demo, input) in demos
        .iter()
        .zip(report["inputs"].as_array().expect("inputs"))
    {
        let frames = input["frames"].as_u64().expect("frames") as usize;
        assert!(frames + 1 >= demo.states.len() && frames <= demo.states.len());
        for k in 0..frames {
            // The command nearest each frame is that step's target, exactly.
            assert_eq!(
                &actions[(frame + k) * 2..(frame + k) * 2 + 2],
                &demo.actions[k]
            );
            // The 50 Hz state is at most one 20 ms sample behind the frame.
            for d in 0..2 {
                let error = (states[(frame + k) * 2 + d] - demo.states[k][d]).abs();
                worst_state = worst_state.max(error);
            }
        }
        frame += frames;
    }
    assert!(worst_state < 0.01, "state off by {worst_state}");
    eprintln!("sample logs: actions exact, state within {worst_state:.4} of the 10 fps steps");
}

/// Frames of a frame-rate-logs dataset (make_frame_rate_logs.py) whose state, command and camera
/// hold the same step, and the number of frames.
fn frames_paired_right(dataset: &Path) -> (usize, usize) {
    let dataset = LeRobotDataset::open(dataset).expect("open");
    let states = vector_values(&dataset, "observation.state");
    let actions = vector_values(&dataset, "action");
    let camera = dataset
        .spec
        .feature_index("observation.images.camera")
        .expect("camera");
    let mut pixels = Vec::new();
    dataset
        .read_episodes(0, |episode| -> dpdata_schemas::Result<()> {
            if let dpdata_schemas::Column::Image(frames) = &episode.columns[camera] {
                for png in frames {
                    pixels.push(f32::from(decode(png, "camera")?.pixels[0]));
                }
            }
            Ok(())
        })
        .expect("read episodes");
    assert_eq!((states.len(), actions.len()), (pixels.len(), pixels.len()));
    let right = (0..states.len())
        .filter(|&i| states[i] == actions[i] && states[i] == pixels[i])
        .count();
    (right, states.len())
}

#[test]
fn frame_rate_logs_pair_right_with_a_reference_and_the_default_warns() {
    let Some(python) = python("frame-rate logs", &["mcap_ros2"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    run_python(&python, "make_frame_rate_logs.py", &[s(&logs)]);
    let base = std::fs::read_to_string(logs.join("dpdata.toml")).expect("config");
    let ingest = |name: &str, sync: &str| {
        let config = dir.path().join(format!("{name}.toml"));
        std::fs::write(&config, format!("{base}[sync]\n{sync}\n")).expect("write config");
        let out = dir.path().join(name);
        let report = ingest_json(&logs, Some(&config), &out);
        let warned: Vec<String> = report["inputs"]
            .as_array()
            .expect("inputs")
            .iter()
            .flat_map(|i| {
                i["log"]["sync"]["warnings"]
                    .as_array()
                    .expect("warnings")
                    .clone()
            })
            .map(|w| w.as_str().expect("text").to_string())
            .collect();
        let (right, frames) = frames_paired_right(&out);
        eprintln!("frame-rate logs, [sync] {sync:?}: {right} of {frames} frames paired right, {} staleness warnings", warned.len());
        (right, frames, warned)
    };
    // The fixed grid from the latest first message: frames take the step before's command (and in
    // some files every topic's), and the report says so.
    let (right, frames, warned) = ingest("default", "");
    assert!(
        frames >= 880 && right < frames * 3 / 4,
        "{right} of {frames}"
    );
    assert!(
        warned
            .iter()
            .any(|w| w.starts_with("features.\"action\" from /command: ")
                && w.contains("more than half a frame period (50.0 ms) old")
                && w.contains("reference")),
        "{warned:?}"
    );
    // Frames at the command's messages (the last of each step): every frame right, no warning.
    let (right, frames, warned) = ingest("reference", "reference = \"action\"");
    assert_eq!((right, frames), (900, 900));
    assert!(warned.is_empty(), "{warned:?}");
    // At the camera's messages the command comes 2 ms later: asof takes the step before, and warns;
    // nearest pairs every frame.
    let (right, _, warned) = ingest("camera", "reference = \"observation.images.camera\"");
    assert_eq!(right, 0);
    assert_eq!(warned.len(), 10, "{warned:?}");
    let (right, frames, warned) = ingest(
        "camera_nearest",
        "reference = \"observation.images.camera\"\nmethod = \"nearest\"",
    );
    assert_eq!((right, frames, warned.len()), (900, 900, 0));
    // The fixed grid at its least stale phase: all but the frames the loop's wander moves past it.
    let (right, frames, warned) = ingest("phase", "phase = \"least_stale\"");
    assert!(
        right + 5 >= frames && warned.is_empty(),
        "{right} of {frames}: {warned:?}"
    );
}

#[test]
fn truncated_logs_ingest_what_is_complete_and_exit_0() {
    let Some(python) = python("truncated logs", &["mcap", "mcap_ros2"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    run_python(&python, "make_mcap_logs.py", &[s(dir.path())]);
    // ep1 is written in many small lz4 chunks, so a cut keeps every chunk before it.
    let whole = std::fs::read(dir.path().join("ep1.mcap")).expect("read");
    let config = dir.path().join("dpdata.toml");
    let full = ingest_json(
        &dir.path().join("ep1.mcap"),
        Some(&config),
        &dir.path().join("full"),
    );
    let full_frames = full["frames"].as_u64().expect("frames");
    assert_eq!(full["inputs"][0]["log"]["reader"], "chunk indexes");
    let messages_read = |input: &Value| -> u64 {
        let topics = input["log"]["topics"].as_object().expect("topics");
        topics
            .values()
            .map(|t| t["messages"].as_u64().unwrap_or(0))
            .sum()
    };
    let mut previous = (0, 0);
    for percent in [45, 70, 90] {
        let cut = dir.path().join(format!("cut{percent}.mcap"));
        std::fs::write(&cut, &whole[..whole.len() * percent / 100]).expect("write");
        let out = dir.path().join(format!("out{percent}"));
        let report = ingest_json(&cut, Some(&config), &out);
        let input = &report["inputs"][0];
        assert_eq!(input["truncated"], true, "{percent}%");
        let frames = input["frames"].as_u64().expect("frames");
        assert!(
            frames > 0 && frames <= full_frames,
            "{percent}%: {frames} of {full_frames}"
        );
        assert!(
            frames >= previous.0,
            "a longer prefix gives as many frames or more"
        );
        let read = messages_read(input);
        // A cut in the data section loses messages; one in the summary section only the index.
        let all = messages_read(&full["inputs"][0]);
        assert!(
            read >= previous.1 && read <= all,
            "{percent}%: {read} of {all} messages"
        );
        assert!(
            percent > 50 || read < all,
            "{percent}%: {read} of {all} messages"
        );
        assert!(input["log"]["reader"]
            .as_str()
            .is_some_and(|r| r.starts_with("linear")));
        if read == all {
            // The linear stream gives the frames the chunk indexes gave.
            let frames_file = "data/chunk-000/file-000.parquet";
            assert_eq!(
                std::fs::read(out.join(frames_file)).expect("cut frames"),
                std::fs::read(dir.path().join("full").join(frames_file)).expect("full frames"),
                "{percent}%"
            );
        }
        previous = (frames, read);
        let warned = input["warnings"].as_array().expect("warnings");
        assert!(warned
            .iter()
            .any(|w| w.as_str().is_some_and(|w| w.starts_with("truncated"))));
    }
}

#[test]
fn a_log_cut_inside_its_one_chunk_keeps_the_prefix_that_decompresses() {
    let Some(python) = python("a log cut inside its one chunk", &["mcap", "mcap_ros2"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    run_python(&python, "make_mcap_logs.py", &[s(dir.path())]);
    for compression in ["zstd", "lz4"] {
        let whole_path = dir.path().join(format!("one-{compression}.mcap"));
        run_python(
            &python,
            "rechunk_mcap.py",
            &[
                s(&dir.path().join("ep0.mcap")),
                s(&whole_path),
                compression,
                "60",
            ],
        );
        let whole = std::fs::read(&whole_path).expect("read");
        let all: Vec<String> = dpdata_ok(&["cat", s(&whole_path)])
            .lines()
            .map(String::from)
            .collect();
        let mut previous = 0;
        for percent in [30, 60, 90] {
            let cut = dir.path().join(format!("cut-{compression}-{percent}.mcap"));
            std::fs::write(&cut, &whole[..whole.len() * percent / 100]).expect("write");
            let report = json(&dpdata_ok(&["inspect", s(&cut), "--json"]));
            assert_eq!(report["truncated"], true, "{compression} {percent}%");
            let why = report["truncation"].as_str().unwrap_or_default();
            assert!(
                why.contains("cut inside the chunk"),
                "{compression} {percent}%: {why}"
            );
            let kept = report["messages"].as_u64().expect("messages") as usize;
            eprintln!(
                "{compression}, cut at {percent}%: {kept} of {} messages kept",
                all.len()
            );
            assert!(
                kept > previous && kept < all.len(),
                "{compression} {percent}%: {kept}"
            );
            let lines: Vec<String> = dpdata_ok(&["cat", s(&cut)])
                .lines()
                .map(String::from)
                .collect();
            assert_eq!(
                lines[..],
                all[..kept],
                "{compression} {percent}%: a prefix of the messages"
            );
            previous = kept;
        }
    }
}

#[test]
fn rosbag2_logs_count_every_topic_and_skip_service_events() {
    let Some(fixtures) = fixtures("rosbag2 counts") else {
        return;
    };
    let root = fixtures.join("rosbag2/ros2-rosbag2");
    // Counts per topic as the bags' own metadata.yaml (and rosbags, mcap) give them.
    let cases: [(&str, &[(&str, u64)]); 6] = [
        (
            "rosbag2_py/test/resources/mcap/wbag",
            &[
                ("AAA", 804),
                ("BBB", 742),
                ("CCC", 742),
                ("DDD", 753),
                ("EEE", 804),
                ("FFF", 772),
                ("GGG", 731),
                ("HHH", 726),
            ],
        ),
        (
            "rosbag2_py/test/resources/mcap/reindex_test_bags/multiple_files",
            &[("/chatter", 3177)],
        ),
        (
            "rosbag2_py/test/resources/mcap/talker",
            &[("/rosout", 10), ("/topic", 10), ("/parameter_events", 0)],
        ),
        (
            "rosbag2_tests/resources/mcap/cdr_test",
            &[("/array_topic", 4), ("/test_topic", 3)],
        ),
        (
            "rosbag2_tests/resources/mcap/bag_with_topics_and_service_events",
            &[
                ("/test_service1/_service_event", 4),
                ("/test_service2/_service_event", 4),
                ("/test_topic1", 1),
                ("/test_topic2", 1),
            ],
        ),
        (
            "rosbag2_py/test/resources/mcap/convert_a",
            &[("a_empty", 100), ("b_basictypes", 50)],
        ),
    ];
    let dir = tempfile::tempdir().expect("tempdir");
    for (i, (folder, counts)) in cases.into_iter().enumerate() {
        // The storage files alone (no metadata.yaml): read natively, as a folder of MCAP files.
        let files = dir.path().join(format!("files{i}"));
        std::fs::create_dir_all(&files).expect("mkdir");
        for entry in std::fs::read_dir(root.join(folder)).expect("read_dir") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "mcap") {
                std::fs::copy(&path, files.join(path.file_name().expect("name"))).expect("copy");
            }
        }
        let info = json(&dpdata_ok(&["inspect", s(&files), "--json"]));
        assert_eq!(info["kind"], "mcap_folder", "{folder}");
        for (topic, count) in counts {
            assert_eq!(
                info["topics"][topic].as_u64(),
                Some(*count),
                "{folder} {topic}"
            );
        }
        for file in info["files"].as_array().expect("files") {
            for channel in file["channels"].as_array().expect("channels") {
                let service = channel["topic"]
                    .as_str()
                    .is_some_and(|t| t.ends_with("/_service_event"));
                assert_eq!(channel["decodable"], !service, "{folder}: {channel}");
            }
        }
    }
}

/// `cat` of rosbag2's bag with service events: every message decodes except the service events,
/// which are counted and reported as skipped.
#[test]
fn rosbag2_service_events_are_reported_as_skipped() {
    let Some(fixtures) = fixtures("rosbag2 counts") else {
        return;
    };
    let root = fixtures.join("rosbag2/ros2-rosbag2");
    let bag = root.join("rosbag2_tests/resources/mcap/bag_with_topics_and_service_events/bag_with_topics_and_service_events.mcap");
    let lines = by_topic(&dpdata_ok(&["cat", s(&bag)]));
    for (topic, messages) in &lines {
        let errors = messages.iter().filter(|m| m.get("error").is_some()).count();
        if topic.ends_with("/_service_event") {
            assert_eq!(errors, 4, "{topic}");
            assert!(messages[0]["error"]
                .as_str()
                .is_some_and(|e| e.contains("service event")));
        } else {
            assert_eq!(errors, 0, "{topic}");
        }
    }
}

/// A rosbag2 BasicTypes topic ingests next to an unmapped one; the report counts both.
#[test]
fn a_rosbag2_basic_types_topic_ingests_beside_an_unmapped_one() {
    let Some(fixtures) = fixtures("rosbag2 counts") else {
        return;
    };
    let root = fixtures.join("rosbag2/ros2-rosbag2");
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("basic.toml");
    std::fs::write(
        &config,
        "fps = 100\n[features.\"observation.state\"]\ntopic = \"b_basictypes\"\nfields = [\"float64_value\", \"int32_value\", \"bool_value\"]\n[features.action]\nfrom = \"next_state\"\n",
    )
    .expect("config");
    let input = root.join("rosbag2_py/test/resources/mcap/convert_a/rewriter_a_0.mcap");
    let report = ingest_json(&input, Some(&config), &dir.path().join("out"));
    let topics = &report["inputs"][0]["log"]["topics"];
    assert_eq!(topics["b_basictypes"]["decoded"], 50);
    assert_eq!(topics["a_empty"]["messages"], 100);
    assert_eq!(topics["a_empty"]["mapped"], false);
    assert!(report["frames"].as_u64() > Some(0));
}

#[test]
fn bad_logs_and_mappings_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "1"]);
    let log = logs.join("episode_000000.mcap");
    let out = dir.path().join("out");
    let attempt = |config: &str, input: &Path| {
        let path = dir.path().join("c.toml");
        std::fs::write(&path, config).expect("config");
        let run = dpdata(&["ingest", s(input), "--config", s(&path), "--out", s(&out)]);
        assert_eq!(run.status.code(), Some(1), "{config}");
        assert!(!out.exists(), "nothing is written on failure");
        String::from_utf8_lossy(&run.stderr).to_string()
    };
    let err = attempt(
        "fps = 10\n[features.a]\ntopic = \"/nope\"\nfields = [\"x\"]\n",
        &log,
    );
    assert!(
        err.contains("/nope")
            && err.contains("/robot/joint_states")
            && err.contains("episode_000000.mcap"),
        "{err}"
    );
    let err = attempt(
        "fps = 10\n[features.a]\ntopic = \"/robot/joint_states\"\nfields = [\"positon\"]\n",
        &log,
    );
    assert!(
        err.contains("`positon`") && err.contains("position, velocity"),
        "{err}"
    );
    let err = attempt(
        "fps = 10\n[features.a]\ntopic = \"/robot/joint_states\"\nfields = [\"position{z}\"]\n",
        &log,
    );
    assert!(err.contains("`z`") && err.contains("none of the"), "{err}");
    let err = attempt(
        "fps = 10\n[features.a]\ntopic = \"/robot/joint_states\"\nfields = [\"header.frame_id\"]\n",
        &log,
    );
    assert!(err.contains("is a string"), "{err}");
    let err = attempt(
        "[features.a]\ntopic = \"/robot/joint_states\"\nfields = [\"position\"]\n",
        &log,
    );
    assert!(err.contains("fps"), "{err}");
    let err = attempt(
        "fps = 10\n[features.a]\ntopic = \"/robot/command\"\nimage = [8, 8]\n",
        &log,
    );
    assert!(err.contains("not an image type"), "{err}");
    let err = attempt(
        "fps = 10\n[sync]\nreference = \"a\"\n[features.a]\nsources = [{ topic = \"/robot/joint_states\", fields = [\"position\"] }, { topic = \"/robot/command\", fields = [\"data\"] }]\n",
        &log,
    );
    assert!(
        err.contains("sync.reference")
            && err.contains("one topic")
            && err.contains("episode_000000.mcap"),
        "{err}"
    );
    for (name, bytes) in [
        ("empty.mcap", Vec::new()),
        (
            "random.mcap",
            (0..4096u32)
                .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
                .collect(),
        ),
        ("text.mcap", b"just some text\n".to_vec()),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).expect("write");
        let err = attempt(
            "fps = 10\n[features.a]\ntopic = \"/x\"\nfields = [\"y\"]\n",
            &path,
        );
        assert!(err.contains(name) && !err.contains("panicked"), "{err}");
    }
}
