//! `dpdata check` finds damage planted in LeRobot datasets (one fault per test, its kind, file and
//! episode asserted), and nothing on clean ones: ours, the test writers', and the real G1 fixture
//! apart from the video its episode 0 lacks.

use std::path::Path;

use dpdata_media::images::decode;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::{Column, Episode};
use serde_json::Value;

use crate::common::{copy_tree, dpdata, fixtures, json, make_input, python, s};

/// `dpdata check --json` on `root`: its exit code and report.
fn checked(root: &Path) -> (Option<i32>, Value) {
    let out = dpdata(&["check", s(root), "--json"]);
    let report = json(&String::from_utf8_lossy(&out.stdout));
    (out.status.code(), report)
}

/// The errors among a report's findings.
fn errors(report: &Value) -> Vec<&Value> {
    report["findings"]
        .as_array()
        .expect("findings")
        .iter()
        .filter(|f| f["severity"] == "error")
        .collect()
}

/// The one error of `root`, as `(kind, file, episode, frame)`, after checking that it is the only
/// one and that the check failed.
fn the_finding(root: &Path) -> (String, String, Option<u64>, Option<u64>) {
    let (code, report) = checked(root);
    let errors = errors(&report);
    assert_eq!(errors.len(), 1, "{report:#}");
    assert_eq!(code, Some(1), "{report:#}");
    let f = errors[0];
    (
        f["kind"].as_str().expect("kind").to_string(),
        f["file"].as_str().unwrap_or_default().to_string(),
        f["episode"].as_u64(),
        f["frame"].as_u64(),
    )
}

/// A test writer's dataset of `kind` (`lerobot-v21`, `lerobot-v30`) and the venv's Python.
fn written(
    test: &str,
    kind: &str,
) -> Option<(tempfile::TempDir, std::path::PathBuf, std::path::PathBuf)> {
    let python = python(test, &["pyarrow"])?;
    let dir = tempfile::tempdir().expect("tempdir");
    let root = make_input(&python, kind, dir.path());
    let (code, report) = checked(&root);
    assert_eq!(code, Some(0), "a clean {kind} dataset: {report:#}");
    // The test writers write no statistics: a warning, and nothing else.
    let findings = report["findings"].as_array().expect("findings");
    assert_eq!(findings.len(), 1, "{report:#}");
    assert_eq!(findings[0]["severity"], "warning");
    assert_eq!(findings[0]["kind"], "missing_file");
    Some((dir, root, python))
}

/// Rewrites column `column` of the parquet file `file` with pyarrow: `expression` (Python, over the
/// column's values as the list `v`) gives the new values.
fn rewrite_column(python: &Path, file: &Path, column: &str, expression: &str) {
    let script = format!(
        "import sys, pyarrow as pa, pyarrow.parquet as pq\n\
         t = pq.read_table(sys.argv[1])\n\
         i = t.schema.get_field_index('{column}')\n\
         v = t.column(i).to_pylist()\n\
         v = {expression}\n\
         t = t.set_column(i, t.schema.field(i), pa.array(v, t.schema.field(i).type))\n\
         pq.write_table(t, sys.argv[1])"
    );
    let status = std::process::Command::new(python)
        .args(["-c", &script, s(file)])
        .status()
        .expect("python");
    assert!(status.success());
}

const EPISODE_1: &str = "data/chunk-000/episode_000001.parquet";

#[test]
fn a_frame_index_gap_is_found() {
    let Some((_dir, root, python)) = written("a_frame_index_gap_is_found", "lerobot-v21") else {
        return;
    };
    rewrite_column(
        &python,
        &root.join(EPISODE_1),
        "frame_index",
        "v[:5] + [x + 1 for x in v[5:]]",
    );
    let (kind, file, episode, frame) = the_finding(&root);
    assert_eq!((kind.as_str(), file.as_str()), ("index", EPISODE_1));
    assert_eq!((episode, frame), (Some(1), Some(5)));
}

#[test]
fn a_timestamp_off_the_frame_rate_is_found() {
    let Some((_dir, root, python)) =
        written("a_timestamp_off_the_frame_rate_is_found", "lerobot-v21")
    else {
        return;
    };
    rewrite_column(
        &python,
        &root.join(EPISODE_1),
        "timestamp",
        "[t + (0.01 if k == 7 else 0) for k, t in enumerate(v)]",
    );
    let (kind, file, episode, frame) = the_finding(&root);
    assert_eq!((kind.as_str(), file.as_str()), ("timestamp", EPISODE_1));
    assert_eq!((episode, frame), (Some(1), Some(7)));
}

