//! The CLI surface on the sample task: sample-data -> ingest -> inspect, config show/check, usage errors.

use dpdata_media::images::decode;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::Column;
use dpdata_tasks::sample_task::{SampleTask, Variant, DEFAULT_LEFT_SHARE};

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
    assert_eq!(raw_info["kind"], "mcap_folder");
    assert_eq!(raw_info["files"].as_array().map(Vec::len), Some(12));
    let demos = SampleTask::default().demos(12, 0);
    let steps: usize = demos.iter().map(|d| d.states.len()).sum();
    // 50, 20 and 10 messages per second over each demo's 10 fps steps.
    assert_eq!(
        raw_info["topics"]["/robot/joint_states"].as_u64(),
        Some(5 * steps as u64)
    );
    assert_eq!(
        raw_info["topics"]["/camera/image/compressed"].as_u64(),
        Some(steps as u64)
    );
    let preset = root().join("presets/sample.toml");
    let report = ingest_json(&raw, Some(&preset), &out);
    let frames = report["frames"].as_u64().expect("frames");
    // The grid ends at the last camera frame, whose jitter may put it a hair before the last step.
    assert!(
        frames <= steps as u64 && frames >= (steps - 12) as u64,
        "{frames} frames of {steps} steps"
    );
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
        vec!["action", "observation.image", "observation.state"],
        "configured features come in name order"
    );
    let text = dpdata_ok(&["inspect", out.to_str().expect("path")]);
    assert!(
        text.contains("chunks:") && text.contains("observation.image"),
        "{text}"
    );

    // Logs and datasets, images and all, are byte-identical when made twice.
    let raw_again = dir.path().join("raw-again");
    dpdata_ok(&[
        "sample-data",
        "--out",
        raw_again.to_str().expect("path"),
        "--episodes",
        "12",
    ]);
    assert!(
        tree_bytes(&raw) == tree_bytes(&raw_again),
        "two sample-data runs differ"
    );
    let again = dir.path().join("again");
    ingest_json(&raw, Some(&preset), &again);
    assert!(tree_bytes(&out) == tree_bytes(&again), "two ingests differ");
}

#[test]
fn sample_task_as_lerobot_passes_through() {
    let dir = tempfile::tempdir().expect("tempdir");
    let raw = dir.path().join("raw");
    let text = dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--out",
        raw.to_str().expect("path"),
        "--episodes",
        "4",
    ]);
    assert!(text.contains("4 episodes (3 left, 1 right)"), "{text}");
    let info = json(&dpdata_ok(&[
        "inspect",
        raw.to_str().expect("path"),
        "--json",
    ]));
    assert_eq!(info["codebase_version"], "v3.0");
    let steps: usize = SampleTask::default()
        .demos(4, 0)
        .iter()
        .map(|d| d.states.len())
        .sum();
    assert_eq!(info["frames"].as_u64(), Some(steps as u64));
    let config = dir.path().join("passthrough.toml");
    std::fs::write(&config, "[chunks]\nstate_dims = [0, 1]\n").expect("config");
    let report = ingest_json(&raw, Some(&config), &dir.path().join("dataset"));
    assert_eq!(report["frames"].as_u64(), Some(steps as u64));
}

/// `--variant vision`: every episode in its own scene, drawn into its frames (the state is the
/// agent's position alone), the same scenes and demonstrations as the task's own generator.
#[test]
fn vision_sample_task_draws_each_episodes_scene_into_its_frames() {
    let dir = tempfile::tempdir().expect("tempdir");
    let raw = dir.path().join("raw");
    let text = dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--variant",
        "vision",
        "--out",
        raw.to_str().expect("path"),
        "--episodes",
        "3",
        "--seed",
        "5",
    ]);
    assert!(
        text.contains("3 episodes (3 left, 0 right, one scene each)"),
        "{text}"
    );
    let expected = SampleTask::variant_demos(Variant::Vision, 3, 5, DEFAULT_LEFT_SHARE);
    let dataset = LeRobotDataset::open(&raw).expect("open");
    let camera = dataset
        .spec
        .feature_index("observation.image")
        .expect("camera");
    let mut index = 0;
    dataset
        .read_episodes(0, |episode| -> dpdata_schemas::Result<()> {
            let (scene, demo) = &expected[index];
            assert_eq!(episode.length, demo.states.len(), "episode {index}");
            let Column::Image(frames) = &episode.columns[camera] else {
                panic!("the camera is an image feature");
            };
            let first = decode(&frames[0], "camera")?;
            let start = demo.states[0];
            assert_eq!(
                first.pixels,
                scene.render([f64::from(start[0]), f64::from(start[1])]),
                "episode {index}'s first frame shows its scene"
            );
            index += 1;
            Ok(())
        })
        .expect("read");
    assert_eq!(index, 3);
    assert_ne!(expected[0].0, expected[1].0, "each episode has its scene");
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
        "clock = \"log_time\"",
        "method = \"asof\"",
        "on_stale = \"drop\"",
        "split = \"file\"",
        "gap = 1.0",
        "# sync.max_staleness",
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
    // Under --json a usage error is one JSON object on stdout too; --help is no error.
    let out = dpdata(&["train", "--json", "--steps", "many"]);
    assert_eq!(out.status.code(), Some(2));
    let reply = json(&String::from_utf8_lossy(&out.stdout));
    assert_eq!(
        (&reply["ok"], &reply["usage"]),
        (&serde_json::json!(false), &serde_json::json!(true))
    );
    assert!(
        reply["error"].as_str().is_some_and(|e| e.contains("many")),
        "{reply}"
    );
    let help = dpdata(&["check", "--help"]);
    assert_eq!(help.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&help.stdout).contains("--keep-prefix"));
}

#[test]
fn json_is_one_global_flag() {
    // Before the command or after it, --json gives the same one object: here inspect's failure.
    let missing = "/definitely/not/here";
    let before = dpdata(&["--json", "inspect", missing]);
    let after = dpdata(&["inspect", missing, "--json"]);
    for out in [&before, &after] {
        assert_eq!(out.status.code(), Some(1));
        let reply = json(&String::from_utf8_lossy(&out.stdout));
        assert_eq!(reply["ok"], serde_json::json!(false));
        assert!(
            reply["error"].as_str().is_some_and(|e| e.contains(missing)),
            "{reply}"
        );
    }
    assert_eq!(before.stdout, after.stdout);
    // One definition: a command's help lists the flag once, as the global one.
    let help = String::from_utf8_lossy(&dpdata(&["embed", "--help"]).stdout).into_owned();
    let flags: Vec<&str> = help
        .lines()
        .filter(|l| l.trim_start().starts_with("--json"))
        .collect();
    assert_eq!(flags.len(), 1, "{help}");
    assert!(flags[0].contains("the command's report"), "{help}");
    // A command with a JSON report gives it under the global flag.
    let test = "cli::json_is_one_global_flag";
    if crate::text::encoder(test, dpdata_text::EncoderKind::WordLlama).is_some() {
        let embedded = dpdata(&[
            "--json",
            "embed",
            "--text-encoder",
            "wordllama",
            "left",
            "right",
        ]);
        assert!(embedded.status.success());
        let reply = json(&String::from_utf8_lossy(&embedded.stdout));
        assert_eq!(
            reply["instructions"].as_array().map(Vec::len),
            Some(2),
            "{reply}"
        );
    }
}
