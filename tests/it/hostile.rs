//! Hostile input through the CLI: crafted schemas (written by the Python `mcap` writer) and seeded
//! mutations of real logs and bags end in a result or a clean error naming the file (never a panic,
//! an abort or a hang, and under 1 GiB); `--keep-going` skips bad inputs; a kill -9 at any moment
//! of an ingest or a training leaves the previous version readable and the next run completes;
//! `serve` answers every line of seeded mutations of its requests (the stable smoke run of the
//! `serve_request` fuzz target).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dpdata_core::rng::Rng;

use crate::common::{
    assert_no_staging_folders, dpdata_ok, fixtures, json, python, root, run_python, s, ChildGuard,
};

/// The most memory (resident) one command may use on a hostile input.
const MEMORY_BOUND_KIB: u64 = 1 << 20;

/// Longer than any command here takes: a command still running then is hung.
const HANG: Duration = Duration::from_secs(120);

/// How a guarded command ended.
struct Ended {
    code: Option<i32>,
    stderr: String,
    max_rss_kib: u64,
}

/// Runs `dpdata args` under `/usr/bin/time` (for its peak resident memory), killing it as hung after
/// [`HANG`]; its stdin is `stdin` (or nothing), its stdout goes to `scratch/stdout`.
fn run_guarded(args: &[&str], scratch: &Path, stdin: Option<&Path>) -> Ended {
    let rss = scratch.join("rss");
    let stderr = scratch.join("stderr");
    let mut command = Command::new("/usr/bin/time");
    command
        .args(["-f", "%M", "-o", s(&rss), env!("CARGO_BIN_EXE_dpdata")])
        .args(args)
        .stdin(match stdin {
            Some(path) => Stdio::from(std::fs::File::open(path).expect("stdin file")),
            None => Stdio::null(),
        })
        .stdout(std::fs::File::create(scratch.join("stdout")).expect("stdout file"))
        .stderr(std::fs::File::create(&stderr).expect("stderr file"));
    let mut child = ChildGuard::spawn(&mut command);
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.0.try_wait().expect("wait") {
            break status;
        }
        assert!(started.elapsed() < HANG, "dpdata {args:?} hung");
        std::thread::sleep(Duration::from_millis(20));
    };
    let rss = std::fs::read_to_string(&rss).unwrap_or_default();
    let max_rss_kib = rss
        .lines()
        .filter_map(|l| l.trim().parse::<u64>().ok())
        .next_back()
        .unwrap_or(0);
    let stderr = std::fs::read_to_string(&stderr).unwrap_or_default();
    // time reports a child killed by a signal as "Command terminated by signal N".
    let code = if stderr.contains("terminated by signal") {
        None
    } else {
        status.code()
    };
    Ended {
        code,
        stderr,
        max_rss_kib,
    }
}

/// Checks a command on a hostile input ended cleanly: exit 0, or exit 1 with the file named; no
/// panic, no signal, under the memory bound.
fn assert_clean(args: &[&str], file: &Path, ended: &Ended) {
    let what = format!("dpdata {}", args.join(" "));
    assert!(
        matches!(ended.code, Some(0 | 1)),
        "{what} ended with {:?}: {}",
        ended.code,
        ended.stderr
    );
    assert!(
        !ended.stderr.contains("panicked"),
        "{what}: {}",
        ended.stderr
    );
    assert!(
        !ended.stderr.contains("memory allocation of"),
        "{what}: {}",
        ended.stderr
    );
    if ended.code == Some(1) {
        let name = file.file_name().expect("name").to_string_lossy();
        assert!(
            ended.stderr.contains(name.as_ref()),
            "{what}: the error does not name the file: {}",
            ended.stderr
        );
    }
    assert!(
        ended.max_rss_kib < MEMORY_BOUND_KIB,
        "{what} held {} KiB",
        ended.max_rss_kib
    );
}

