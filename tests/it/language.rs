//! Language-conditioned runs end to end: `dpdata train --text-encoder` on a LeRobot dataset with two
//! instructions (tests/python/make_inputs.py), what `run.json` records, determinism and resume,
//! `sample --task` and `serve`'s `"task"`, and the refusals.

use std::path::{Path, PathBuf};
use std::process::Command;

use dpdata_text::EncoderKind;

use crate::common::{
    dpdata, dpdata_ok, ingest_json, json, make_input, python, s, serve_replies,
    state_and_action_config,
};

const PICK: &str = "pick the cube";
const PLACE: &str = "place the cube";

/// The tiny network, 12 steps of 16 rows, nothing held out.
const SHORT: [&str; 10] = [
    "--preset",
    "tiny",
    "--steps",
    "12",
    "--batch-size",
    "16",
    "--val-ratio",
    "0",
    "--warmup",
    "2",
];

/// The LeRobot v3.0 test input (3 episodes: pick, place, pick) ingested with its state and action.
fn two_task_dataset(test: &str, dir: &Path) -> Option<std::path::PathBuf> {
    let python = python(test, &["pyarrow"])?;
    let input = make_input(&python, "lerobot-v30", dir);
    let out = dir.join("dataset");
    ingest_json(&input, Some(&state_and_action_config(dir)), &out);
    Some(out)
}

fn train(dataset: &Path, run: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["train", s(dataset), "--out", s(run), "--json"];
    args.extend_from_slice(&SHORT);
    args.extend_from_slice(extra);
    json(&dpdata_ok(&args))
}

fn run_file(run: &Path) -> serde_json::Value {
    json(&std::fs::read_to_string(run.join("run.json")).expect("run.json"))
}

/// `dpdata sample RUN --obs ... --task TASK --json`'s first chunk, or its stderr on failure.
fn sample(run: &Path, task: Option<&str>) -> Result<Vec<serde_json::Value>, String> {
    let mut args = vec![
        "sample",
        s(run),
        "--obs",
        "[[1.0, -2.0, 3.0]]",
        "--n",
        "4",
        "--json",
    ];
    if let Some(task) = task {
        args.extend(["--task", task]);
    }
    let output = dpdata(&args);
    if !output.status.success() {
        return Err(String::from_utf8_lossy(&output.stderr).into_owned());
    }
    let report = json(&String::from_utf8_lossy(&output.stdout));
    Ok(report["samples"].as_array().expect("samples").clone())
}

/// The WordLlama run several tests share, made once per test process: the two-task dataset
/// ([`two_task_dataset`]) and a `tiny` run on it with `--fusion-width 32` ([`WORDLLAMA`]).
struct WordLlamaRun {
    dataset: PathBuf,
    run: PathBuf,
    /// What `train --json` printed.
    trained: serde_json::Value,
}

/// The flags of the shared WordLlama run.
const WORDLLAMA: [&str; 4] = ["--text-encoder", "wordllama", "--fusion-width", "32"];

/// The shared [`WordLlamaRun`]; `None` (and `test` skipped) without WordLlama or pyarrow.
fn wordllama_run(test: &str) -> Option<&'static WordLlamaRun> {
    crate::text::encoder(test, EncoderKind::WordLlama)?;
    python(test, &["pyarrow"])?;
    static RUN: std::sync::OnceLock<WordLlamaRun> = std::sync::OnceLock::new();
    Some(RUN.get_or_init(|| {
        let dir = crate::common::shared_folder("wordllama-run");
        let dataset = two_task_dataset(test, &dir).expect("pyarrow is there");
        let run = dir.join("run");
        let trained = train(&dataset, &run, &WORDLLAMA);
        WordLlamaRun {
            dataset,
            run,
            trained,
        }
    }))
}

