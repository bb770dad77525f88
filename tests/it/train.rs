//! The trainer end to end: `dpdata train` on the sample task's logs (both objectives), sampling at
//! the start state, closed-loop rollouts in the task's simulator, the policy server, Push-T chunks,
//! determinism and resume.

use std::path::Path;
use std::process::Command;

use dpdata_schemas::chunk::table::read_chunk_rows;

use crate::common::{
    dpdata, dpdata_ok, fixtures, ingest_json, json, root, s, sample_dataset, serve_replies,
};

fn train(dataset: &Path, run: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["train", s(dataset), "--out", s(run), "--json"];
    args.extend_from_slice(extra);
    json(&dpdata_ok(&args))
}

/// The sample task's `small` training: 2,000 steps of 64 at lr 1e-3 after 100 warmup steps.
/// (`--log-every` last, so a test can take the first ten and log at its own rate.)
pub const SMALL_2000: [&str; 12] = [
    "--preset",
    "small",
    "--steps",
    "2000",
    "--batch-size",
    "64",
    "--lr",
    "1e-3",
    "--warmup",
    "100",
    "--log-every",
    "500",
];

/// Runs dpdata on one thread (tests run side by side on 2 cores; candle's spinning thread pool
/// makes two 2-thread trainings much slower than two 1-thread ones) and parses its JSON output.
pub fn single_threaded(args: &[&str]) -> serde_json::Value {
    let output = Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("run dpdata");
    assert!(
        output.status.success(),
        "dpdata {args:?} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    json(&String::from_utf8_lossy(&output.stdout))
}

/// Trains a `small` policy on a sample-task dataset for `steps` steps, then checks its samples at the
/// first observation of episode 0 (both modes) and 50 closed-loop rollouts (at least 90% reach the
/// goal); the left and right counts of 256 samples at the task's start state (0.5, 0.12).
pub fn sample_task_policy(objective: &str, steps: &str, dataset: &Path, dir: &Path) -> (u64, u64) {
    let run = dir.join(format!("run-{objective}"));
    // SMALL_2000 with `steps` for its 2,000.
    let flags = SMALL_2000.map(|flag| if flag == "2000" { steps } else { flag });
    let trained = single_threaded(
        &[
            &[
                "train",
                s(dataset),
                "--out",
                s(&run),
                "--json",
                "--objective",
                objective,
            ][..],
            &flags,
        ]
        .concat(),
    );
    let history = trained["history"].as_array().expect("history");
    let first = history[0]["loss"].as_f64().expect("loss");
    let last = trained["loss"].as_f64().expect("loss");
    println!(
        "{objective}: {} params, {steps} steps in {:.0} s, loss {first:.4} -> {last:.4}, val loss {:?}",
        trained["params"],
        trained["seconds"].as_f64().unwrap_or(0.0),
        trained["val_loss"]
    );
    assert!(last < first, "loss did not fall: {first} -> {last}");
    let sampled = json(&dpdata_ok(&[
        "sample",
        s(&run),
        "--dataset",
        s(dataset),
        "--episode",
        "0",
        "--frame",
        "0",
        "--n",
        "64",
        "--sample-task",
        "--json",
    ]));
    let (left, right) = sides(&sampled);
    let shares = &sampled["modes"]["shares"];
    println!("{objective}: 64 samples at the start state: {left} left, {right} right; k-means modes {shares}");
    assert!(
        left > 6 && right > 6,
        "{objective}: {left} left, {right} right"
    );
    // The k-means modes agree with the task's own left/right reading.
    assert_eq!(sampled["modes"]["count"], 2, "{sampled}");
    let major = shares[0].as_f64().expect("share");
    assert!(
        (major - left.max(right) as f64 / 64.0).abs() < 0.05,
        "{shares} vs {left}/{right}"
    );
    crate::viz::check_modes_recording(&run, dataset, dir, &sampled);
    // At the task's own start state (x = 0.5, on the mirror line), not one demo's jittered start.
    let at_start = json(&dpdata_ok(&[
        "sample",
        s(&run),
        "--obs",
        "[[0.5, 0.12]]",
        "--n",
        "256",
        "--sample-task",
        "--json",
    ]));
    let (start_left, start_right) = sides(&at_start);
    println!("{objective}: 256 samples at the task's start (0.5, 0.12): {start_left} left, {start_right} right");
    let evaluation = single_threaded(&["eval", s(&run), "--episodes", "50", "--json"]);
    let rate = evaluation["evaluation"]["success_rate"]
        .as_f64()
        .expect("rate");
    println!(
        "{objective}: 50 rollouts: success {:.0}%, {} left, {} right",
        rate * 100.0,
        evaluation["evaluation"]["left"],
        evaluation["evaluation"]["right"]
    );
    assert!(rate >= 0.9, "{objective}: success rate {rate}");
    (start_left, start_right)
}

#[test]
fn ddpm_policy_on_the_sample_task_is_bimodal_and_reaches_the_goal_and_its_mirror_is_even() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let (left, right) = sample_task_policy("ddpm", "2000", &dataset, dir.path());
    // The same training on the mirrored set (the 40 demos plus their 40 validated mirrors, 50/50).
    let mirrored = dir.path().join("mirrored");
    let preset = root().join("presets/sample-mirror.toml");
    dpdata_ok(&[
        "augment",
        s(&dataset),
        "--out",
        s(&mirrored),
        "--config",
        s(&preset),
        "--validate",
        "sample-task",
    ]);
    let other = dir.path().join("mirror-run");
    std::fs::create_dir_all(&other).expect("dir");
    let (mirror_left, mirror_right) = sample_task_policy("ddpm", "2000", &mirrored, &other);
    let share = |a: u64, b: u64| 100.0 * a as f64 / (a + b) as f64;
    println!(
        "samples at the task's start state, left/right: plain run {left}/{right} ({:.0}% left), mirrored run {mirror_left}/{mirror_right} ({:.0}% left)",
        share(left, right),
        share(mirror_left, mirror_right)
    );
    let mirror_share = share(mirror_left, mirror_right);
    assert!(
        (35.0..=65.0).contains(&mirror_share),
        "mirrored run: {mirror_share}% left"
    );
}