/// `inspect`, `ingest` (with `config`) and `cat` on `file`, each checked by [`assert_clean`]; returns
/// the ingest's exit code.
fn inspect_ingest_cat(file: &Path, config: &Path, scratch: &Path) -> Option<i32> {
    let out = scratch.join("dataset");
    let runs = [
        vec!["inspect", s(file)],
        vec![
            "ingest",
            s(file),
            "--config",
            s(config),
            "--out",
            s(&out),
            "--overwrite",
        ],
        vec!["cat", s(file)],
    ];
    let mut ingest = None;
    for args in &runs {
        let ended = run_guarded(args, scratch, None);
        assert_clean(args, file, &ended);
        if args[0] == "ingest" {
            ingest = ended.code;
        }
    }
    ingest
}

#[test]
fn hostile_schemas_end_in_an_error_naming_the_file() {
    let Some(python) = python("hostile_schemas_end_in_an_error_naming_the_file", &["mcap"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("hostile");
    run_python(&python, "make_hostile_mcaps.py", &[s(&logs)]);
    let config = dir.path().join("no-image.toml");
    let preset = std::fs::read_to_string(root().join("presets/sample.toml")).expect("preset");
    let without_image = preset
        .split("[features.\"observation.image\"]")
        .next()
        .expect("preset head")
        .to_string()
        + &preset[preset.find("[chunks]").expect("chunks")..];
    std::fs::write(&config, without_image).expect("config");
    for name in [
        "diamond",
        "deep_chain",
        "huge_array",
        "lying_counts",
        "huge_stamp",
    ] {
        let file = logs.join(format!("{name}.mcap"));
        let scratch = dir.path().join(name);
        std::fs::create_dir_all(&scratch).expect("scratch");
        let ingest = inspect_ingest_cat(&file, &config, &scratch);
        assert_eq!(ingest, Some(1), "{name}: ingest must refuse it");
    }
    let inspect = json(&dpdata_ok(&[
        "inspect",
        s(&logs.join("deep_chain.mcap")),
        "--json",
    ]));
    let reason = inspect["channels"][0]["not_decodable"]
        .as_str()
        .unwrap_or_default();
    assert!(reason.contains("nest more than 64 deep"), "{inspect}");
}

/// The files mutated: the sample task's first log and, when the fixtures are there, two ROS 1 bags.
fn mutation_seeds(dir: &Path) -> Vec<PathBuf> {
    let logs = dir.join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "1"]);
    let mut seeds = vec![logs.join("episode_000000.mcap")];
    if let Some(fixtures) = fixtures("mutated_logs_and_bags_end_cleanly") {
        let bags = fixtures.join("ros1/rosbag.js-fixtures");
        seeds.extend(
            ["example-lz4.bag", "example.bag"]
                .iter()
                .map(|b| bags.join(b))
                .filter(|b| b.is_file()),
        );
    }
    seeds
}

#[test]
fn mutated_logs_and_bags_end_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seeds = mutation_seeds(dir.path());
    let config = root().join("presets/sample.toml");
    let mut rng = Rng::new(16);
    let mut refused = 0;
    let mutants = 36;
    for k in 0..mutants {
        let seed = &seeds[k % seeds.len()];
        let bytes = std::fs::read(seed).expect("read seed");
        let donor = std::fs::read(&seeds[(k + 1) % seeds.len()]).expect("read donor");
        let mutated = dpdata_ingest::hostile::mutate(&bytes, &donor, &mut rng);
        let extension = seed.extension().expect("extension").to_string_lossy();
        let file = dir.path().join(format!("mutant_{k:02}.{extension}"));
        std::fs::write(&file, &mutated).expect("write mutant");
        let scratch = dir.path().join(format!("run_{k:02}"));
        std::fs::create_dir_all(&scratch).expect("scratch");
        if inspect_ingest_cat(&file, &config, &scratch) == Some(1) {
            refused += 1;
        }
    }
    eprintln!(
        "{mutants} mutants of {} seeds: {refused} refused by ingest",
        seeds.len()
    );
}