#[test]
fn a_task_not_listed_is_found() {
    let Some((_dir, root, python)) = written("a_task_not_listed_is_found", "lerobot-v21") else {
        return;
    };
    rewrite_column(
        &python,
        &root.join(EPISODE_1),
        "task_index",
        "[9 for _ in v]",
    );
    let (kind, file, episode, _) = the_finding(&root);
    assert_eq!((kind.as_str(), file.as_str()), ("task", EPISODE_1));
    assert_eq!(episode, Some(1));
}

#[test]
fn totals_that_disagree_with_the_episodes_are_found() {
    let Some((_dir, root, _)) = written(
        "totals_that_disagree_with_the_episodes_are_found",
        "lerobot-v30",
    ) else {
        return;
    };
    let path = root.join("meta/info.json");
    let mut info: Value =
        serde_json::from_slice(&std::fs::read(&path).expect("info")).expect("JSON");
    info["total_frames"] = serde_json::json!(info["total_frames"].as_u64().expect("frames") + 1);
    std::fs::write(&path, serde_json::to_vec(&info).expect("JSON")).expect("write");
    let (kind, file, episode, _) = the_finding(&root);
    assert_eq!(
        (kind.as_str(), file.as_str(), episode),
        ("metadata", "meta/info.json", None)
    );
}

#[test]
fn a_missing_video_and_an_unreadable_data_file_are_found() {
    let Some((_dir, root, _)) = written(
        "a_missing_video_and_an_unreadable_data_file_are_found",
        "lerobot-v21",
    ) else {
        return;
    };
    let video = "videos/chunk-000/observation.images.front/episode_000002.mp4";
    std::fs::remove_file(root.join(video)).expect("remove");
    let (kind, file, episode, _) = the_finding(&root);
    assert_eq!(
        (kind.as_str(), file.as_str(), episode),
        ("missing_file", video, Some(2))
    );
    let bytes = std::fs::read(root.join(EPISODE_1)).expect("read");
    std::fs::write(root.join(EPISODE_1), &bytes[..bytes.len() / 2]).expect("truncate");
    let (_, report) = checked(&root);
    let kinds: Vec<(&str, &str, u64)> = errors(&report)
        .into_iter()
        .map(|f| {
            (
                f["kind"].as_str().expect("kind"),
                f["file"].as_str().expect("file"),
                f["episode"].as_u64().expect("episode"),
            )
        })
        .collect();
    assert_eq!(
        kinds,
        [
            ("unreadable_file", EPISODE_1, 1),
            ("missing_file", video, 2)
        ]
    );
}

#[test]
fn a_stale_version_tag_is_found() {
    let Some((_dir, root, _)) = written("a_stale_version_tag_is_found", "lerobot-v30") else {
        return;
    };
    std::fs::write(
        root.join("meta/episodes.jsonl"),
        "{\"episode_index\": 0, \"tasks\": [\"pick the cube\"], \"length\": 23}\n",
    )
    .expect("write");
    let (kind, file, episode, _) = the_finding(&root);
    assert_eq!(
        (kind.as_str(), file.as_str(), episode),
        ("version", "meta/info.json", None)
    );
}

#[test]
fn our_datasets_and_the_real_g1_check_clean_but_for_its_missing_video() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = crate::common::sample_dataset(dir.path());
    let (code, report) = checked(&dataset);
    assert_eq!(
        (code, &report["findings"]),
        (Some(0), &serde_json::json!([])),
        "{report:#}"
    );
    let text = String::from_utf8_lossy(&dpdata(&["check", s(&dataset)]).stdout).to_string();
    assert!(text.contains("v3.0, 40 episodes"), "{text}");
    assert!(text.contains("errors: 0, warnings: 0"), "{text}");

    let Some(fixtures) =
        fixtures("our_datasets_and_the_real_g1_check_clean_but_for_its_missing_video")
    else {
        return;
    };
    let g1 = fixtures.join("lerobot/g1-v2.1");
    let (kind, file, episode, _) = the_finding(&g1);
    assert_eq!(kind, "missing_file");
    assert_eq!(episode, Some(0));
    assert!(file.ends_with("episode_000000.mp4"), "{file}");
    // Every frame of its other videos decodes at its time.
    let deep = dpdata(&["check", s(&g1), "--deep", "--json"]);
    let report = json(&String::from_utf8_lossy(&deep.stdout));
    let kinds: Vec<&str> = errors(&report)
        .iter()
        .map(|f| f["kind"].as_str().expect("kind"))
        .collect();
    assert_eq!(kinds, ["missing_file"], "{report:#}");
}