#[test]
fn cidm_policy_on_the_sample_task_is_bimodal_and_reaches_the_goal() {
    // CIDM's L1 fit of the clipped field converges more slowly: after 2,000 steps its rollouts
    // reached the goal in 88% of the 50 episodes, after 3,000 in 94%.
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    sample_task_policy("cidm", "3000", &dataset, dir.path());
}

#[test]
fn same_seed_same_weights_and_resume_continues_the_same_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let common = ["--preset", "tiny", "--batch-size", "32", "--log-every", "5"];
    let run = |name: &str, extra: &[&str]| {
        let path = dir.path().join(name);
        let mut args: Vec<&str> = common.to_vec();
        args.extend(["--steps", "20"]);
        args.extend_from_slice(extra);
        train(&dataset, &path, &args);
        path
    };
    let a = run("a", &[]);
    let b = run("b", &[]);
    // c is interrupted after step 10 (with its checkpoint), then resumed to step 20.
    let c = run("c", &["--stop-at", "10"]);
    let stopped = json(&std::fs::read_to_string(c.join("run.json")).expect("run.json"));
    assert_eq!(stopped["step"], 10);
    run("c", &["--resume"]);
    for file in [
        "model.safetensors",
        "ema.safetensors",
        "optimizer.safetensors",
    ] {
        let bytes = |p: &Path| std::fs::read(p.join(file)).expect("read");
        assert_eq!(bytes(&a), bytes(&b), "{file} differs between two runs");
        assert_eq!(bytes(&a), bytes(&c), "{file} differs after resume");
    }
    let other = dir.path().join("other");
    train(
        &dataset,
        &other,
        &[
            "--preset",
            "tiny",
            "--batch-size",
            "32",
            "--steps",
            "20",
            "--seed",
            "7",
        ],
    );
    assert_ne!(
        std::fs::read(a.join("model.safetensors")).expect("a"),
        std::fs::read(other.join("model.safetensors")).expect("other")
    );
    // Asking a finished run for no more steps is an error that says what to do; so is a resume with
    // another batch size (the run's weights depend on it).
    let mut again = vec![
        "train",
        s(&dataset),
        "--out",
        s(&a),
        "--steps",
        "20",
        "--resume",
    ];
    again.extend(common);
    let finished = dpdata(&again);
    assert!(!finished.status.success());
    assert!(String::from_utf8_lossy(&finished.stderr).contains("larger --steps"));
    let other_batch = dpdata(&again[..again.len() - 4]);
    assert!(!other_batch.status.success());
    let stderr = String::from_utf8_lossy(&other_batch.stderr);
    assert!(
        stderr.contains("--batch-size 256 differs from the run's 32"),
        "{stderr}"
    );
}

