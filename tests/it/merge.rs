//! `dpdata ingest --shard I/N` and `dpdata merge`: the shards of an ingest merge into the dataset one
//! ingest writes, byte for byte (Push-T's zarr split 2, 3 and 7 ways; 40 sample logs split 4 ways),
//! ingested datasets merge as LeRobot's aggregate does, and what cannot merge says why.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{dpdata, dpdata_ok, fixtures, json, python, root, run_python, s, tree_bytes};

/// Ingests `inputs` whole into `dir/whole`, then as `count` shards merged into `dir/merged-COUNT`;
/// asserts every file is the same and gives the merged dataset. The shards are merged in reverse
/// order (a merge puts shards in their order itself).
fn shards_merge_to_the_whole(
    inputs: &[&Path],
    config: &Path,
    dir: &Path,
    counts: &[usize],
) -> Vec<PathBuf> {
    let ingest = |out: &Path, shard: Option<String>| -> serde_json::Value {
        let mut args: Vec<String> = vec!["ingest".into()];
        args.extend(inputs.iter().map(|p| s(p).to_string()));
        args.extend([
            "--config".into(),
            s(config).into(),
            "--out".into(),
            s(out).into(),
        ]);
        if let Some(shard) = shard {
            args.extend(["--shard".into(), shard]);
        }
        args.push("--json".into());
        json(&dpdata_ok(
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        ))
    };
    let whole = dir.join("whole");
    let report = ingest(&whole, None);
    let expected = tree_bytes(&whole);
    let mut merged_sets = Vec::new();
    for &count in counts {
        let mut shards = Vec::new();
        let mut episodes = 0;
        for index in 0..count {
            let shard = dir.join(format!("shard-{count}-{index}"));
            let part = ingest(&shard, Some(format!("{index}/{count}")));
            let episodes_here = part["episodes"].as_u64().expect("episodes");
            assert!(episodes_here > 0, "shard {index}/{count} is empty");
            episodes += episodes_here;
            shards.push(shard);
        }
        assert_eq!(episodes, report["episodes"].as_u64().expect("episodes"));
        let merged = dir.join(format!("merged-{count}"));
        let mut args = vec!["merge".to_string()];
        args.extend(shards.iter().rev().map(|p| s(p).to_string()));
        args.extend(["--out".into(), s(&merged).into(), "--json".into()]);
        let merged_report = json(&dpdata_ok(
            &args.iter().map(String::as_str).collect::<Vec<_>>(),
        ));
        assert_eq!(merged_report["episodes"], report["episodes"]);
        assert_eq!(merged_report["chunk_rows"], report["chunk_rows"]);
        let got = tree_bytes(&merged);
        let names = |t: &[(String, Vec<u8>)]| t.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
        assert_eq!(names(&got), names(&expected), "{count} shards: the files");
        for ((name, a), (_, b)) in got.iter().zip(&expected) {
            assert!(
                a == b,
                "{count} shards: {name} differs from the single ingest's"
            );
        }
        for shard in shards {
            std::fs::remove_dir_all(shard).expect("rm shard");
        }
        merged_sets.push(merged);
    }
    merged_sets
}

#[test]
fn pusht_zarr_shards_merge_to_the_single_ingest_byte_for_byte() {
    let Some(fixtures) = fixtures("pusht_zarr_shards_merge") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let zarr = fixtures.join("pusht/pusht_cchi_v7_replay.zarr");
    let merged = shards_merge_to_the_whole(
        &[&zarr],
        &root().join("presets/pusht.toml"),
        dir.path(),
        &[2, 3, 7],
    );
    // Every shard hashed the same zarr; the merge lists it once, as the ingest does.
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(merged[2].join("dpdata/manifest.json")).expect("manifest"),
    )
    .expect("json");
    assert_eq!(manifest["inputs"].as_array().map(Vec::len), Some(1));
    assert!(manifest.get("shard").is_none());
}