#[test]
fn a_feature_of_another_shape_than_declared_is_found() {
    let Some((_dir, root, _)) = written(
        "a_feature_of_another_shape_than_declared_is_found",
        "lerobot-v30",
    ) else {
        return;
    };
    let path = root.join("meta/info.json");
    let mut info: Value =
        serde_json::from_slice(&std::fs::read(&path).expect("info")).expect("JSON");
    info["features"]["observation.state"]["shape"] = serde_json::json!([4]);
    std::fs::write(&path, serde_json::to_vec(&info).expect("JSON")).expect("write");
    let (kind, file, episode, _) = the_finding(&root);
    assert_eq!(
        (kind.as_str(), file.as_str(), episode),
        ("feature", "data/chunk-000/file-000.parquet", None)
    );
}

/// Episodes `range` of the LeRobot dataset at `root` (cameras decoded), each read whole or up to
/// its frames in `prefixes` (`(episode_index, frames)`).
fn read_range(
    root: &Path,
    range: std::ops::Range<usize>,
    prefixes: &[(usize, usize)],
) -> (LeRobotDataset, Vec<Episode>) {
    let mut dataset = LeRobotDataset::open(root).expect("open");
    dataset.prefixes = prefixes.iter().copied().collect();
    let mut episodes = Vec::new();
    dataset
        .read_episode_range(range, 0, |e| -> dpdata_schemas::Result<()> {
            episodes.push(e);
            Ok(())
        })
        .expect("read episodes");
    (dataset, episodes)
}

/// Checks the repaired dataset's episodes are the source's `kept` episodes (cut to `prefixes`),
/// frame for frame: every feature of the repaired one (vectors equal, camera frames equal once
/// decoded).
fn assert_frames_equal(
    repaired: &Path,
    source: &Path,
    kept: std::ops::Range<usize>,
    prefixes: &[(usize, usize)],
) {
    let (ours, written) = read_range(repaired, 0..kept.len(), &[]);
    let (theirs, originals) = read_range(source, kept, prefixes);
    assert_eq!(written.len(), originals.len());
    for (a, b) in written.iter().zip(&originals) {
        assert_eq!(a.length, b.length);
        assert_eq!(a.task, b.task);
        for (f, column) in ours.spec.features.iter().zip(&a.columns) {
            let at = theirs
                .spec
                .feature_index(&f.name)
                .expect("feature in the source");
            match (column, &b.columns[at]) {
                (Column::Vector(x), Column::Vector(y)) => assert_eq!(x, y, "{}", f.name),
                (Column::Image(x), Column::Image(y)) => {
                    for (p, q) in x.iter().zip(y) {
                        let decoded = |png: &[u8]| decode(png, &f.name).expect("frame").pixels;
                        assert!(decoded(p) == decoded(q), "{} differs", f.name);
                    }
                }
                _ => panic!("{}: another kind of column", f.name),
            }
        }
    }
}

/// `dpdata check --repair --json`, insisting on success; the report.
fn repaired(source: &Path, out: &Path) -> Value {
    repaired_with(source, out, &[])
}

/// [`repaired`] with `extra` flags.
fn repaired_with(source: &Path, out: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["check", s(source), "--repair", "--out", s(out), "--json"];
    args.extend_from_slice(extra);
    json(&crate::common::dpdata_ok(&args))
}

/// Each episode of a repair report as `(episode, fate, new index, frames of a cut one)`.
fn fates(report: &Value) -> Vec<(u64, String, Option<u64>, Option<u64>)> {
    report["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| {
            (
                e["episode"].as_u64().expect("episode"),
                e["fate"].as_str().expect("fate").to_string(),
                e["new_index"].as_u64(),
                e["frames"].as_u64(),
            )
        })
        .collect()
}