/// A run with instructions records its encoder (id, width, sha256), its fusion and its tasks.
#[test]
fn a_run_with_instructions_records_its_encoder_and_fusion() {
    let test = "a_run_with_instructions_records_its_encoder_and_fusion";
    let Some(WordLlamaRun { run, trained, .. }) = wordllama_run(test) else {
        return;
    };
    assert_eq!(trained["total_steps"], 12);
    let file = run_file(run);
    let text = &file["settings"]["text"];
    assert_eq!(text["encoder"], "wordllama-l2-256");
    assert_eq!(text["dim"], 256);
    assert_eq!(text["sha256"], EncoderKind::WordLlama.sha256());
    assert_eq!(
        file["settings"]["fusion"],
        serde_json::json!({"mode": "pooled", "width": 32, "heads": 4, "layers": 1})
    );
    assert_eq!(file["tasks"], serde_json::json!([PICK, PLACE]));
    assert_eq!(file["model"]["global_cond_dim"], 32);
}

/// A run with instructions is the same run from the same seed, and stopped and resumed; a resume
/// that changes the instruction settings is refused.
#[test]
fn a_run_with_instructions_repeats_and_resumes() {
    let test = "a_run_with_instructions_repeats_and_resumes";
    let Some(WordLlamaRun { dataset, run, .. }) = wordllama_run(test) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let fusion = WORDLLAMA;
    // The same seed, the same weights; a run stopped at step 5 and resumed is the same run.
    let again = dir.path().join("again");
    train(dataset, &again, &fusion);
    let resumed = dir.path().join("resumed");
    let mut stopped = fusion.to_vec();
    stopped.extend(["--stop-at", "5"]);
    train(dataset, &resumed, &stopped);
    let mut resume = fusion.to_vec();
    resume.push("--resume");
    train(dataset, &resumed, &resume);
    let weights = |run: &Path, file: &str| std::fs::read(run.join(file)).expect("weights");
    for file in [
        "model.safetensors",
        "ema.safetensors",
        "optimizer.safetensors",
    ] {
        assert!(
            weights(run, file) == weights(&again, file),
            "{file} differs"
        );
        assert!(
            weights(run, file) == weights(&resumed, file),
            "resumed {file} differs"
        );
    }
    // A resume that changes the instruction settings is refused.
    let mut args = vec!["train", s(dataset), "--out", s(&resumed)];
    args.extend_from_slice(&SHORT);
    args.extend([
        "--text-encoder",
        "wordllama",
        "--fusion-width",
        "64",
        "--resume",
    ]);
    let refused = dpdata(&args);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && stderr.contains("fusion"),
        "{stderr}"
    );
}

/// The instruction reaches the policy: `sample --task`, a paraphrase, a dataset episode's own task
/// by default, and the refusals of no instruction and an empty one.
#[test]
fn a_run_with_instructions_follows_the_task_it_is_given() {
    let test = "a_run_with_instructions_follows_the_task_it_is_given";
    let Some(WordLlamaRun { dataset, run, .. }) = wordllama_run(test) else {
        return;
    };
    // The instruction reaches the policy: one seed, two instructions, two chunks; the same
    // instruction twice, the same chunk.
    let pick = sample(run, Some(PICK)).expect("sample pick");
    let place = sample(run, Some(PLACE)).expect("sample place");
    assert_eq!(pick.len(), 4);
    assert_ne!(pick, place);
    assert_eq!(pick, sample(run, Some(PICK)).expect("sample pick again"));
    // A paraphrase the run never saw is embedded and followed (no table to miss it).
    assert!(sample(run, Some("grab the block")).is_ok());
    // At a dataset's observation, the episode's own task (episode 1: "place the cube") by default.
    let at_dataset = |task: Option<&str>| {
        let mut args = vec![
            "sample",
            s(run),
            "--dataset",
            s(dataset),
            "--episode",
            "1",
            "--n",
            "4",
            "--json",
        ];
        args.extend(task.map(|t| ["--task", t]).into_iter().flatten());
        json(&dpdata_ok(&args))["samples"].clone()
    };
    assert_eq!(at_dataset(None), at_dataset(Some(PLACE)));
    assert_ne!(at_dataset(None), at_dataset(Some(PICK)));
    let none = sample(run, None).expect_err("no instruction");
    assert!(
        none.contains("pass --task") && none.contains(PLACE),
        "{none}"
    );
    let empty = sample(run, Some("  ")).expect_err("an empty instruction");
    assert!(empty.contains("is empty"), "{empty}");
}

