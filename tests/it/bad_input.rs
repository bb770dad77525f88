//! Bad input gets a clear error naming the file and what is wrong, exit code 1, no panic, and no
//! partial output.

use std::path::Path;

use crate::common::{
    assert_no_staging_folders, dpdata, make_input, python, s, zarr_input, ZARR_CONFIG,
};

/// Runs an ingest expected to fail; checks the exit code, the message and that nothing was left behind.
fn assert_fails(args: &[&str], out: &Path, expected: &[&str]) {
    let result = dpdata(args);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for needle in expected {
        assert!(
            stderr.contains(needle),
            "message lacks `{needle}`: {stderr}"
        );
    }
    assert!(!out.exists(), "no output at {}", out.display());
    assert_no_staging_folders(out.parent().expect("parent"));
}

#[test]
fn missing_info_json_is_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("broken");
    std::fs::create_dir_all(input.join("meta")).expect("mkdir");
    std::fs::create_dir_all(input.join("data/chunk-000")).expect("mkdir");
    let out = dir.path().join("out");
    assert_fails(
        &["ingest", s(&input), "--out", s(&out)],
        &out,
        &["meta/info.json is missing", s(&input)],
    );
    assert_fails(
        &["ingest", s(&input), "--kind", "lerobot", "--out", s(&out)],
        &out,
        &["meta/info.json", "not found"],
    );
}

#[test]
fn truncated_parquet_is_named() {
    let Some(python) = python("truncated_parquet_is_named", &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, "lerobot-v30", dir.path());
    let data = input.join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&data).expect("read");
    std::fs::write(&data, &bytes[..bytes.len() / 2]).expect("truncate");
    let out = dir.path().join("out");
    assert_fails(
        &["ingest", s(&input), "--out", s(&out)],
        &out,
        &["file-000.parquet", "parquet"],
    );
}

/// Ingests a test zarr of `kind` (with `config`, else the standard mapping), expecting a failure that
/// names the input and says each of `expected`.
fn assert_zarr_fails(test: &str, kind: &str, config: Option<String>, expected: &[&str]) {
    let Some(python) = python(test, &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let (input, config_path) = zarr_input(&python, kind, dir.path());
    if let Some(text) = config {
        std::fs::write(&config_path, text).expect("config");
    }
    let out = dir.path().join("out");
    let mut needles = vec![s(&input)];
    needles.extend_from_slice(expected);
    assert_fails(
        &[
            "ingest",
            s(&input),
            "--config",
            s(&config_path),
            "--out",
            s(&out),
        ],
        &out,
        &needles,
    );
}

#[test]
fn zarr_arrays_of_different_lengths_are_named() {
    assert_zarr_fails(
        "zarr_arrays_of_different_lengths_are_named",
        "zarr-mismatch",
        None,
        &[
            "arrays disagree in length",
            "data/action has 66 rows",
            "ends at 70",
        ],
    );
}

#[test]
fn non_finite_values_are_named() {
    assert_zarr_fails(
        "non_finite_values_are_named",
        "zarr-nan",
        None,
        &["episode 0", "`observation.state`", "frame 5 dim 1 is NaN"],
    );
}

#[test]
fn unknown_config_key_is_named_with_the_fix() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("dpdata.toml");
    std::fs::write(&config, "[chunks]\npred_horizn = 16\n").expect("config");
    let input = dir.path().join("in");
    std::fs::create_dir_all(&input).expect("mkdir");
    let out = dir.path().join("out");
    assert_fails(
        &[
            "ingest",
            s(&input),
            "--config",
            s(&config),
            "--out",
            s(&out),
        ],
        &out,
        &["dpdata.toml", "pred_horizn", "did you mean `pred_horizon`?"],
    );
    let check = dpdata(&["config", "check", s(&config), "--json"]);
    assert_eq!(check.status.code(), Some(1));
    let stdout = String::from_utf8_lossy(&check.stdout);
    let value: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(value["ok"], false);
    assert!(value["error"]
        .as_str()
        .expect("error")
        .contains("pred_horizn"));
}

