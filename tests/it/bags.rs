//! ROS bags through rosbags over the pyo3 bridge: ROS 1 bags with every chunk compression, rosbag2
//! folders (including those rosbags 0.11.9 yields nothing from), `.db3` against its `.mcap` twin, bad bags.

use std::path::Path;

use serde_json::Value;

use crate::common::{
    by_topic, dpdata, dpdata_ok, fixtures, ingest_json, json, python, run_python, s,
};

/// A copy of a fixture folder (sqlite opens leave -shm/-wal files next to the bag).
fn copy_folder(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read_dir") {
        let path = entry.expect("entry").path();
        if path.is_file() {
            std::fs::copy(&path, to.join(path.file_name().expect("name"))).expect("copy");
        }
    }
}

const TURTLESIM: &str = "fps = 10\ntask = \"turtlesim teleop\"\n\
[features.\"observation.state\"]\ntopic = \"/turtle1/pose\"\nfields = [\"x\", \"y\", \"theta\"]\n\
[features.action]\ntopic = \"/turtle1/cmd_vel\"\nfields = [\"linear.x\", \"angular.z\"]\n\
[chunks]\naction = \"absolute\"\n";

#[test]
fn turtlesim_bags_ingest_identically_whatever_their_compression() {
    let (Some(fixtures), Some(python)) = (
        fixtures("turtlesim bags"),
        python("turtlesim bags", &["rosbags"]),
    ) else {
        return;
    };
    let bags = fixtures.join("ros1/rosbag.js-fixtures/fixtures");
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("turtlesim.toml");
    std::fs::write(&config, TURTLESIM).expect("config");
    let mut datasets = Vec::new();
    for name in ["example", "example-bz2", "example-lz4"] {
        let out = dir.path().join(name);
        let report = ingest_json(&bags.join(format!("{name}.bag")), Some(&config), &out);
        let input = &report["inputs"][0];
        assert_eq!(input["kind"], "bag");
        assert_eq!(input["log"]["reader"], "rosbags");
        assert_eq!(input["log"]["topics"]["/turtle1/pose"]["decoded"], 1344);
        assert_eq!(input["log"]["topics"]["/turtle1/cmd_vel"]["decoded"], 357);
        let read: u64 = input["log"]["topics"]
            .as_object()
            .expect("topics")
            .values()
            .map(|t| t["messages"].as_u64().unwrap_or(0))
            .sum();
        assert_eq!(read, 8647);
        datasets.push([
            std::fs::read(out.join("data/chunk-000/file-000.parquet")).expect("frames"),
            std::fs::read(out.join("dpdata/chunks/file-000.parquet")).expect("chunks"),
        ]);
    }
    assert!(
        datasets[0] == datasets[1] && datasets[0] == datasets[2],
        "the three bags differ"
    );
    // Every message, decoded in Rust from the bag's own definitions, equals rosbags' deserialization.
    let reference = dir.path().join("rosbags.jsonl");
    run_python(
        &python,
        "rosbags_dump.py",
        &[s(&bags.join("example.bag")), s(&reference)],
    );
    let theirs = by_topic(&std::fs::read_to_string(&reference).expect("reference"));
    let ours = by_topic(&dpdata_ok(&["cat", s(&bags.join("example-lz4.bag"))]));
    let mut compared = 0;
    for (topic, messages) in &theirs {
        assert_eq!(ours[topic].len(), messages.len(), "{topic}");
        for (a, b) in ours[topic].iter().zip(messages) {
            assert_eq!(a["message"], b["message"], "{topic} at {}", a["log_time"]);
            compared += 1;
        }
    }
    assert_eq!(compared, 8647);
    eprintln!(
        "turtlesim: 3 compressions, identical datasets; {compared} messages equal to rosbags"
    );
}

#[test]
fn rosbag2_folders_read_with_their_declared_counts() {
    let (Some(fixtures), Some(_)) = (
        fixtures("rosbag2 folders"),
        python("rosbag2 folders", &["rosbags"]),
    ) else {
        return;
    };
    let root = fixtures.join("rosbag2/ros2-rosbag2/rosbag2_py/test/resources");
    let dir = tempfile::tempdir().expect("tempdir");
    // (folder, topic counts, whether rosbags 0.11.9 yields nothing from the folder itself)
    type Case<'a> = (&'a str, &'a [(&'a str, u64)], bool);
    let cases: [Case; 7] = [
        ("mcap/talker", &[("/rosout", 10), ("/topic", 10)], true),
        (
            "mcap/convert_a",
            &[("a_empty", 100), ("b_basictypes", 50)],
            true,
        ),
        ("mcap/wbag", &[("AAA", 804), ("HHH", 726)], false),
        ("sqlite3/talker", &[("/rosout", 10), ("/topic", 10)], true),
        (
            "sqlite3/convert_b",
            &[("a_empty", 25), ("c_strings", 50)],
            true,
        ),
        (
            "sqlite3/wbag",
            &[("AAA", 804), ("BBB", 742), ("HHH", 726)],
            false,
        ),
        // rosbags refuses this folder (serialization format `wrong_format`); its file still reads.
        (
            "../../../rosbag2_tests/resources/mcap/wrong_rmw_test",
            &[("/array_topic", 4), ("/test_topic", 3)],
            true,
        ),
    ];
    for (i, (folder, counts, empty)) in cases.iter().enumerate() {
        let copy = dir.path().join(format!("bag{i}"));
        copy_folder(&root.join(folder), &copy);
        let info = json(&dpdata_ok(&["inspect", s(&copy), "--json"]));
        assert_eq!(info["kind"], "rosbag2", "{folder}");
        for (topic, count) in *counts {
            assert_eq!(
                info["topics"][topic].as_u64(),
                Some(*count),
                "{folder} {topic}"
            );
        }
        let warnings = info["warnings"].to_string();
        let reader = info["reader"].as_str().expect("reader");
        if *empty {
            assert!(reader.starts_with("storage files"), "{folder}: {reader}");
            assert!(
                warnings.contains("WARNING")
                    && (warnings.contains("yielded 0") || warnings.contains("refused")),
                "{folder}: {warnings}"
            );
        } else {
            assert_eq!(reader, "rosbags", "{folder}");
            assert!(!warnings.contains("WARNING"), "{folder}: {warnings}");
        }
    }
}