#[test]
fn a_time_budget_plans_its_steps_and_the_planned_steps_reproduce_the_weights() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let common = ["--preset", "tiny", "--batch-size", "32", "--warmup", "20"];
    let budgeted = dir.path().join("budgeted");
    let mut args = vec!["train", s(&dataset), "--out", s(&budgeted), "--json"];
    args.extend(common);
    args.extend(["--minutes", "0.05"]);
    let report = single_threaded(&args);
    let budget = &report["budget"];
    assert_eq!(budget["minutes"], 0.05);
    // The warmup's 20 steps run (fewer only if they took a tenth of the budget), the pace is timed
    // after the first 4 of them, and the plan fills 97 % of what they left of the 3 seconds.
    let field = |name: &str| {
        budget[name]
            .as_f64()
            .unwrap_or_else(|| panic!("{name}: {budget}"))
    };
    let (calibration, seconds) = (field("calibration_steps"), field("calibration_seconds"));
    assert!(calibration == 20.0 || seconds >= 0.3, "{budget}");
    if calibration == 20.0 {
        assert_eq!(budget["timed_from"], 4, "{budget}");
    }
    let planned = budget["planned_steps"].as_u64().expect("planned_steps");
    let per_step = field("seconds_per_step");
    assert!(per_step > 0.0 && per_step <= seconds, "{budget}");
    let expected = calibration as u64 + ((3.0 - seconds) * 0.97 / per_step).floor() as u64;
    assert!(planned.abs_diff(expected) <= 1, "{planned} vs {expected}");
    assert!(planned > 20, "{budget}");
    let reached = budget["stopped_at"].as_u64().unwrap_or(planned);
    assert_eq!(report["total_steps"].as_u64(), Some(reached));
    let run = json(&std::fs::read_to_string(budgeted.join("run.json")).expect("run.json"));
    assert_eq!(run["settings"]["steps"].as_u64(), Some(planned));
    // `--steps planned` (and `--stop-at` if the time ran out first) is the same run, byte for byte.
    let again = dir.path().join("again");
    let planned = planned.to_string();
    let reached = reached.to_string();
    let mut args = vec!["train", s(&dataset), "--out", s(&again), "--json"];
    args.extend(common);
    args.extend(["--steps", &planned, "--stop-at", &reached]);
    single_threaded(&args);
    for file in ["model.safetensors", "ema.safetensors"] {
        let bytes = |p: &Path| std::fs::read(p.join(file)).expect("read");
        assert_eq!(bytes(&budgeted), bytes(&again), "{file} differs");
    }
    let resumed = dpdata(&[
        "train",
        s(&dataset),
        "--out",
        s(&again),
        "--minutes",
        "1",
        "--resume",
    ]);
    assert!(!resumed.status.success());
    assert!(
        String::from_utf8_lossy(&resumed.stderr).contains("plans a fresh run"),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
}

