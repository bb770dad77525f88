//! `dpdata ingest --shard I/N` and `dpdata merge`: the shards of an ingest merge into the dataset one
//! ingest writes, byte for byte (Push-T's zarr split 2, 3 and 7 ways; 40 sample logs split 4 ways),
//! ingested datasets merge as LeRobot's aggregate does, and what cannot merge says why.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{
    assert_no_staging_folders, dpdata, dpdata_ok, fixtures, json, python, root, run_python, s,
    tree_bytes,
};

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
            episodes += part["episodes"].as_u64().expect("episodes");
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

    let Some(python) = python("sample_log_shards_merge_datasets", &["datasets", "pyarrow"]) else {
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
fn a_shard_that_holds_no_input_completes_and_merges() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "1"]);
    // One log among 8 shards: 7 of them hold nothing.
    let merged = shards_merge_to_the_whole(
        &[&logs],
        &root().join("presets/sample.toml"),
        dir.path(),
        &[8],
    );
    assert!(merged[0].join("meta/info.json").is_file());
    let empty = dir.path().join("empty");
    let log = logs.join("episode_000000.mcap");
    let config = root().join("presets/sample.toml");
    let taker = (0..8)
        .find(|i| {
            let out = dir.path().join(format!("probe-{i}"));
            let shard = format!("{i}/8");
            let report = json(&dpdata_ok(&[
                "ingest",
                s(&log),
                "--config",
                s(&config),
                "--out",
                s(&out),
                "--shard",
                &shard,
                "--json",
            ]));
            report["episodes"] == 1
        })
        .expect("one shard takes the log");
    let other = format!("{}/8", (taker + 1) % 8);
    dpdata_ok(&[
        "ingest",
        s(&log),
        "--config",
        s(&config),
        "--out",
        s(&empty),
        "--shard",
        &other,
    ]);
    let manifest: serde_json::Value = serde_json::from_slice(
        &std::fs::read(empty.join("dpdata/manifest.json")).expect("manifest"),
    )
    .expect("json");
    assert_eq!(manifest["inputs"], serde_json::json!([]));
    assert_eq!(manifest["episodes"], serde_json::json!([]));
    assert!(!empty.join("meta").exists());
}

/// Two sample-task log folders (6 demos of seed 1, 5 of seed 2) and each ingested with
/// `presets/sample.toml`, shared by the merge tests below (made once per test process).
struct TwoIngests {
    /// The logs.
    a: PathBuf,
    b: PathBuf,
    /// Their datasets.
    da: PathBuf,
    db: PathBuf,
}

/// `dpdata ingest INPUTS... --config presets/sample.toml --out OUT`.
fn ingest_sample(inputs: &[&Path], out: &Path) {
    let config = root().join("presets/sample.toml");
    let mut args = vec!["ingest"];
    args.extend(inputs.iter().map(|p| s(p)));
    args.extend(["--config", s(&config), "--out", s(out)]);
    dpdata_ok(&args);
}

fn two_ingests() -> &'static TwoIngests {
    static TWO: std::sync::OnceLock<TwoIngests> = std::sync::OnceLock::new();
    TWO.get_or_init(|| {
        let dir = crate::common::shared_folder("two-ingests");
        let (a, b) = (dir.join("logs-a"), dir.join("logs-b"));
        for (logs, episodes, seed) in [(&a, "6", "1"), (&b, "5", "2")] {
            dpdata_ok(&[
                "sample-data",
                "--out",
                s(logs),
                "--episodes",
                episodes,
                "--seed",
                seed,
            ]);
        }
        let (da, db) = (dir.join("a"), dir.join("b"));
        ingest_sample(&[&a], &da);
        ingest_sample(&[&b], &db);
        TwoIngests { a, b, da, db }
    })
}

#[test]
fn ingested_datasets_merge_in_order_as_one_ingest_of_all_their_inputs() {
    let TwoIngests { a, b, da, db } = two_ingests();
    let dir = tempfile::tempdir().expect("tempdir");
    let whole = dir.path().join("whole");
    ingest_sample(&[a.as_path(), b.as_path()], &whole);
    let merged = dir.path().join("merged");
    let report = json(&dpdata_ok(&[
        "merge",
        s(da),
        s(db),
        "--out",
        s(&merged),
        "--json",
    ]));
    assert_eq!(report["episodes"], 11);
    assert_eq!(report["inputs"].as_array().map(Vec::len), Some(11));
    assert!(tree_bytes(&merged) == tree_bytes(&whole));
}

