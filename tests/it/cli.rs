//! The CLI surface on the sample task: sample-data -> ingest -> inspect, config show/check, usage errors.

use crate::common::{dpdata, dpdata_ok, ingest_json, json, root, tree_bytes};

#[test]
fn sample_task_ingests_and_inspects() {
    let dir = tempfile::tempdir().expect("tempdir");
    let raw = dir.path().join("raw");
    let out = dir.path().join("dataset");
    let text = dpdata_ok(&[
        "sample-data",
        "--out",
        raw.to_str().expect("path"),
        "--episodes",
        "12",
    ]);
    assert!(text.contains("12 episodes (9 left, 3 right)"), "{text}");
    let raw_info = json(&dpdata_ok(&[
        "inspect",
        raw.to_str().expect("path"),
        "--json",
    ]));
    assert_eq!(raw_info["kind"], "lerobot");
    assert_eq!(raw_info["codebase_version"], "v3.0");
    let preset = root().join("presets/sample.toml");
    let report = ingest_json(&raw, Some(&preset), &out);
    let frames = raw_info["frames"].as_u64().expect("frames");
    assert_eq!(report["frames"].as_u64(), Some(frames));
    assert_eq!(report["chunk_rows"].as_u64(), Some(frames - 7 * 12));
    let info = json(&dpdata_ok(&[
        "inspect",
        out.to_str().expect("path"),
        "--json",
    ]));
    assert_eq!(info["kind"], "dpdata");
    assert_eq!(info["episodes"], 12);
    assert_eq!(info["chunks"]["rows"].as_u64(), Some(frames - 7 * 12));
    assert_eq!(info["chunks"]["obs_horizon"], 2);
    assert_eq!(info["chunks"]["pred_horizon"], 16);
    assert_eq!(info["chunks"]["action"], "relative");
    let features: Vec<&str> = info["features"]
        .as_array()
        .expect("features")
        .iter()
        .map(|f| f["name"].as_str().expect("name"))
        .collect();
    assert_eq!(
        features,
        vec!["observation.state", "action", "observation.image"],
        "a pass-through keeps the source order"
    );
    let text = dpdata_ok(&["inspect", out.to_str().expect("path")]);
    assert!(
        text.contains("chunks:") && text.contains("observation.image"),
        "{text}"
    );

    // Images and all: two ingests of the same input are byte-identical.
    let again = dir.path().join("again");
    ingest_json(&raw, Some(&preset), &again);
    assert!(tree_bytes(&out) == tree_bytes(&again), "two ingests differ");
}

#[test]
fn config_show_prints_every_default_and_check_accepts_presets() {
    let shown = dpdata_ok(&["config", "show"]);
    for key in [
        "obs_horizon = 2",
        "pred_horizon = 16",
        "action_horizon = 8",
        "action = \"relative\"",
        "relative_to = \"observation.state\"",
        "# fps =",
    ] {
        assert!(shown.contains(key), "`{key}` missing from:\n{shown}");
    }
    for preset in ["pusht.toml", "sample.toml"] {
        let path = root().join("presets").join(preset);
        let value = json(&dpdata_ok(&[
            "config",
            "check",
            path.to_str().expect("path"),
            "--json",
        ]));
        assert_eq!(value["ok"], true);
    }
    let pusht = dpdata_ok(&[
        "config",
        "show",
        root().join("presets/pusht.toml").to_str().expect("path"),
    ]);
    assert!(
        pusht.contains("state_dims = [\n    18,\n    19,\n]")
            || pusht.contains("state_dims = [18, 19]"),
        "{pusht}"
    );
}

#[test]
fn usage_errors_exit_with_2() {
    assert_eq!(dpdata(&["ingest"]).status.code(), Some(2));
    assert_eq!(dpdata(&["frobnicate"]).status.code(), Some(2));
    assert_eq!(
        dpdata(&["inspect", "/definitely/not/here"]).status.code(),
        Some(1)
    );
}
