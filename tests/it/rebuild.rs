//! `dpdata rebuild`: incremental (only new and changed inputs are read), crash-safe (kill -9 at any
//! moment leaves `current` on a complete build), locked (a second run exits 75), and its builds equal
//! one ingest of the same inputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;

use crate::common::{dpdata, dpdata_ok, file_names, json, root, s, tree_bytes};

/// A pipeline over `logs/*.mcap` with the sample config, output root `out`, keeping `keep` builds.
fn pipeline(dir: &Path, keep: usize) -> PathBuf {
    let path = dir.join("pipeline.toml");
    let config = root().join("presets/sample.toml");
    let text = format!(
        "inputs = [\"logs/*.mcap\"]\nconfig = {:?}\nroot = \"out\"\nkeep = {keep}\n",
        s(&config)
    );
    std::fs::write(&path, text).expect("pipeline");
    path
}

/// `logs` (`count` sample demos) and `other` (`others` demos of another seed, to change inputs with).
fn logs_and_others(dir: &Path, count: usize, others: usize) -> (PathBuf, PathBuf) {
    let (logs, other) = (dir.join("logs"), dir.join("other"));
    let sample = |out: &Path, episodes: usize, seed: &str| {
        let episodes = episodes.to_string();
        dpdata_ok(&[
            "sample-data",
            "--out",
            s(out),
            "--episodes",
            &episodes,
            "--seed",
            seed,
        ]);
    };
    sample(&logs, count, "0");
    sample(&other, others, "9");
    (logs, other)
}

fn rebuild(pipeline: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["rebuild", s(pipeline), "--json"];
    args.extend(extra);
    json(&dpdata_ok(&args))
}

/// What one ingest of the logs folder writes.
fn single_ingest(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let out = dir.join("single");
    let _ = std::fs::remove_dir_all(&out);
    let config = root().join("presets/sample.toml");
    dpdata_ok(&[
        "ingest",
        s(&dir.join("logs")),
        "--config",
        s(&config),
        "--out",
        s(&out),
    ]);
    tree_bytes(&out)
}

fn strings(value: &serde_json::Value) -> Vec<String> {
    value
        .as_array()
        .expect("list")
        .iter()
        .map(|v| v.as_str().expect("string").to_string())
        .collect()
}

/// Asserts `current` is a complete build that reads back, if there is one.
fn assert_current_reads_back(out: &Path) {
    let current = out.join("current");
    if std::fs::symlink_metadata(&current).is_err() {
        return;
    }
    let id = std::fs::read_link(&current).expect("link");
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join("reports").join(format!(
            "{}.json",
            id.file_name().expect("id").to_string_lossy()
        )))
        .expect("the current build has its report"),
    )
    .expect("json");
    let dataset = LeRobotDataset::open(&current).expect("current opens");
    let mut episodes = 0;
    dataset
        .read_episodes(0, |_| -> dpdata_schemas::Result<()> {
            episodes += 1;
            Ok(())
        })
        .expect("current reads back");
    assert_eq!(
        episodes as u64,
        report["episodes"].as_u64().expect("episodes")
    );
    ChunksFile::read(&current.join("dpdata/chunks.json")).expect("chunks");
}

#[test]
fn rebuilds_read_only_new_and_changed_inputs_and_equal_one_ingest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (logs, other) = logs_and_others(dir.path(), 50, 4);
    let pipeline = pipeline(dir.path(), 2);
    let out = dir.path().join("out");

    let first = rebuild(&pipeline, &[]);
    assert_eq!(first["status"], "built");
    assert_eq!(first["build"], "b000001");
    assert_eq!(first["ingested"].as_array().map(Vec::len), Some(50));
    assert_eq!(first["episodes"], 50);
    assert!(tree_bytes(&out.join("current")) == single_ingest(dir.path()));

    let again = rebuild(&pipeline, &[]);
    assert_eq!(again["status"], "unchanged");
    assert_eq!(again["read"], serde_json::json!([]));
    assert_eq!(again["build"], "b000001");

    // A touched log (the same bytes, a new modification time) is read again, and not ingested.
    let touched = logs.join("episode_000011.mcap");
    std::fs::File::options()
        .write(true)
        .open(&touched)
        .and_then(|f| f.set_modified(std::time::SystemTime::now() + Duration::from_secs(5)))
        .expect("touch");
    let after_touch = rebuild(&pipeline, &[]);
    assert_eq!(after_touch["status"], "unchanged");
    assert_eq!(strings(&after_touch["read"]), [s(&touched)]);
    assert_eq!(after_touch["ingested"], serde_json::json!([]));

    // One log changed and one added: only those two are read and ingested.
    let changed = logs.join("episode_000007.mcap");
    let added = logs.join("episode_000050.mcap");
    std::fs::copy(other.join("episode_000001.mcap"), &changed).expect("change");
    std::fs::copy(other.join("episode_000002.mcap"), &added).expect("add");
    let dry = rebuild(&pipeline, &["--dry-run"]);
    assert_eq!(dry["status"], "dry-run");
    assert_eq!(strings(&dry["changed"]), [s(&changed)]);
    assert_eq!(strings(&dry["added"]), [s(&added)]);
    assert!(
        !out.join("builds/b000002").exists(),
        "a dry run builds nothing"
    );
    let second = rebuild(&pipeline, &[]);
    assert_eq!(second["build"], "b000002");
    let mut read = strings(&second["read"]);
    read.sort();
    assert_eq!(read, [s(&changed), s(&added)]);
    let mut ingested = strings(&second["ingested"]);
    ingested.sort();
    assert_eq!(ingested, [s(&changed), s(&added)]);
    assert_eq!(second["cached"], 49);
    assert!(tree_bytes(&out.join("current")) == single_ingest(dir.path()));

    // A corrupt input is reported and left out, and the build goes on; it is not read again.
    let corrupt = logs.join("episode_000051.mcap");
    std::fs::write(&corrupt, b"\x89MCAP0\r\n this is not a log").expect("corrupt");
    let third = rebuild(&pipeline, &[]);
    assert_eq!(third["build"], "b000003");
    assert_eq!(third["skipped"][0]["path"], s(&corrupt));
    assert!(third["skipped"][0]["error"]
        .as_str()
        .expect("error")
        .contains("episode_000051.mcap"));
    assert_eq!(third["episodes"], 51);
    let fourth = rebuild(&pipeline, &[]);
    assert_eq!(fourth["status"], "unchanged");
    assert_eq!(fourth["read"], serde_json::json!([]));

    // Two builds kept, one history line per build, and removed inputs are named.
    let builds = file_names(&out.join("builds"));
    assert_eq!(builds.len(), 2, "{builds:?}");
    let history = std::fs::read_to_string(out.join("history.jsonl")).expect("history");
    assert_eq!(history.lines().count(), 3);
    std::fs::remove_file(&added).expect("remove");
    let fifth = rebuild(&pipeline, &[]);
    assert_eq!(strings(&fifth["removed"]), [s(&added)]);
    assert_eq!(fifth["read"], serde_json::json!([]));
}