#[test]
fn the_94_type_db3_decodes_like_its_mcap_twin() {
    let (Some(fixtures), Some(_)) = (
        fixtures("94 types db3"),
        python("94 types db3", &["rosbags"]),
    ) else {
        return;
    };
    let bags = fixtures.join("rosbag2/geocamxyz-rosbags-rs/tests/test_bags");
    let dir = tempfile::tempdir().expect("tempdir");
    let copy = dir.path().join("sqlite3");
    copy_folder(&bags.join("test_bag_sqlite3"), &copy);
    let db3 = by_topic(&dpdata_ok(&["cat", s(&copy)]));
    let mcap = by_topic(&dpdata_ok(&[
        "cat",
        s(&bags.join("test_bag_mcap/test_bag_mcap.mcap")),
    ]));
    assert_eq!(db3.len(), 94);
    let mut compared = 0;
    for (topic, messages) in &mcap {
        assert_eq!(db3[topic].len(), messages.len(), "{topic}");
        for (a, b) in db3[topic].iter().zip(messages) {
            assert!(a.get("error").is_none(), "{topic}: {a}");
            // The twins were recorded separately: stamps differ, so compare all but the headers.
            let strip = |v: &Value| {
                let mut v = v["message"].clone();
                strip_stamps(&mut v);
                v
            };
            assert_eq!(strip(a), strip(b), "{topic}");
            compared += 1;
        }
    }
    assert_eq!(compared, 188);
}

/// Removes every `stamp` (and `header`-level time) so messages recorded at different times compare.
fn strip_stamps(value: &mut Value) {
    match value {
        Value::Object(map) => {
            map.remove("stamp");
            map.values_mut().for_each(strip_stamps);
        }
        Value::Array(items) => items.iter_mut().for_each(strip_stamps),
        _ => {}
    }
}

#[test]
fn bad_bags_are_clear_errors_without_tracebacks() {
    let (Some(fixtures), Some(_)) = (fixtures("bad bags"), python("bad bags", &["rosbags"])) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let half = dir.path().join("half.bag");
    let whole =
        std::fs::read(fixtures.join("ros1/rosbag.js-fixtures/fixtures/example.bag")).expect("bag");
    std::fs::write(&half, &whole[..whole.len() / 2]).expect("cut");
    let text = dir.path().join("text.bag");
    std::fs::write(&text, "#ROSBAG V2.0\nnot really a bag\n").expect("text");
    let empty_metadata = dir.path().join("empty-metadata");
    copy_folder(
        &fixtures.join("rosbags-tests/anyreader_ros2/bad"),
        &empty_metadata,
    );
    let config = dir.path().join("turtlesim.toml");
    std::fs::write(&config, TURTLESIM).expect("config");
    for input in [
        fixtures.join("ros1/rosbag-rs/dummy.bag"),
        fixtures.join("ros1/rosbag.js-fixtures/fixtures/empty-file.bag"),
        text,
        empty_metadata,
        half,
    ] {
        let out = dir.path().join("out");
        let run = dpdata(&[
            "ingest",
            s(&input),
            "--config",
            s(&config),
            "--out",
            s(&out),
        ]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(1), "{}: {stderr}", input.display());
        let name = input
            .file_name()
            .expect("name")
            .to_string_lossy()
            .to_string();
        assert!(stderr.contains(&name), "{stderr}");
        assert!(
            !stderr.contains("Traceback") && !stderr.contains("panicked"),
            "{stderr}"
        );
        assert!(!out.exists());
    }
    // Without a usable Python the error names the interpreter tried and the fix.
    let bag = fixtures.join("ros1/rosbag.js-fixtures/fixtures/example.bag");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(["inspect", s(&bag)])
        .env("DPDATA_PYTHON", "/nonexistent/python3")
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1));
    assert!(
        stderr.contains("/nonexistent/python3") && stderr.contains("make venv"),
        "{stderr}"
    );
}

#[test]
fn bags_written_by_rosbags_ingest_to_the_expected_frames() {
    let Some(python) = python("rosbags writers", &["pyarrow", "rosbags"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    run_python(&python, "make_bags.py", &[s(dir.path())]);
    let out = dir.path().join("dataset");
    let config = dir.path().join("dpdata.toml");
    let (ros1, ros2) = (dir.path().join("ros1.bag"), dir.path().join("ros2"));
    let report = json(&dpdata_ok(&[
        "ingest",
        s(&ros1),
        s(&ros2),
        "--config",
        s(&config),
        "--out",
        s(&out),
        "--json",
    ]));
    assert_eq!(report["inputs"][0]["kind"], "bag");
    assert_eq!(report["inputs"][1]["kind"], "rosbag2");
    let checked = run_python(
        &python,
        "check_mcap_frames.py",
        &[s(&dir.path().join("expected.json")), s(&out)],
    );
    assert!(checked.contains("max abs error 0 "), "{checked}");
}