#[test]
fn feature_mapped_to_a_missing_array_is_named() {
    assert_zarr_fails(
        "feature_mapped_to_a_missing_array_is_named",
        "zarr",
        Some(ZARR_CONFIG.replace("array = \"action\"", "array = \"actions\"")),
        &[
            "features.\"action\"",
            "array `actions` does not exist",
            "\"state\"",
        ],
    );
}

#[test]
fn an_existing_dataset_is_kept_unless_overwrite() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("sample");
    let first = dpdata(&["sample-data", "--out", s(&out), "--episodes", "4"]);
    assert!(first.status.success());
    let before = std::fs::read(out.join("episode_000000.mcap")).expect("info");
    let again = dpdata(&["sample-data", "--out", s(&out), "--episodes", "8"]);
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));
    assert_eq!(
        std::fs::read(out.join("episode_000000.mcap")).expect("info"),
        before
    );
}

#[test]
fn a_task_index_past_the_tasks_is_named() {
    let Some(python) = python("a_task_index_past_the_tasks_is_named", &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, "lerobot-v21", dir.path());
    let data = input.join("data/chunk-000/episode_000001.parquet");
    let rewrite = "import sys, pyarrow as pa, pyarrow.parquet as pq\n\
        t = pq.read_table(sys.argv[1])\n\
        i = t.schema.get_field_index('task_index')\n\
        t = t.set_column(i, 'task_index', pa.array([9] * t.num_rows, pa.int64()))\n\
        pq.write_table(t, sys.argv[1])";
    let status = std::process::Command::new(&python)
        .args(["-c", rewrite, s(&data)])
        .status()
        .expect("python");
    assert!(status.success());
    let out = dir.path().join("out");
    assert_fails(
        &["ingest", s(&input), "--out", s(&out)],
        &out,
        &[
            "episode_000001.parquet",
            "episode 1",
            "task_index 9",
            "2 tasks",
        ],
    );
}

#[test]
fn keep_going_leaves_out_a_zarr_episode_that_fails() {
    let Some(python) = python(
        "keep_going_leaves_out_a_zarr_episode_that_fails",
        &["pyarrow"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let (input, config) = zarr_input(&python, "zarr-nan", dir.path());
    let out = dir.path().join("out");
    let report = crate::common::json(&crate::common::dpdata_ok(&[
        "ingest",
        s(&input),
        "--config",
        s(&config),
        "--out",
        s(&out),
        "--keep-going",
        "--json",
    ]));
    // make_inputs.py's episodes are 23, 17 and 30 frames; the NaN is in episode 0.
    assert_eq!(report["episodes"], 2);
    assert_eq!(report["frames"], 47);
    let warnings = report["inputs"][0]["warnings"].to_string();
    assert!(
        warnings.contains("episode 0 skipped (--keep-going)"),
        "{warnings}"
    );
    assert!(warnings.contains("frame 5 dim 1 is NaN"), "{warnings}");
}

/// An operating-system error is said once, with the file it is about, however many error layers
/// it went through (the chain `{:#}` prints does not repeat a cause the message already holds).
#[test]
fn an_os_error_is_said_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("missing.toml");
    let dataset = crate::common::sample_dataset(dir.path());
    let run = dir.path().join("run");
    for args in [
        vec!["config", "check", s(&missing)],
        vec![
            "ingest",
            s(&dataset),
            "--config",
            s(&missing),
            "--out",
            s(&run),
        ],
        vec![
            "train",
            s(&dataset),
            "--out",
            s(&run),
            "--config",
            s(&missing),
        ],
    ] {
        let out = dpdata(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert_eq!(
            stderr.matches("No such file or directory").count(),
            1,
            "{args:?}: {stderr}"
        );
        assert!(stderr.contains("missing.toml"), "{args:?}: {stderr}");
    }
}