#[test]
fn keep_going_builds_from_the_good_logs_and_reports_the_bad() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs)]);
    let good = std::fs::read(logs.join("episode_000000.mcap")).expect("read");
    // Not MCAP at all, the magic then noise, and a log cut after its header.
    let bad = [
        ("episode_000005.mcap", b"not a log at all".to_vec()),
        (
            "episode_000017.mcap",
            [&good[..8], &[0xA5; 4096][..]].concat(),
        ),
        ("episode_000033.mcap", good[..40].to_vec()),
    ];
    for (name, bytes) in &bad {
        std::fs::write(logs.join(name), bytes).expect("corrupt");
    }
    let config = root().join("presets/sample.toml");
    let out = dir.path().join("dataset");
    let failed =
        crate::common::dpdata(&["ingest", s(&logs), "--config", s(&config), "--out", s(&out)]);
    assert_eq!(failed.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(stderr.contains("episode_000005.mcap"), "{stderr}");
    assert!(!out.exists(), "nothing is written without --keep-going");
    let report = json(&dpdata_ok(&[
        "ingest",
        s(&logs),
        "--config",
        s(&config),
        "--out",
        s(&out),
        "--keep-going",
        "--json",
    ]));
    assert_eq!(report["episodes"], 37, "{report}");
    let skipped = report["skipped"].as_array().expect("skipped");
    let names: Vec<&str> = skipped
        .iter()
        .map(|s| s["path"].as_str().expect("path"))
        .collect();
    assert_eq!(names.len(), 3, "{report}");
    for ((name, _), path) in bad.iter().zip(&names) {
        assert!(path.ends_with(name), "{path} vs {name}");
    }
    for entry in skipped {
        assert!(
            !entry["error"].as_str().unwrap_or_default().is_empty(),
            "{entry}"
        );
    }
}

/// Kills `args` with SIGKILL after a seeded random delay in `0..window`, 20 times, checking after each
/// kill that `check` accepts what is at the path.
fn kill_at_random_moments(args: &[&str], window: Duration, seed: u64, check: impl Fn(usize)) {
    let mut rng = Rng::new(seed);
    for kill in 0..20 {
        let delay = window.mul_f64(rng.uniform());
        let mut command = Command::new(env!("CARGO_BIN_EXE_dpdata"));
        command
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        let child = ChildGuard::spawn(&mut command);
        std::thread::sleep(delay);
        drop(child); // SIGKILL to its group, then waited for.
        check(kill);
    }
}

/// `args` with the value after `flag` replaced by `value`.
fn with_value<'a>(args: &[&'a str], flag: &str, value: &'a str) -> Vec<&'a str> {
    let mut args = args.to_vec();
    let at = args.iter().position(|a| *a == flag).expect("flag") + 1;
    args[at] = value;
    args
}