#[test]
fn a_train_config_sets_the_shape_and_sampling_and_flags_win_over_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let config = dir.path().join("train.toml");
    std::fs::write(
        &config,
        "preset = \"tiny\"\ndown_dims = [16, 32]\nstep_embed_dim = 8\nkernel_size = 3\n\
         steps = 6\nbatch_size = 16\nlr = 3e-4\n\n[sampling]\nsteps = 4\naction_horizon = 5\n",
    )
    .expect("write config");
    let run = dir.path().join("run");
    let report = train(&dataset, &run, &["--config", s(&config), "--lr", "5e-4"]);
    assert_eq!(report["total_steps"], 6);
    let file = json(&std::fs::read_to_string(run.join("run.json")).expect("run.json"));
    assert_eq!(file["model"]["down_dims"], serde_json::json!([16, 32]));
    assert_eq!(file["model"]["step_embed_dim"], 8);
    assert_eq!(file["model"]["kernel_size"], 3);
    assert_eq!(
        file["settings"]["shape"],
        serde_json::json!({"down_dims": [16, 32], "step_embed_dim": 8, "kernel_size": 3})
    );
    assert_eq!(file["settings"]["optimizer"]["lr"], 5e-4);
    assert_eq!(file["settings"]["batch_size"], 16);
    assert_eq!(
        file["sampling"],
        serde_json::json!({"steps": 4, "action_horizon": 5})
    );
    // The run samples with its own defaults: 5 actions per decision, from chunk step To - 1 = 1.
    let sampled = json(&dpdata_ok(&[
        "sample",
        s(&run),
        "--dataset",
        s(&dataset),
        "--episode",
        "0",
        "--frame",
        "3",
        "--n",
        "2",
        "--json",
    ]));
    assert_eq!(sampled["executed"], serde_json::json!([1, 6]));
    assert_eq!(sampled["inference"], "Ddim(4)");
    // A resume with another shape is refused, naming it.
    let other = dpdata(&[
        "train",
        s(&dataset),
        "--out",
        s(&run),
        "--config",
        s(&config),
        "--steps",
        "8",
        "--resume",
        "--kernel-size",
        "5",
    ]);
    assert!(!other.status.success());
    assert!(
        String::from_utf8_lossy(&other.stderr)
            .contains("needs the same dataset chunks, tasks, network (preset and shape"),
        "{}",
        String::from_utf8_lossy(&other.stderr)
    );
}

/// An even kernel and a key a train config does not have are refused, naming them.
#[test]
fn an_even_kernel_and_an_unknown_train_key_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let even = dpdata(&[
        "train",
        s(&dataset),
        "--out",
        s(&dir.path().join("even")),
        "--kernel-size",
        "4",
    ]);
    assert!(String::from_utf8_lossy(&even.stderr).contains("kernel_size 4 must be odd"));
    let config = dir.path().join("train.toml");
    std::fs::write(&config, "preset = \"tiny\"\nlearning_rate = 1e-3\n").expect("write config");
    let unknown = dpdata(&[
        "train",
        s(&dataset),
        "--out",
        s(&dir.path().join("bad")),
        "--config",
        s(&config),
    ]);
    let stderr = String::from_utf8_lossy(&unknown.stderr);
    assert!(
        stderr.contains("train.toml: not a train config") && stderr.contains("learning_rate"),
        "{stderr}"
    );
}

/// The Push-T recipe (`presets/pusht-train.toml`) is a train config too (its 30 minutes replaced
/// by 2 steps).
#[test]
fn the_pusht_recipe_is_a_train_config() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let recipe = dir.path().join("recipe");
    let report = train(
        &dataset,
        &recipe,
        &[
            "--config",
            s(&root().join("presets/pusht-train.toml")),
            "--steps",
            "2",
        ],
    );
    assert_eq!(report["total_steps"], 2);
    let file = json(&std::fs::read_to_string(recipe.join("run.json")).expect("run.json"));
    assert_eq!(file["settings"]["optimizer"]["lr"], 1e-3);
    assert_eq!(
        file["sampling"],
        serde_json::json!({"ddpm": true, "action_horizon": 8})
    );
}