/// With --keep-prefix, an episode cut short keeps the frames before the first one an error is
/// about: episode 1 has a frame_index gap at frame 5, episode 2's video holds 17 of its 30 frames.
/// The output checks clean, loads in HF `datasets` and equals the source's prefixes frame for
/// frame; without the flag both episodes are dropped.
#[test]
fn keep_prefix_writes_the_verified_frames_of_episodes_cut_short() {
    let test = "keep_prefix_writes_the_verified_frames_of_episodes_cut_short";
    let Some((dir, root, python)) = written(test, "lerobot-v21") else {
        return;
    };
    rewrite_column(
        &python,
        &root.join(EPISODE_1),
        "frame_index",
        "v[:5] + [x + 1 for x in v[5:]]",
    );
    let video = |e: u32| format!("videos/chunk-000/observation.images.front/episode_{e:06}.mp4");
    std::fs::copy(root.join(video(1)), root.join(video(2))).expect("copy");
    let out = dir.path().join("cut");
    let report = repaired_with(&root, &out, &["--keep-prefix"]);
    let cut = |e: u64, new: u64, frames: u64| (e, "cut".to_string(), Some(new), Some(frames));
    assert_eq!(
        fates(&report),
        [
            (0, "kept".to_string(), Some(0), None),
            cut(1, 1, 5),
            cut(2, 2, 17)
        ],
        "{report:#}"
    );
    let reason = report["episodes"][1]["reasons"][0]
        .as_str()
        .expect("reason");
    assert!(
        reason.contains("[index]") && reason.contains("(frame 5)"),
        "{reason}"
    );
    assert_eq!(report["frames"], 23 + 5 + 17);
    let (code, check) = checked(&out);
    assert_eq!(
        (code, &check["findings"]),
        (Some(0), &serde_json::json!([])),
        "{check:#}"
    );
    crate::common::run_python(&python, "check_dataset.py", &[s(&out), s(&out)]);
    assert_frames_equal(&out, &root, 0..3, &[(1, 5), (2, 17)]);

    let whole = dir.path().join("whole");
    let dropped = |e: u64| (e, "dropped".to_string(), None, None);
    assert_eq!(
        fates(&repaired(&root, &whole)),
        [
            (0, "kept".to_string(), Some(0), None),
            dropped(1),
            dropped(2)
        ]
    );
}

/// A v2.1 dataset whose last episode's data file was cut mid-file is repaired to the earlier
/// episodes: re-indexed, clean by `check`, read by HF `datasets`, equal frame for frame; the source
/// is left as it was.
#[test]
fn repair_keeps_the_episodes_before_a_truncated_data_file() {
    let Some((dir, root, python)) = written(
        "repair_keeps_the_episodes_before_a_truncated_data_file",
        "lerobot-v21",
    ) else {
        return;
    };
    let last = "data/chunk-000/episode_000002.parquet";
    let bytes = std::fs::read(root.join(last)).expect("read");
    std::fs::write(root.join(last), &bytes[..bytes.len() * 2 / 3]).expect("truncate");
    let before = crate::common::tree_bytes(&root);
    let out = dir.path().join("repaired");
    let report = repaired(&root, &out);
    assert_eq!(
        crate::common::tree_bytes(&root),
        before,
        "the source changed"
    );
    let fates: Vec<(u64, &str, Option<u64>)> = report["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| {
            (
                e["episode"].as_u64().expect("episode"),
                e["fate"].as_str().expect("fate"),
                e["new_index"].as_u64(),
            )
        })
        .collect();
    assert_eq!(
        fates,
        [
            (0, "kept", Some(0)),
            (1, "kept", Some(1)),
            (2, "dropped", None)
        ]
    );
    let reason = report["episodes"][2]["reasons"][0]
        .as_str()
        .expect("reason");
    assert!(
        reason.contains("unreadable_file") && reason.contains(last),
        "{reason}"
    );
    assert_eq!(report["kept"], 2);
    let (code, check) = checked(&out);
    assert_eq!(
        (code, &check["findings"]),
        (Some(0), &serde_json::json!([])),
        "{check:#}"
    );
    assert_eq!(check["episodes"], 2);
    crate::common::run_python(&python, "check_dataset.py", &[s(&out), s(&out)]);
    assert_frames_equal(&out, &root, 0..2, &[]);
    assert!(out.join("dpdata/chunks.json").is_file());
}