#[test]
fn a_killed_ingest_or_training_leaves_the_previous_version_readable() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs)]);
    let config = root().join("presets/sample.toml");
    let dataset = dir.path().join("dataset");
    let ingest = [
        "ingest",
        s(&logs),
        "--config",
        s(&config),
        "--out",
        s(&dataset),
        "--overwrite",
    ];
    dpdata_ok(&ingest);
    let expected = std::fs::read(dataset.join("dpdata/chunks.json")).expect("chunks");
    kill_at_random_moments(&ingest, Duration::from_millis(2500), 1, |kill| {
        let info = dpdata_schemas::lerobot::LeRobotDataset::open(&dataset)
            .unwrap_or_else(|e| panic!("kill {kill}: the dataset is unreadable: {e}"));
        assert_eq!(info.info.total_episodes, 40, "kill {kill}");
        let chunks = std::fs::read(dataset.join("dpdata/chunks.json")).expect("chunks");
        assert_eq!(chunks, expected, "kill {kill}: the chunk spec changed");
    });
    dpdata_ok(&ingest);
    assert_no_staging_folders(dir.path());

    let run = dir.path().join("run");
    let train = [
        "train",
        s(&dataset),
        "--out",
        s(&run),
        "--preset",
        "tiny",
        "--steps",
        "1000",
        "--batch-size",
        "16",
        "--checkpoint-every",
        "20",
        "--log-every",
        "100",
        "--resume",
    ];
    kill_at_random_moments(&train, Duration::from_millis(3000), 2, |kill| {
        if !run.exists() {
            return; // Killed before the first checkpoint.
        }
        let file = dpdata_train::training::run::RunFile::read(&run)
            .unwrap_or_else(|e| panic!("kill {kill}: run.json is unreadable: {e}"));
        dpdata_train::training::run::load_optimizer(&run, &file)
            .unwrap_or_else(|e| panic!("kill {kill}: the checkpoint is unreadable: {e}"));
    });
    // The kills' resumes add up; the next run finishes what is left (or the run is already done).
    if dpdata_train::training::run::RunFile::read(&run).map_or(true, |f| f.step < 1000) {
        dpdata_ok(&train);
    }
    let file = dpdata_train::training::run::RunFile::read(&run).expect("run");
    assert_eq!(file.step, 1000);
    assert_no_staging_folders(dir.path());
    // A resume that changes the batch size is refused, naming the flag.
    let changed = with_value(&with_value(&train, "--steps", "1200"), "--batch-size", "32");
    let changed = crate::common::dpdata(&changed);
    let stderr = String::from_utf8_lossy(&changed.stderr);
    assert_eq!(changed.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("--batch-size 32"), "{stderr}");
}

/// Mutated requests per serve smoke run.
const REQUEST_MUTATIONS: usize = 1500;

/// Valid requests to an image run on the vision sample task (state `[x, y]`, one 64x64x3
/// camera, To 2), and structurally hostile ones: extreme numbers and shapes, long and deep arrays.
fn request_seeds() -> Vec<Vec<u8>> {
    use base64::Engine;
    let scene = dpdata_tasks::sample_task::SampleTask::vision_scene(3);
    let pixels = scene.render([0.5, 0.12]);
    let png = dpdata_media::images::encode_png(&pixels, 64, 64, 3).expect("png");
    let b64 = |bytes: &[u8]| base64::engine::general_purpose::STANDARD.encode(bytes);
    let step = |image: serde_json::Value| serde_json::json!({ "observation.state": [0.5, 0.12], "observation.image": image });
    let png_step = step(serde_json::json!({ "png": b64(&png) }));
    let bytes_step = step(serde_json::json!({ "shape": [64, 64, 3], "bytes": b64(&pixels) }));
    let huge =
        step(serde_json::json!({ "shape": [4294967296u64, 4294967296u64, 3], "bytes": "AAAA" }));
    let big_png =
        dpdata_media::images::encode_png(&vec![0u8; 640 * 480 * 3], 640, 480, 3).expect("png");
    let wide = step(serde_json::json!({ "png": b64(&big_png) }));
    let mut seeds: Vec<String> = [
        serde_json::json!({ "id": 1, "seed": 5, "observation": [png_step.clone(), png_step.clone()] }),
        serde_json::json!({ "id": "b", "observation": [bytes_step.clone()], "task": null }),
        serde_json::json!({ "id": 3, "observation": [huge] }),
        serde_json::json!({ "id": 4, "observation": [wide] }),
        serde_json::json!({ "id": 5, "obs": [[0.5, 0.12]], "seed": -1 }),
        serde_json::json!({ "id": 6, "observation": [bytes_step], "task": "go left" }),
        serde_json::json!({ "observation": [{ "observation.state": [1e308, -1e308] }] }),
    ]
    .iter()
    .map(serde_json::Value::to_string)
    .collect();
    seeds.push(format!(
        "{{\"obs\": [{}]}}",
        vec!["[0.5, 0.1]"; 20_000].join(",")
    ));
    seeds.push(format!("{}1{}", "[".repeat(200), "]".repeat(200)));
    seeds.push(format!(
        "{{\"observation\": [{}]}}",
        vec![png_step.to_string(); 50].join(",")
    ));
    seeds
        .into_iter()
        .map(|line| (line + "\n").into_bytes())
        .collect()
}