#[test]
fn serve_answers_json_lines_and_survives_bad_requests() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let run = dir.path().join("run");
    train(
        &dataset,
        &run,
        &["--preset", "tiny", "--steps", "5", "--batch-size", "16"],
    );
    let requests = concat!(
        "{\"id\": 1, \"obs\": [[0.5, 0.12], [0.5, 0.13]]}\n",
        "not json\n",
        "{\"id\": 3, \"obs\": [[0.5]]}\n",
        "{\"id\": 4, \"observation\": [{\"observation.state\": [0.5, 0.12]}]}\n",
    );
    // A line over the 16 MiB bound is answered with an error, never held whole.
    let oversized = format!("[{}]\n", "0,".repeat(9 << 20));
    let replies = serve_replies(
        &[s(&run)],
        &[
            requests.as_bytes(),
            oversized.as_bytes(),
            requests.as_bytes(),
        ],
    );
    assert_eq!(replies.len(), 9);
    assert!(
        replies[4]["error"]
            .as_str()
            .expect("error")
            .contains("request line over 16777216 bytes"),
        "{}",
        replies[4]
    );
    assert_eq!(replies[5]["id"], 1);
    assert_eq!(replies[5]["actions"].as_array().map(Vec::len), Some(8));
    assert_eq!(replies[8]["id"], 4);
    for reply in [&replies[0], &replies[3]] {
        let actions = reply["actions"].as_array().expect("actions");
        assert_eq!(actions.len(), 8, "Ta actions: {reply}");
        assert!(actions
            .iter()
            .all(|a| a.as_array().map(Vec::len) == Some(2)));
    }
    assert_eq!(replies[0]["id"], 1);
    assert!(replies[1]["error"]
        .as_str()
        .expect("error")
        .contains("not JSON"));
    assert!(
        replies[2]["error"]
            .as_str()
            .expect("error")
            .contains("has 1 values"),
        "{}",
        replies[2]
    );
    assert_eq!(replies[3]["id"], 4);
}

#[test]
fn train_and_sample_errors_name_the_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dpdata(&["train", s(dir.path()), "--out", s(&dir.path().join("run"))]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no dpdata/chunks.json"));
    let dataset = sample_dataset(dir.path());
    let run = dir.path().join("run");
    train(
        &dataset,
        &run,
        &["--preset", "tiny", "--steps", "2", "--batch-size", "8"],
    );
    let frame = dpdata(&[
        "sample",
        s(&run),
        "--dataset",
        s(&dataset),
        "--episode",
        "0",
        "--frame",
        "100000",
    ]);
    assert!(!frame.status.success());
    assert!(String::from_utf8_lossy(&frame.stderr).contains("episode 0 has chunk rows for frames"));
    let episode = dpdata(&[
        "sample",
        s(&run),
        "--dataset",
        s(&dataset),
        "--episode",
        "999",
    ]);
    assert!(String::from_utf8_lossy(&episode.stderr).contains("no episode 999"));
    let not_run = dpdata(&["sample", s(&dataset), "--dataset", s(&dataset)]);
    assert!(String::from_utf8_lossy(&not_run.stderr).contains("run.json"));
    // A run.json edited into a network that cannot exist is an error naming it, not a panic.
    let path = run.join("run.json");
    let mut file = json(&std::fs::read_to_string(&path).expect("run.json"));
    file["model"]["down_dims"] = serde_json::json!([]);
    std::fs::write(&path, file.to_string()).expect("edited run.json");
    let edited = dpdata(&["sample", s(&run), "--dataset", s(&dataset)]);
    let stderr = String::from_utf8_lossy(&edited.stderr);
    assert_eq!(edited.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("run.json") && stderr.contains("down_dims"),
        "{stderr}"
    );
}