/// The real G1 fixture, whose episode 0 lacks its camera's video, is repaired to episodes 1 and 2.
#[test]
fn repair_writes_the_g1_episodes_that_are_whole() {
    let Some(fixtures) = fixtures("repair_writes_the_g1_episodes_that_are_whole") else {
        return;
    };
    let g1 = fixtures.join("lerobot/g1-v2.1");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("g1");
    let report = repaired(&g1, &out);
    let kept: Vec<(u64, Option<u64>)> = report["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| {
            (
                e["episode"].as_u64().expect("episode"),
                e["new_index"].as_u64(),
            )
        })
        .collect();
    assert_eq!(kept, [(0, None), (1, Some(0)), (2, Some(1))]);
    let reason = report["episodes"][0]["reasons"][0]
        .as_str()
        .expect("reason");
    assert!(
        reason.contains("missing_file") && reason.contains("episode_000000.mp4"),
        "{reason}"
    );
    let (code, check) = checked(&out);
    assert_eq!(
        (code, &check["findings"]),
        (Some(0), &serde_json::json!([])),
        "{check:#}"
    );
    assert_frames_equal(&out, &g1, 1..3, &[]);
    if let Some(python) = python(
        "repair_writes_the_g1_episodes_that_are_whole",
        &["datasets", "pyarrow"],
    ) {
        crate::common::run_python(&python, "check_dataset.py", &[s(&out), s(&out)]);
    }
    // The repair is refused where nothing is whole, and writes nothing.
    let failed = dpdata(&["check", s(&out), "--repair"]);
    assert!(!failed.status.success());
    assert!(String::from_utf8_lossy(&failed.stderr).contains("--out"));
}

/// A video shorter than its episode is found without decoding; a video whose frames are off their
/// times (episode 1 of `lerobot-v30-late-video` starts 10 ms late in its file) only with `--deep`,
/// which names the episode and its first frame.
#[test]
fn videos_that_do_not_cover_their_episodes_are_found() {
    let test = "videos_that_do_not_cover_their_episodes_are_found";
    let Some((_dir, root, _)) = written(test, "lerobot-v21") else {
        return;
    };
    let video = |e: u32| format!("videos/chunk-000/observation.images.front/episode_{e:06}.mp4");
    // Episode 1's 17 frames in place of episode 2's 30.
    std::fs::copy(root.join(video(1)), root.join(video(2))).expect("copy");
    let (kind, file, episode, _) = the_finding(&root);
    assert_eq!(
        (kind.as_str(), file.as_str(), episode),
        ("video", video(2).as_str(), Some(2))
    );

    let Some((_late_dir, late, _)) = written(test, "lerobot-v30-late-video") else {
        return;
    };
    let out = dpdata(&["check", s(&late), "--deep", "--json"]);
    let report = json(&String::from_utf8_lossy(&out.stdout));
    let found: Vec<(&str, u64, u64)> = errors(&report)
        .into_iter()
        .map(|f| {
            (
                f["kind"].as_str().expect("kind"),
                f["episode"].as_u64().expect("episode"),
                f["frame"].as_u64().expect("frame"),
            )
        })
        .collect();
    assert_eq!(found, [("video", 1, 0)], "{report:#}");
    assert_eq!(out.status.code(), Some(1));
    let message = errors(&report)[0]["message"].as_str().expect("message");
    assert!(
        message.starts_with("17 of the episode's 17 frames"),
        "{message}"
    );
}