/// `dpdata serve` on an image run answers each line of the seeds and of seeded mutations of them
/// with one JSON reply (actions or an error naming the field), in order, and keeps going: no
/// panic, under the memory bound, no hang. With `DPDATA_FUZZ_CORPUS=DIR`, the seeds are written to
/// `DIR/serve_request/`.
#[test]
fn serve_answers_every_mutated_request() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = crate::vision::vision_dataset(dir.path(), 2, 3);
    let run = dir.path().join("run");
    crate::vision::train_image_run(&dataset, &run, &[]);
    let seeds = request_seeds();
    if let Some(corpus) = std::env::var_os("DPDATA_FUZZ_CORPUS") {
        let folder = Path::new(&corpus).join("serve_request");
        std::fs::create_dir_all(&folder).expect("corpus folder");
        for (i, seed) in seeds.iter().enumerate() {
            std::fs::write(folder.join(format!("seed-{i:04}")), seed).expect("write a seed");
        }
    }
    let mut rng = Rng::new(0x5e7e);
    let mut input: Vec<u8> = seeds.concat();
    for _ in 0..REQUEST_MUTATIONS {
        let pick = |rng: &mut Rng| &seeds[(rng.next_u64() % seeds.len() as u64) as usize];
        let (seed, donor) = (pick(&mut rng), pick(&mut rng));
        let mut line = dpdata_ingest::hostile::mutate(seed, donor, &mut rng);
        line.push(b'\n');
        input.extend(line);
    }
    let requests = dir.path().join("requests.jsonl");
    std::fs::write(&requests, &input).expect("requests");
    let args = ["serve", s(&run), "--steps", "1"];
    let ended = run_guarded(&args, dir.path(), Some(&requests));
    assert_eq!(ended.code, Some(0), "{}", ended.stderr);
    assert!(!ended.stderr.contains("panicked"), "{}", ended.stderr);
    assert!(
        ended.max_rss_kib < MEMORY_BOUND_KIB,
        "serve held {} KiB",
        ended.max_rss_kib
    );
    // One reply per line the server does not skip as blank, each actions or an error.
    let lines = input
        .split(|b| *b == b'\n')
        .filter(|line| !String::from_utf8_lossy(line).trim().is_empty())
        .count();
    let stdout = std::fs::read_to_string(dir.path().join("stdout")).expect("stdout");
    let replies: Vec<serde_json::Value> = stdout
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON reply"))
        .collect();
    assert_eq!(replies.len(), lines);
    let answered = replies.iter().filter(|r| r["actions"].is_array()).count();
    let refused = replies.iter().filter(|r| r["error"].is_string()).count();
    assert_eq!(answered + refused, replies.len());
    eprintln!(
        "serve: {} requests, {answered} answered, {refused} refused, peak RSS {} KiB",
        replies.len(),
        ended.max_rss_kib
    );
    // The seeds' own replies: the valid ones answered, the hostile ones refused by name.
    assert_eq!(replies[0]["id"], 1);
    assert_eq!(
        replies[0]["actions"].as_array().map(Vec::len),
        Some(8),
        "{}",
        replies[0]
    );
    assert!(replies[1]["actions"].is_array(), "{}", replies[1]);
    let error = |i: usize| replies[i]["error"].as_str().unwrap_or_default().to_string();
    assert!(
        error(2).contains("observation[0].observation.image"),
        "{}",
        error(2)
    );
    assert!(
        error(3).contains("observation[0].observation.image"),
        "{}",
        error(3)
    );
    assert!(
        replies[4]["error"].is_string() && replies[5]["error"].is_string(),
        "{} {}",
        replies[4],
        replies[5]
    );
    assert!(refused > REQUEST_MUTATIONS / 2, "{refused} refused");
}