#[test]
fn sample_log_shards_merge_to_the_single_ingest_and_datasets_reads_the_merge() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "40"]);
    let merged = shards_merge_to_the_whole(
        &[&logs],
        &root().join("presets/sample.toml"),
        dir.path(),
        &[4],
    );
    // A shard's manifest says which it is and where its inputs were.
    let shard = dir.path().join("one-shard");
    dpdata_ok(&[
        "ingest",
        s(&logs),
        "--config",
        s(&root().join("presets/sample.toml")),
        "--out",
        s(&shard),
        "--shard",
        "2/4",
    ]);
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(shard.join("dpdata/manifest.json")).expect("manifest"),
    )
    .expect("json");
    assert_eq!(
        manifest["shard"],
        serde_json::json!({"index": 2, "count": 4})
    );
    let positions: Vec<u64> = manifest["inputs"]
        .as_array()
        .expect("inputs")
        .iter()
        .map(|i| i["position"].as_u64().expect("position"))
        .collect();
    assert!(!positions.is_empty() && positions.windows(2).all(|w| w[0] < w[1]));
    for p in &positions {
        let name = format!("episode_{p:06}.mcap");
        assert!(manifest["inputs"].to_string().contains(&name), "{name}");
    }
    // A Slurm array task gets the same shard from its environment.
    let from_env = dir.path().join("from-env");
    let out = Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(["ingest", s(&logs), "--config"])
        .arg(root().join("presets/sample.toml"))
        .args(["--out", s(&from_env), "--shard", "env"])
        .env("SLURM_ARRAY_TASK_ID", "3")
        .env("SLURM_ARRAY_TASK_MIN", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "4")
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(tree_bytes(&from_env) == tree_bytes(&shard), "--shard env");

    let Some(python) = python("sample_log_shards_merge_datasets") else {
        return;
    };
    let check = json(&run_python(
        &python,
        "check_dataset.py",
        &[s(&merged[0]), s(&dir.path().join("whole"))],
    ));
    assert_eq!(check["datasets_features"]["observation.image"], "Image");
}

#[test]
fn ingested_datasets_merge_in_order_as_one_ingest_of_all_their_inputs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = root().join("presets/sample.toml");
    let (a, b) = (dir.path().join("logs-a"), dir.path().join("logs-b"));
    dpdata_ok(&[
        "sample-data",
        "--out",
        s(&a),
        "--episodes",
        "6",
        "--seed",
        "1",
    ]);
    dpdata_ok(&[
        "sample-data",
        "--out",
        s(&b),
        "--episodes",
        "5",
        "--seed",
        "2",
    ]);
    let ingest = |inputs: &[&Path], out: &Path| {
        let mut args = vec!["ingest"];
        args.extend(inputs.iter().map(|p| s(p)));
        args.extend(["--config", s(&config), "--out", s(out)]);
        dpdata_ok(&args);
    };
    let (da, db, whole) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("whole"),
    );
    ingest(&[&a], &da);
    ingest(&[&b], &db);
    ingest(&[&a, &b], &whole);
    let merged = dir.path().join("merged");
    let report = json(&dpdata_ok(&[
        "merge",
        s(&da),
        s(&db),
        "--out",
        s(&merged),
        "--json",
    ]));
    assert_eq!(report["episodes"], 11);
    assert_eq!(report["inputs"].as_array().map(Vec::len), Some(11));
    assert!(tree_bytes(&merged) == tree_bytes(&whole));

    // What cannot merge names both datasets and the difference.
    let shard = dir.path().join("shard");
    let mut args = vec!["ingest", s(&a), "--config", s(&config)];
    args.extend(["--out", s(&shard), "--shard", "0/2"]);
    dpdata_ok(&args);
    let refused = |args: &[&str], words: &[&str]| {
        let out = dpdata(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let stderr = String::from_utf8_lossy(&out.stderr);
        for word in words {
            assert!(stderr.contains(word), "{args:?}: `{word}` not in {stderr}");
        }
    };
    let refused_out = dir.path().join("refused");
    let to = s(&refused_out);
    refused(
        &["merge", s(&da), s(&shard), "--out", to],
        &[s(&da), s(&shard), "shard"],
    );
    refused(
        &["merge", s(&shard), "--out", to],
        &["the shards given are [0] of 2"],
    );
    let other = dir.path().join("other-config");
    let toml = dir.path().join("other.toml");
    let text = std::fs::read_to_string(&config).expect("config");
    std::fs::write(
        &toml,
        text.replace("pred_horizon = 16", "pred_horizon = 12"),
    )
    .expect("write");
    dpdata_ok(&["ingest", s(&b), "--config", s(&toml), "--out", s(&other)]);
    refused(
        &["merge", s(&da), s(&other), "--out", to],
        &[s(&da), s(&other), "chunk spec"],
    );
    let augmented = dir.path().join("augmented");
    dpdata_ok(&[
        "augment",
        s(&da),
        "--config",
        s(&root().join("presets/sample-mirror.toml")),
        "--out",
        s(&augmented),
    ]);
    refused(
        &["merge", s(&da), s(&augmented), "--out", to],
        &[s(&augmented), "augment the merge"],
    );
    assert!(!dir.path().join("refused").exists());
}