#[test]
fn two_rebuilds_at_once_one_runs_and_the_other_exits_75() {
    let dir = tempfile::tempdir().expect("tempdir");
    dpdata_ok(&[
        "sample-data",
        "--out",
        s(&dir.path().join("logs")),
        "--episodes",
        "60",
    ]);
    let pipeline = pipeline(dir.path(), 3);
    let mut first = Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(["rebuild", s(&pipeline)])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("first rebuild");
    let lock = dir.path().join("out/lock");
    let holder = format!("pid {}", first.id());
    let deadline = Instant::now() + Duration::from_secs(30);
    while !std::fs::read_to_string(&lock).is_ok_and(|t| t.contains(&holder)) {
        assert!(
            Instant::now() < deadline,
            "the first rebuild never took the lock"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let second = dpdata(&["rebuild", s(&pipeline)]);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(75), "{stderr}");
    assert!(
        stderr.contains("another rebuild is running") && stderr.contains(&holder),
        "{stderr}"
    );
    assert!(first.wait().expect("wait").success());
    assert_current_reads_back(&dir.path().join("out"));
}

#[test]
fn kill_9_at_20_moments_of_a_rebuild_leaves_current_complete() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (logs, other) = logs_and_others(dir.path(), 30, 20);
    let pipeline = pipeline(dir.path(), 2);
    let out = dir.path().join("out");
    rebuild(&pipeline, &[]);
    let change = |round: usize| {
        std::fs::copy(
            other.join(format!("episode_{:06}.mcap", round % 20)),
            logs.join(format!("episode_{:06}.mcap", round % 30)),
        )
        .expect("change an input");
    };
    // How long a rebuild after one change takes: the kills are spread over it.
    change(20);
    let started = Instant::now();
    rebuild(&pipeline, &[]);
    let length = started.elapsed();
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut interrupted = 0;
    for round in 0..20 {
        change(round);
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let at = length.mul_f64((state >> 11) as f64 / (1u64 << 53) as f64);
        let mut child = Command::new(env!("CARGO_BIN_EXE_dpdata"))
            .args(["rebuild", s(&pipeline)])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("rebuild");
        std::thread::sleep(at);
        if child.try_wait().expect("poll").is_none() {
            interrupted += 1;
        }
        child.kill().expect("kill -9");
        child.wait().expect("wait");
        assert_current_reads_back(&out);
    }
    assert!(
        interrupted >= 10,
        "only {interrupted} of 20 kills landed mid-rebuild"
    );
    let last = rebuild(&pipeline, &[]);
    assert!(
        matches!(last["status"].as_str(), Some("built" | "unchanged")),
        "{last}"
    );
    assert_current_reads_back(&out);
    assert!(tree_bytes(&out.join("current")) == single_ingest(dir.path()));
}

#[test]
fn a_pipeline_with_an_augment_config_builds_the_augmented_set() {
    let dir = tempfile::tempdir().expect("tempdir");
    dpdata_ok(&[
        "sample-data",
        "--out",
        s(&dir.path().join("logs")),
        "--episodes",
        "6",
    ]);
    let path = dir.path().join("pipeline.toml");
    let text = format!(
        "inputs = [\"logs\"]\nconfig = {:?}\naugment = {:?}\nroot = \"out\"\n",
        s(&root().join("presets/sample.toml")),
        s(&root().join("presets/sample-mirror.toml"))
    );
    std::fs::write(&path, text).expect("pipeline");
    let report = rebuild(&path, &[]);
    assert_eq!(report["status"], "built");
    // A folder of logs stands for its files, each cached on its own.
    assert_eq!(report["inputs"].as_array().map(Vec::len), Some(6));
    assert_eq!(report["episodes"], 12, "6 originals and their mirrors");
    let out = dir.path().join("out");
    assert_current_reads_back(&out);
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join("current/dpdata/manifest.json")).expect("manifest"),
    )
    .expect("json");
    let kinds: Vec<&str> = manifest["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| e["lineage"]["kind"].as_str().expect("kind"))
        .collect();
    assert_eq!(kinds.iter().filter(|k| **k == "mirror").count(), 6);
    assert!(
        !out.join("work/b000001").exists(),
        "the merged set before augment is removed"
    );
    assert_eq!(rebuild(&path, &[])["status"], "unchanged");
}