/// `serve` follows each request's `"task"`, else `--task`, and answers a bad one with an error.
#[test]
fn serve_follows_each_requests_task() {
    let test = "serve_follows_each_requests_task";
    let Some(WordLlamaRun { run, .. }) = wordllama_run(test) else {
        return;
    };
    // serve: each request's "task", the --task default, and a bad one answered with an error.
    let requests = concat!(
        "{\"id\": 1, \"obs\": [[1.0, -2.0, 3.0]], \"seed\": 7}\n",
        "{\"id\": 2, \"obs\": [[1.0, -2.0, 3.0]], \"seed\": 7, \"task\": \"place the cube\"}\n",
        "{\"id\": 3, \"obs\": [[1.0, -2.0, 3.0]], \"seed\": 7, \"task\": \"pick the cube\"}\n",
        "{\"id\": 4, \"obs\": [[1.0, -2.0, 3.0]], \"task\": 5}\n",
        "{\"id\": 5, \"obs\": [[1.0, -2.0, 3.0]], \"task\": \"\"}\n",
    );
    let replies = serve_replies(&[s(run), "--task", PICK], &[requests.as_bytes()]);
    assert_eq!(replies.len(), 5);
    assert_eq!(replies[0]["actions"], replies[2]["actions"]);
    assert_ne!(replies[0]["actions"], replies[1]["actions"]);
    assert!(replies[3]["error"]
        .as_str()
        .is_some_and(|e| e.contains("not a string")));
    assert!(replies[4]["error"]
        .as_str()
        .is_some_and(|e| e.contains("empty")));
}

#[test]
fn a_table_run_knows_only_its_tasks_and_a_run_without_text_refuses_one() {
    let test = "a_table_run_knows_only_its_tasks_and_a_run_without_text_refuses_one";
    let dir = tempfile::tempdir().expect("tempdir");
    let Some(dataset) = two_task_dataset(test, dir.path()) else {
        return;
    };
    let table = dir.path().join("table");
    train(
        &dataset,
        &table,
        &["--text-encoder", "table", "--fusion", "concat"],
    );
    let file = run_file(&table);
    assert_eq!(
        file["settings"]["text"],
        serde_json::json!({"encoder": "table", "dim": 64})
    );
    assert!(file["settings"].get("fusion").is_none());
    // The state window (To 2 x 3) and the table's row side by side.
    assert_eq!(file["model"]["global_cond_dim"], 2 * 3 + 64);
    assert_ne!(
        sample(&table, Some(PICK)).expect("pick"),
        sample(&table, Some(PLACE)).expect("place")
    );
    let unknown = sample(&table, Some("grab the block")).expect_err("a paraphrase");
    assert!(
        unknown.contains("grab the block") && unknown.contains("table") && unknown.contains(PICK),
        "{unknown}"
    );

    let plain = dir.path().join("plain");
    train(&dataset, &plain, &[]);
    assert!(run_file(&plain)["settings"].get("text").is_none());
    assert!(sample(&plain, None).is_ok());
    let refused = sample(&plain, Some(PICK)).expect_err("a run without text");
    assert!(
        refused.contains("trained without instructions"),
        "{refused}"
    );

    // The fusion without text: the state window as one token, pooled.
    let pooled = dir.path().join("pooled");
    train(
        &dataset,
        &pooled,
        &[
            "--fusion",
            "pooled",
            "--fusion-width",
            "16",
            "--fusion-heads",
            "2",
        ],
    );
    assert_eq!(run_file(&pooled)["model"]["global_cond_dim"], 16);
    assert!(sample(&pooled, None).is_ok());

    let shaped = dpdata(&[
        "train",
        s(&dataset),
        "--out",
        s(&dir.path().join("x")),
        "--fusion-width",
        "16",
    ]);
    let stderr = String::from_utf8_lossy(&shaped.stderr);
    assert!(
        !shaped.status.success() && stderr.contains("`concat`"),
        "{stderr}"
    );
    let unknown = dpdata(&[
        "train",
        s(&dataset),
        "--out",
        s(&dir.path().join("y")),
        "--text-encoder",
        "bert",
    ]);
    let stderr = String::from_utf8_lossy(&unknown.stderr);
    assert!(stderr.contains("unknown text encoder `bert`"), "{stderr}");
    assert!(!dir.path().join("x").exists() && !dir.path().join("y").exists());
}