/// What cannot merge names both datasets and the difference: a shard beside a whole dataset,
/// shards that are not all there, another chunk spec, an augmented dataset.
#[test]
fn datasets_that_cannot_merge_are_named_with_the_difference() {
    let TwoIngests { a, b, da, .. } = two_ingests();
    let (a, b, da) = (a.as_path(), b.as_path(), da.as_path());
    let dir = tempfile::tempdir().expect("tempdir");
    let config = root().join("presets/sample.toml");
    // A log goes to the shard its path hashes to, and the temporary folder's name is random: take the first shard of two with
    // episodes (of six logs, one has some).
    let shard = dir.path().join("shard");
    let taken = (0..2)
        .find(|index| {
            let _ = std::fs::remove_dir_all(&shard);
            let spec = format!("{index}/2");
            let mut args = vec!["ingest", s(a), "--config", s(&config)];
            args.extend(["--out", s(&shard), "--shard", &spec, "--json"]);
            json(&dpdata_ok(&args))["episodes"].as_u64() > Some(0)
        })
        .expect("a shard of two with episodes");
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
        &["merge", s(da), s(&shard), "--out", to],
        &[s(da), s(&shard), "shard"],
    );
    refused(
        &["merge", s(&shard), "--out", to],
        &[&format!("the shards given are [{taken}] of 2")],
    );
    let other = dir.path().join("other-config");
    let toml = dir.path().join("other.toml");
    let text = std::fs::read_to_string(&config).expect("config");
    std::fs::write(
        &toml,
        text.replace("pred_horizon = 16", "pred_horizon = 12"),
    )
    .expect("write");
    dpdata_ok(&["ingest", s(b), "--config", s(&toml), "--out", s(&other)]);
    refused(
        &["merge", s(da), s(&other), "--out", to],
        &[s(da), s(&other), "chunk spec"],
    );
    let augmented = dir.path().join("augmented");
    dpdata_ok(&[
        "augment",
        s(da),
        "--config",
        s(&root().join("presets/sample-mirror.toml")),
        "--out",
        s(&augmented),
    ]);
    refused(
        &["merge", s(da), s(&augmented), "--out", to],
        &[s(&augmented), "augment the merge"],
    );
    assert!(!dir.path().join("refused").exists());
}