/// Statistics that drifted from the data are found: one mean in a copy of the real G1 fixture's
/// `meta/episodes_stats.jsonl` (v2.1, per episode), one max in a dpdata v3.0 `meta/stats.json`.
/// The untouched files (LeRobot's own and dpdata's) agree with the data.
#[test]
fn statistics_that_drifted_from_the_data_are_found() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = crate::common::sample_dataset(dir.path());
    let stats = dataset.join("meta/stats.json");
    let mut value = json(&std::fs::read_to_string(&stats).expect("stats"));
    let max = value["observation.state"]["max"][1].as_f64().expect("max");
    value["observation.state"]["max"][1] = serde_json::json!(max + 0.01);
    std::fs::write(&stats, value.to_string()).expect("write");
    let (kind, file, episode, _) = the_finding(&dataset);
    assert_eq!(
        (kind.as_str(), file.as_str(), episode),
        ("stats", "meta/stats.json", None)
    );
    let (_, report) = checked(&dataset);
    let message = errors(&report)[0]["message"].as_str().expect("message");
    assert!(
        message.starts_with("`observation.state`[1] max"),
        "{message}"
    );

    let Some(fixtures) = fixtures("statistics_that_drifted_from_the_data_are_found") else {
        return;
    };
    let g1 = dir.path().join("g1");
    copy_tree(&fixtures.join("lerobot/g1-v2.1"), &g1);
    let path = g1.join("meta/episodes_stats.jsonl");
    let lines: Vec<String> = std::fs::read_to_string(&path)
        .expect("episodes_stats")
        .lines()
        .map(|line| {
            let mut value = json(line);
            if value["episode_index"] == 1 {
                let mean = value["stats"]["action"]["mean"][3].as_f64().expect("mean");
                value["stats"]["action"]["mean"][3] = serde_json::json!(mean + 0.5);
            }
            value.to_string()
        })
        .collect();
    std::fs::write(&path, lines.join("\n")).expect("write");
    let (_, report) = checked(&g1);
    let found: Vec<(&str, &str, Option<u64>)> = errors(&report)
        .into_iter()
        .map(|f| {
            (
                f["kind"].as_str().expect("kind"),
                f["file"].as_str().expect("file"),
                f["episode"].as_u64(),
            )
        })
        .collect();
    assert_eq!(
        found,
        [
            ("stats", "meta/episodes_stats.jsonl", Some(1)),
            (
                "missing_file",
                "videos/chunk-000/observation.images.cam_high/episode_000000.mp4",
                Some(0)
            )
        ],
        "{report:#}"
    );
}

/// Image frames stored in the data file: one whose PNG is cut after its header is found only with
/// `--deep` (which decodes every frame), one of another size than `info.json` declares from its
/// header alone. Each is named by the data file, episode and frame.
#[test]
fn image_frames_that_do_not_read_are_found() {
    let test = "image_frames_that_do_not_read_are_found";
    let Some(python) = python(test, &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let clean = dir.path().join("clean");
    crate::common::dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--variant",
        "vision",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--out",
        s(&clean),
    ]);
    let (code, report) = checked(&clean);
    assert_eq!((code, errors(&report).len()), (Some(0), 0), "{report:#}");
    let file = "data/chunk-000/file-000.parquet";
    let found = |root: &Path, deep: bool| -> Vec<(String, String, u64, u64)> {
        let mut args = vec!["check", s(root), "--json"];
        if deep {
            args.push("--deep");
        }
        let out = dpdata(&args);
        errors(&json(&String::from_utf8_lossy(&out.stdout)))
            .into_iter()
            .map(|f| {
                (
                    f["kind"].as_str().expect("kind").to_string(),
                    f["file"].as_str().expect("file").to_string(),
                    f["episode"].as_u64().expect("episode"),
                    f["frame"].as_u64().expect("frame"),
                )
            })
            .collect()
    };
    // Row 5 (episode 0, frame 5) cut to its first 60 bytes: the signature and header are whole.
    let cut = dir.path().join("cut");
    copy_tree(&clean, &cut);
    rewrite_column(
        &python,
        &cut.join(file),
        "observation.image",
        "[dict(c, bytes=c['bytes'][:60]) if k == 5 else c for k, c in enumerate(v)]",
    );
    assert_eq!(found(&cut, false), []);
    let fault = |kind: &str, frame| vec![(kind.to_string(), file.to_string(), 0, frame)];
    assert_eq!(found(&cut, true), fault("unreadable_file", 5));
    // Row 7 a whole 32x32 PNG in a 64x64 camera.
    let small = dpdata_media::images::encode_png(&[9u8; 32 * 32 * 3], 32, 32, 3).expect("png");
    let hex: String = small.iter().map(|b| format!("{b:02x}")).collect();
    let resized = dir.path().join("resized");
    copy_tree(&clean, &resized);
    rewrite_column(
        &python,
        &resized.join(file),
        "observation.image",
        &format!(
            "[dict(c, bytes=bytes.fromhex('{hex}')) if k == 7 else c for k, c in enumerate(v)]"
        ),
    );
    assert_eq!(found(&resized, false), fault("feature", 7));
}