/// A missing encoder folder is an error naming the sha256 it expects and how to install it, and
/// nothing is written.
#[test]
fn a_missing_encoder_names_its_weights_and_the_install_step() {
    let test = "a_missing_encoder_names_its_weights_and_the_install_step";
    let dir = tempfile::tempdir().expect("tempdir");
    let Some(dataset) = two_task_dataset(test, dir.path()) else {
        return;
    };
    let run = dir.path().join("run");
    let output = Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args([
            "train",
            s(&dataset),
            "--out",
            s(&run),
            "--text-encoder",
            "minilm",
        ])
        .env("DPDATA_TEXT_ENCODER", dir.path().join("nowhere"))
        .output()
        .expect("run dpdata");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains(EncoderKind::MiniLm.sha256()) && stderr.contains("make text-encoders"),
        "{stderr}"
    );
    assert!(!run.exists());
}

/// The language sample task (80 demonstrations, half each side; pairs alternate between which way
/// round and which goal, every one instructed), ingested with the sample task's chunks, as a dpdata
/// dataset under `dir`.
fn language_dataset(dir: &Path) -> std::path::PathBuf {
    let raw = dir.join("raw");
    dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--variant",
        "language",
        "--episodes",
        "80",
        "--left-share",
        "0.5",
        "--seed",
        "1",
        "--out",
        s(&raw),
    ]);
    let config = dir.join("chunks.toml");
    std::fs::write(
        &config,
        "[chunks]\nobs_horizon = 2\npred_horizon = 16\naction_horizon = 8\naction = \"relative\"\n\
         relative_to = \"observation.state\"\nstate_dims = [0, 1]\nnormalize = \"min_max\"\n",
    )
    .expect("config");
    let out = dir.join("language");
    ingest_json(&raw, Some(&config), &out);
    out
}

/// `dpdata eval RUN --variant language --episodes N --seed 1000 [--tasks FILE] --json`.
fn eval_language(run: &Path, episodes: &str, tasks: Option<&Path>) -> serde_json::Value {
    let mut args = vec![
        "eval",
        s(run),
        "--variant",
        "language",
        "--episodes",
        episodes,
        "--seed",
        "1000",
        "--json",
    ];
    if let Some(tasks) = tasks {
        args.extend(["--tasks", s(tasks)]);
    }
    crate::train::single_threaded(&args)
}

/// The language runs several tests share, made once per test process: the language dataset and
/// four `small` runs of one recipe (steps, batch, seed): MiniLM with `pooled` and with `cross`
/// fusion, a `table` run, and the same network without text (`plain`); and a file of 8 held-out
/// paraphrases.
struct LanguageRuns {
    dataset: PathBuf,
    minilm: PathBuf,
    cross: PathBuf,
    table: PathBuf,
    plain: PathBuf,
    held_out: PathBuf,
}