#[test]
fn pusht_losses_fall_and_samples_stay_in_the_workspace() {
    let Some(fixtures) = fixtures("pusht_losses_fall_and_samples_stay_in_the_workspace") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = dir.path().join("pusht");
    // diffusion_policy's Push-T low-dim setup: absolute actions, min-max normalized. (With the
    // preset's relative actions, 300-600 steps still leave ~2 % of sampled values outside 0..512:
    // state + offset is only bounded once the model has converged.)
    let preset = std::fs::read_to_string(root().join("presets/pusht.toml")).expect("preset");
    assert!(preset.contains("action = \"relative\""));
    let config = dir.path().join("pusht-absolute.toml");
    std::fs::write(
        &config,
        preset.replace("action = \"relative\"", "action = \"absolute\""),
    )
    .expect("config");
    ingest_json(
        &fixtures.join("pusht/pusht_cchi_v7_replay.zarr"),
        Some(&config),
        &dataset,
    );
    let run = dir.path().join("run");
    let trained = train(
        &dataset,
        &run,
        &[
            &SMALL_2000[..10],
            &["--log-every", "250", "--val-ratio", "0.05"],
        ]
        .concat(),
    );
    let history = trained["history"].as_array().expect("history");
    let loss = |i: usize, key: &str| history[i][key].as_f64().expect("loss");
    let last = history.len() - 1;
    println!(
        "Push-T: loss {:.4} -> {:.4}, val loss {:.4} -> {:.4}",
        loss(0, "loss"),
        loss(last, "loss"),
        loss(0, "val_loss"),
        loss(last, "val_loss")
    );
    assert!(loss(last, "loss") < 0.7 * loss(0, "loss"));
    assert!(loss(last, "val_loss") < loss(0, "val_loss"));
    let rows = read_chunk_rows(&dataset.join("dpdata/chunks/file-000.parquet")).expect("rows");
    let frame = rows.frame_index[rows
        .episode_index
        .iter()
        .position(|e| *e == 3)
        .expect("episode 3")];
    let sampled = json(&dpdata_ok(&[
        "sample",
        s(&run),
        "--dataset",
        s(&dataset),
        "--episode",
        "3",
        "--frame",
        &frame.to_string(),
        "--n",
        "16",
        "--json",
    ]));
    let samples = sampled["samples"].as_array().expect("samples");
    assert_eq!(samples.len(), 16);
    for chunk in samples {
        for action in chunk.as_array().expect("chunk") {
            for v in action.as_array().expect("action") {
                let v = v.as_f64().expect("value");
                assert!(
                    (0.0..=512.0).contains(&v),
                    "action value {v} outside the 512 px workspace"
                );
            }
        }
    }
    pusht_eval_matches_gym_pusht(&fixtures, &dataset, &run);
}

/// `dpdata eval --env pusht`: its harness replays the demos as gym-pusht does driven directly, and
/// the trained run scores above random targets.
fn pusht_eval_matches_gym_pusht(fixtures: &Path, dataset: &Path, run: &Path) {
    let Some(python) = crate::common::python("pusht_eval_matches_gym_pusht", &["gym_pusht"]) else {
        return;
    };
    let zarr = fixtures.join("pusht/pusht_cchi_v7_replay.zarr");
    let ours = json(&dpdata_ok(&[
        "eval",
        "--env",
        "pusht",
        "--replay",
        s(dataset),
        "--episodes",
        "10",
        "--json",
    ]));
    let direct = json(&crate::common::run_python(
        &python,
        "pusht_direct.py",
        &["replay", s(&zarr), "10"],
    ));
    let ours_coverage: Vec<f64> = ours["evaluation"]["rollouts"]
        .as_array()
        .expect("rollouts")
        .iter()
        .map(|r| r["max_coverage"].as_f64().expect("coverage"))
        .collect();
    let direct_coverage: Vec<f64> =
        serde_json::from_value(direct["max_coverage"].clone()).expect("coverages");
    println!("Push-T demo replay, max coverage of episodes 0-9: dpdata eval {ours_coverage:.3?}, gym-pusht directly {direct_coverage:.3?}");
    for (a, b) in ours_coverage.iter().zip(&direct_coverage) {
        assert!((a - b).abs() < 0.01, "{a} vs {b}");
    }
    let evaluation = single_threaded(&[
        "eval",
        s(run),
        "--env",
        "pusht",
        "--episodes",
        "20",
        "--seed",
        "100000",
        "--json",
    ]);
    let score = evaluation["evaluation"]["mean_max_reward"]
        .as_f64()
        .expect("score");
    let floor = json(&crate::common::run_python(
        &python,
        "pusht_direct.py",
        &["random", "20", "100000"],
    ));
    let floor = floor["mean_max_reward"].as_f64().expect("floor");
    println!("Push-T, 20 rollouts from seeds 100000..: trained run mean max reward {score:.3} (success {}), random targets {floor:.3}", evaluation["evaluation"]["success_rate"]);
    assert!(
        score > 2.0 * floor && score > floor + 0.05,
        "{score} vs the random floor {floor}"
    );
}

/// The chunks going left and right in a `sample --sample-task --json` report.
fn sides(sampled: &serde_json::Value) -> (u64, u64) {
    let count = |side: &str| {
        sampled["sample_task"][side]
            .as_u64()
            .expect("a side's count")
    };
    (count("left"), count("right"))
}