#[test]
fn a_local_ray_run_of_8_shards_equals_the_single_ingest_and_survives_a_killed_task() {
    let Some(python) = python("a_local_ray_run_of_8_shards", &["ray"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let config = root().join("presets/sample.toml");
    dpdata_ok(&["sample-data", "--out", s(&dir.path().join("logs"))]);
    // Relative input paths, as a cluster's shared folder would give them: a log's shard is a hash of
    // its path as given.
    let whole = Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .current_dir(dir.path())
        .args(["ingest", "logs", "--config", s(&config), "--out", "whole"])
        .output()
        .expect("ingest");
    assert!(
        whole.status.success(),
        "{}",
        String::from_utf8_lossy(&whole.stderr)
    );
    let out = Command::new(&python)
        .current_dir(dir.path())
        .arg(root().join("tests/python/check_ray.py"))
        .args([
            env!("CARGO_BIN_EXE_dpdata"),
            s(&config),
            "8",
            "3",
            "work",
            "merged",
            "logs",
        ])
        .output()
        .expect("run check_ray.py");
    assert!(
        out.status.success(),
        "check_ray.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Ray's raylet prints its notes (the retry) on stdout too: the report is the last line.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report = json(stdout.lines().last().unwrap_or_default());
    assert_eq!(report["killed"]["shard"], 3);
    assert_eq!(
        report["killed"]["mid_shard"], true,
        "the hook killed the ingest while it wrote"
    );
    let first = &report["first"];
    assert_eq!(first["episodes"], 40);
    assert_eq!(first["skipped"], 0);
    assert_eq!(
        first["shards"][3]["status"], "ingested",
        "the killed task was retried"
    );
    assert_eq!(
        report["rerun"]["skipped"], 8,
        "a rerun skips every complete shard"
    );
    assert!(
        tree_bytes(&dir.path().join("merged")) == tree_bytes(&dir.path().join("whole")),
        "the Ray run's merge differs from the single ingest"
    );
    assert_no_staging_folders(&dir.path().join("work/shards"));
}

/// Runs `program args` in `dir` with `envs`, insisting on success.
fn run_in(dir: &Path, program: &Path, args: &[&str], envs: &[(&str, String)]) {
    let out = Command::new(program)
        .current_dir(dir)
        .args(args)
        .envs(envs.iter().map(|(k, v)| (*k, v.as_str())))
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{} {args:?} failed:\n{}",
        program.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_slurm_and_kubernetes_templates_shard_and_merge_to_the_single_ingest() {
    let Some(python) = python("the_slurm_and_kubernetes_templates", &["yaml"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path();
    dpdata_ok(&["sample-data", "--out", s(&data.join("logs"))]);
    std::fs::copy(root().join("presets/sample.toml"), data.join("dpdata.toml")).expect("config");
    let dpdata = PathBuf::from(env!("CARGO_BIN_EXE_dpdata"));
    run_in(
        data,
        &dpdata,
        &[
            "ingest",
            "logs",
            "--config",
            "dpdata.toml",
            "--out",
            "whole",
        ],
        &[],
    );
    let whole = tree_bytes(&data.join("whole"));

    // The Slurm array script, as each of 4 tasks of `--array=1-4` runs it, then submit.sh's merge.
    let sbatch = root().join("contrib/slurm/dpdata-shards.sbatch");
    for task in 1..=4 {
        let env = [
            ("SLURM_ARRAY_TASK_ID", task.to_string()),
            ("SLURM_ARRAY_TASK_MIN", "1".into()),
            ("SLURM_ARRAY_TASK_COUNT", "4".into()),
        ];
        run_in(
            data,
            Path::new("bash"),
            &[s(&sbatch), s(&dpdata), "dpdata.toml", "slurm", "logs"],
            &env,
        );
    }
    let submit =
        std::fs::read_to_string(root().join("contrib/slurm/submit.sh")).expect("submit.sh");
    assert!(
        submit.contains("merge \\\"$work\\\"/shards/* --out \\\"$out\\\""),
        "submit.sh merges the shards"
    );
    run_in(
        data,
        Path::new("sh"),
        &[
            "-c",
            &format!("{} merge slurm/shards/* --out slurm-merged", s(&dpdata)),
        ],
        &[],
    );
    assert!(
        tree_bytes(&data.join("slurm-merged")) == whole,
        "Slurm shards"
    );

    // The indexed Job's pods, with this folder for /data and the binary for `dpdata`.
    let lines = run_python(
        &python,
        "k8s_job_args.py",
        &[s(&root().join("contrib/kubernetes/dpdata-shards.yaml"))],
    );
    let commands: Vec<Vec<String>> = lines
        .lines()
        .map(|l| serde_json::from_str(l).expect("args"))
        .collect();
    assert_eq!(commands.len(), 8 + 1, "8 completions and the merge");
    let local = |arg: &str| arg.replace("/data/", &format!("{}/", s(data)));
    for (index, command) in commands[..8].iter().enumerate() {
        assert_eq!(command[0], "dpdata");
        let args: Vec<String> = command[1..].iter().map(|a| local(a)).collect();
        let pod = [("JOB_COMPLETION_INDEX", index.to_string())];
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_in(data, &dpdata, &args, &pod);
    }
    let merge = local(commands[8].last().expect("script")).replacen("dpdata", s(&dpdata), 1);
    run_in(data, Path::new("sh"), &["-c", &merge], &[]);
    // The Job's inputs are absolute paths: its dataset equals one ingest of the same paths.
    run_in(
        data,
        &dpdata,
        &[
            "ingest",
            &local("/data/logs"),
            "--config",
            &local("/data/dpdata.toml"),
            "--out",
            "whole-abs",
        ],
        &[],
    );
    assert!(
        tree_bytes(&data.join("dataset")) == tree_bytes(&data.join("whole-abs")),
        "Kubernetes shards"
    );
}