/// The shared [`LanguageRuns`] (the caller has checked that MiniLM is installed).
fn language_runs() -> &'static LanguageRuns {
    static RUNS: std::sync::OnceLock<LanguageRuns> = std::sync::OnceLock::new();
    RUNS.get_or_init(|| {
        let dir = crate::common::shared_folder("language-runs");
        let dataset = language_dataset(&dir);
        let trained = |name: &str, extra: &[&str]| {
            let run = dir.join(name);
            let mut args = vec!["train", s(&dataset), "--out", s(&run), "--json"];
            args.extend_from_slice(&crate::train::SMALL_2000[..10]);
            args.extend(["--log-every", "1000", "--val-ratio", "0"]);
            args.extend_from_slice(extra);
            crate::train::single_threaded(&args);
            run
        };
        let minilm = trained("minilm", &["--text-encoder", "minilm"]);
        let cross = trained("cross", &["--text-encoder", "minilm", "--fusion", "cross"]);
        let table = trained("table", &["--text-encoder", "table"]);
        // The same network without the instruction: the state window its one token, pooled.
        let plain = trained("plain", &["--fusion", "pooled"]);
        let held_out = dir.join("held-out.txt");
        std::fs::write(
            &held_out,
            "keep the obstacle on your right\ntake the path on the left\n\
             keep the obstacle on your left\ntake the path on the right\n\
             the target on the left is where to end\nstop at the left one\n\
             the target on the right is where to end\nstop at the right one\n",
        )
        .expect("held-out");
        LanguageRuns {
            dataset,
            minilm,
            cross,
            table,
            plain,
            held_out,
        }
    })
}

/// The closed loop: a `small` policy trained with MiniLM and `pooled` fusion follows the
/// training instructions (16 phrasings, both kinds, x 13 rollouts) and the held-out paraphrases
/// that keep the side word's meaning; so does `cross` fusion, measured beside it, and a `table` run
/// on the training phrasings (the paraphrases it refuses); the same network without text follows
/// about half of the way-round instructions (it cannot tell). Every training is the same recipe,
/// steps, batch and seed. Prints the table of instruction kind x encoder x fusion.
#[test]
fn the_language_sample_task_is_followed_with_text_and_by_chance_without() {
    let test = "the_language_sample_task_is_followed_with_text_and_by_chance_without";
    let Some(_) = crate::text::encoder(test, EncoderKind::MiniLm) else {
        return;
    };
    let LanguageRuns {
        minilm,
        cross,
        table,
        plain,
        held_out,
        ..
    } = language_runs();
    let seen = eval_language(minilm, "13", None);
    let unseen = eval_language(minilm, "25", Some(held_out));
    let cross_seen = eval_language(cross, "13", None);
    let cross_unseen = eval_language(cross, "25", Some(held_out));
    let table_seen = eval_language(table, "13", None);
    let rate = |report: &serde_json::Value| report["followed_rate"].as_f64().expect("followed");
    let by_task = |report: &serde_json::Value, task: &str| {
        report["instructions"]
            .as_array()
            .expect("instructions")
            .iter()
            .find(|r| r["task"] == task)
            .and_then(|r| r["followed_rate"].as_f64())
            .expect("followed")
    };
    // Without text: the plain scene's rollouts, judged against instructions half each way.
    let blind = json(&dpdata_ok(&[
        "eval",
        s(plain),
        "--episodes",
        "100",
        "--seed",
        "1000",
        "--json",
    ]));
    let blind_success = blind["evaluation"]["success_rate"]
        .as_f64()
        .expect("success");
    let blind_followed = 0.5 * blind_success;
    let percent = |v: f64| format!("{:.0}%", 100.0 * v);
    println!("instructions                            | encoder | fusion | followed");
    for (what, encoder, fusion, report) in [
        (
            "16 training phrasings (both kinds)",
            "minilm",
            "pooled",
            &seen,
        ),
        (
            "16 training phrasings (both kinds)",
            "minilm",
            "cross",
            &cross_seen,
        ),
        (
            "16 training phrasings (both kinds)",
            "table",
            "pooled",
            &table_seen,
        ),
        (
            "8 held-out paraphrases (both kinds)",
            "minilm",
            "pooled",
            &unseen,
        ),
        (
            "8 held-out paraphrases (both kinds)",
            "minilm",
            "cross",
            &cross_unseen,
        ),
    ] {
        println!(
            "{what:40}| {encoder:7} | {fusion:6} | {}",
            percent(rate(report))
        );
    }
    println!("8 held-out paraphrases (both kinds)     | table   | any    | refused");
    let held_out_tasks = std::fs::read_to_string(held_out).expect("held-out");
    for task in held_out_tasks.lines() {
        println!(
            "  {task:38}| minilm  | pooled / cross | {} / {}",
            percent(by_task(&unseen, task)),
            percent(by_task(&cross_unseen, task))
        );
    }
    println!(
        "way round, the same network, no text   | none    | pooled | {}",
        percent(blind_followed)
    );
    for report in [&seen, &cross_seen, &table_seen] {
        assert!(rate(report) >= 0.95, "{report}");
    }
    for report in [&unseen, &cross_unseen] {
        let mean = |tasks: [&str; 2]| tasks.iter().map(|t| by_task(report, t)).sum::<f64>() / 2.0;
        let kept_words = mean(["take the path on the left", "take the path on the right"]);
        assert!(kept_words >= 0.75, "{report}");
        assert!(
            mean(["stop at the left one", "stop at the right one"]) >= 0.85,
            "{report}"
        );
    }
    assert!(blind_followed <= 0.6, "{blind}");
}

/// `viz modes` draws the chunks of the MiniLM run under two instructions, each in its color: every
/// chunk of one instruction in one mode, of the other in the other.
#[test]
fn viz_modes_draws_each_instruction_in_its_own_mode() {
    let test = "viz_modes_draws_each_instruction_in_its_own_mode";
    let Some(_) = crate::text::encoder(test, EncoderKind::MiniLm) else {
        return;
    };
    let Some(python) = crate::common::python(test, &["pyarrow", "rerun"]) else {
        return;
    };
    let LanguageRuns {
        dataset, minilm, ..
    } = language_runs();
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("modes.rrd");
    let out = dpdata_ok(&[
        "viz",
        "modes",
        s(minilm),
        "--dataset",
        s(dataset),
        "--frames",
        "0",
        "--n",
        "16",
        "--task",
        "go around the left side of the obstacle",
        "--task",
        "go around the right side of the obstacle",
        "--save",
        s(&rrd),
        "--json",
    ]);
    let summary = dir.path().join("modes.json");
    std::fs::write(&summary, &out).expect("summary");
    let observation = &json(&out)["modes"][0];
    let groups = observation["instruction_of"]
        .as_array()
        .expect("instruction_of");
    let labels = observation["modes"]["labels"].as_array().expect("labels");
    assert_eq!(groups.len(), 32);
    assert_eq!(observation["modes"]["count"], 2, "{observation}");
    let mode_of = |g: u64| -> Vec<&serde_json::Value> {
        labels
            .iter()
            .zip(groups)
            .filter(|(_, x)| **x == g)
            .map(|(l, _)| l)
            .collect()
    };
    let (left, right) = (mode_of(0), mode_of(1));
    assert!(left.iter().all(|m| *m == left[0]) && right.iter().all(|m| *m == right[0]));
    assert_ne!(left[0], right[0], "{observation}");
    let check = json(&crate::common::run_python(
        &python,
        "check_rrd.py",
        &["modes", s(&rrd), s(&summary)],
    ));
    assert_eq!(
        check["observations"][0]["shares"],
        serde_json::json!([0.5, 0.5])
    );
}

/// A table run knows only its tasks: the held-out paraphrases are refused, naming the first; a run
/// without text refuses the language variant's instructions.
#[test]
fn a_table_run_refuses_new_sentences_and_a_run_without_text_refuses_instructions() {
    let test = "a_table_run_refuses_new_sentences_and_a_run_without_text_refuses_instructions";
    let Some(_) = crate::text::encoder(test, EncoderKind::MiniLm) else {
        return;
    };
    let LanguageRuns {
        table,
        plain,
        held_out,
        ..
    } = language_runs();
    let refused = dpdata(&[
        "eval",
        s(table),
        "--variant",
        "language",
        "--episodes",
        "1",
        "--tasks",
        s(held_out),
    ]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && stderr.contains("keep the obstacle on your right"),
        "{stderr}"
    );
    let no_text = dpdata(&["eval", s(plain), "--variant", "language", "--episodes", "1"]);
    assert!(String::from_utf8_lossy(&no_text.stderr).contains("reads none"));
}
