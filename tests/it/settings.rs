//! Every numeric setting of `dpdata config show` set to 0, -1, 2^32, 2^63 and 1e12: each is refused
//! with the key named, or the run it allows ends in a clear result (a dataset, or "no chunk rows"),
//! never an abort or a hang, and under 1 GB of memory.

use std::path::Path;

use toml::Value;

use crate::common::{dpdata_ok, python, root, s};

/// The values each numeric key is set to, as TOML text (2^63 does not fit TOML's integers: a
/// parse error that must name the file).
const VALUES: [&str; 5] = ["0", "-1", "4294967296", "9223372036854775808", "1e12"];

/// Every run must end well within this.
const SECONDS: &str = "120";
const MAX_PEAK_MB: f64 = 1024.0;

/// The dotted key of every integer and float leaf of `value` (array elements as `key[i]`).
fn numeric_keys(value: &Value, out: &mut Vec<Vec<String>>, path: &mut Vec<String>) {
    match value {
        Value::Integer(_) | Value::Float(_) => out.push(path.clone()),
        Value::Table(table) => {
            for (key, inner) in table {
                path.push(key.clone());
                numeric_keys(inner, out, path);
                path.pop();
            }
        }
        Value::Array(items) => {
            for (i, inner) in items.iter().enumerate() {
                path.push(format!("[{i}]"));
                numeric_keys(inner, out, path);
                path.pop();
            }
        }
        _ => {}
    }
}

/// `config` with the leaf at `path` replaced by the TOML text `literal`.
fn with_value(config: &Value, path: &[String], literal: &str) -> String {
    const MARK: &str = "@@VALUE@@";
    let mut edited = config.clone();
    let mut at = &mut edited;
    for part in path {
        at = match part.strip_prefix('[').and_then(|p| p.strip_suffix(']')) {
            Some(i) => &mut at.as_array_mut().expect("array")[i.parse::<usize>().expect("index")],
            None => at.get_mut(part).expect("key"),
        };
    }
    *at = Value::String(MARK.into());
    toml::to_string(&edited)
        .expect("TOML")
        .replace(&format!("\"{MARK}\""), literal)
}

/// Runs `dpdata args` under the time and memory watch; returns its exit code and stderr.
fn watched(python: &Path, args: &[&str]) -> (Option<i64>, String) {
    let mut command = vec![SECONDS, env!("CARGO_BIN_EXE_dpdata")];
    command.extend_from_slice(args);
    let line = crate::common::run_python(python, "peak_rss.py", &command);
    let report: serde_json::Value = serde_json::from_str(&line).expect("peak_rss JSON");
    let stderr = report["stderr"].as_str().unwrap_or_default().to_string();
    let code = report["code"].as_i64();
    assert!(
        code.is_some(),
        "dpdata {args:?} outlived {SECONDS} s: {stderr}"
    );
    let peak = report["peak_mb"].as_f64().expect("peak");
    assert!(peak < MAX_PEAK_MB, "dpdata {args:?} peaked at {peak:.0} MB");
    assert!(!stderr.contains("panicked"), "dpdata {args:?}: {stderr}");
    assert!(
        !stderr.contains("memory allocation"),
        "dpdata {args:?}: {stderr}"
    );
    (code, stderr)
}

/// The config `config show` prints for `file` (every default filled in), parsed, with the keys it
/// shows only as comments (`video_tolerance_s`, `[output.video]`) set to their defaults.
fn shown(file: &Path) -> Value {
    let text = dpdata_ok(&["config", "show", s(file)]);
    let mut table: toml::Table = toml::from_str(&text).expect("config show prints TOML");
    let defaults: toml::Table = toml::from_str(
        "video_tolerance_s = 1e-4\n\
         [output]\nimages = \"video\"\n\
         [output.video]\ng = 2\ncrf = 30\nfile_size_mb = 200\n",
    )
    .expect("defaults");
    table.extend(defaults);
    Value::Table(table)
}

/// A walk over every numeric key of a config: which keys, the config each is set in, and the
/// command that runs what the config allows.
struct Walk<'a> {
    python: &'a Path,
    /// `(key path, the config it is set in)`.
    keys: Vec<(Vec<String>, &'a Value)>,
    /// Where each edited config is written.
    file: &'a Path,
    /// The command run on a config `config check` accepts (`FILE` stands for the config).
    command: Vec<&'a str>,
}

/// `dpdata VERB INPUT --config FILE --out OUT --overwrite`, the command a [`Walk`] runs.
fn config_command<'a>(verb: &'a str, input: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        verb,
        s(input),
        "--config",
        "FILE",
        "--out",
        s(out),
        "--overwrite",
    ]
}

impl Walk<'_> {
    /// Sets every key to each of [`VALUES`]: `config check` refuses it naming the key, or the
    /// command ends (done or a clear error) under the watch; some values of each kind.
    fn run(&self) {
        let (mut refused, mut ran) = (0, 0);
        for (key, base) in &self.keys {
            let name = key.join(".");
            for literal in VALUES {
                std::fs::write(self.file, with_value(base, key, literal)).expect("config");
                let (code, stderr) = watched(self.python, &["config", "check", s(self.file)]);
                if code != Some(0) {
                    // A refusal names the key (an array element by its array).
                    let leaf = key
                        .iter()
                        .rev()
                        .find(|p| !p.starts_with('['))
                        .expect("a name");
                    assert!(
                        stderr.contains(leaf.as_str()),
                        "{name} = {literal}: {stderr}"
                    );
                    refused += 1;
                    continue;
                }
                let args: Vec<&str> = self
                    .command
                    .iter()
                    .map(|a| if *a == "FILE" { s(self.file) } else { a })
                    .collect();
                let (code, stderr) = watched(self.python, &args);
                assert!(
                    matches!(code, Some(0 | 1)),
                    "{name} = {literal}: exit {code:?}: {stderr}"
                );
                ran += 1;
            }
        }
        eprintln!(
            "{} keys: {refused} values refused, {ran} run",
            self.keys.len()
        );
        assert!(refused > 0 && ran > 0);
    }
}

/// Every numeric key of `config`, asserting that each of `needed` is among them.
fn keys_of(config: &Value, needed: &[&str]) -> Vec<Vec<String>> {
    let mut keys = Vec::new();
    numeric_keys(config, &mut keys, &mut Vec::new());
    let dotted: Vec<String> = keys.iter().map(|k| k.join(".")).collect();
    for key in needed {
        assert!(dotted.iter().any(|k| k == key), "{key} in {dotted:?}");
    }
    keys
}

#[test]
fn every_numeric_ingest_setting_is_bounded() {
    let Some(python) = python("every_numeric_ingest_setting_is_bounded", &[]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "3"]);
    let with_video = shown(&root().join("presets/sample.toml"));
    // Video encoding only where its own keys are walked: PNG frames elsewhere, which is faster.
    let mut config = with_video.clone();
    config["output"]["images"] = Value::String("png".into());
    let needed = [
        "fps",
        "chunks.pred_horizon",
        "chunks.obs_horizon",
        "chunks.action_horizon",
        "episodes.min_frames",
        "episodes.gap",
        "features.observation.image.image.[0]",
        "output.video.g",
    ];
    let keys = keys_of(&config, &needed)
        .into_iter()
        .map(|key| {
            let base = if key[0] == "output" {
                &with_video
            } else {
                &config
            };
            (key, base)
        })
        .collect();
    let (file, out) = (dir.path().join("dpdata.toml"), dir.path().join("out"));
    Walk {
        python: &python,
        keys,
        file: &file,
        command: config_command("ingest", &logs, &out),
    }
    .run();
}

#[test]
fn every_numeric_augment_setting_is_bounded() {
    let Some(python) = python("every_numeric_augment_setting_is_bounded", &[]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    let dataset = dir.path().join("dataset");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "3"]);
    let preset = root().join("presets/sample.toml");
    dpdata_ok(&[
        "ingest",
        s(&logs),
        "--config",
        s(&preset),
        "--out",
        s(&dataset),
    ]);
    let text = dpdata_ok(&["config", "show", "--augment"]);
    let config = Value::Table(toml::from_str(&text).expect("config show prints TOML"));
    let needed = [
        "steps.[1].copies",
        "steps.[2].copies",
        "steps.[3].tries",
        "seed",
    ];
    let keys = keys_of(&config, &needed)
        .into_iter()
        .map(|k| (k, &config))
        .collect();
    let (file, out) = (dir.path().join("augment.toml"), dir.path().join("out"));
    Walk {
        python: &python,
        keys,
        file: &file,
        command: config_command("augment", &dataset, &out),
    }
    .run();
}

#[test]
fn a_window_longer_than_every_episode_says_no_rows() {
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "2"]);
    let config = std::fs::read_to_string(root().join("presets/sample.toml"))
        .expect("preset")
        .replace("pred_horizon = 16", "pred_horizon = 1000")
        .replace("action_horizon = 8", "action_horizon = 2");
    let file = dir.path().join("long.toml");
    std::fs::write(&file, config).expect("config");
    let out = dir.path().join("out");
    let text = dpdata_ok(&["ingest", s(&logs), "--config", s(&file), "--out", s(&out)]);
    assert!(text.contains("0 chunk rows"), "{text}");
    assert!(text.contains("warning: no chunk rows"), "{text}");
    for (key, value) in [("pred_horizon", "1001"), ("obs_horizon", "0")] {
        std::fs::write(&file, format!("[chunks]\n{key} = {value}\n")).expect("config");
        let refused = crate::common::dpdata(&["config", "check", s(&file)]);
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert_eq!(refused.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(&format!("chunks.{key}")), "{stderr}");
        assert!(stderr.contains("1..=1000"), "{stderr}");
    }
}

#[test]
fn config_check_against_an_input_counts_its_windows() {
    let Some(python) = python(
        "config_check_against_an_input_counts_its_windows",
        &["pyarrow"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    // make_inputs.py's episodes: 23, 17 and 30 frames.
    let input = crate::common::make_input(&python, "lerobot-v30", dir.path());
    let file = dir.path().join("dpdata.toml");
    std::fs::write(&file, "[chunks]\npred_horizon = 16\n").expect("config");
    let report = crate::common::json(&dpdata_ok(&[
        "config",
        "check",
        s(&file),
        "--input",
        s(&input),
        "--json",
    ]));
    let episodes = &report["input"]["episodes"];
    assert_eq!(
        (episodes["count"].as_u64(), episodes["longest"].as_u64()),
        (Some(3), Some(30))
    );
    // Each episode of L frames gives L + 1 + 7 + 1 - 16 windows (To - 1 = 1 padded before,
    // Ta - 1 = 7 after), as ingest cuts them.
    assert_eq!(episodes["chunk_rows"], 16 + 10 + 23);
    let out = dir.path().join("out");
    let ingested = crate::common::ingest_json(&input, Some(&file), &out);
    assert_eq!(ingested["chunk_rows"], episodes["chunk_rows"]);
    assert_eq!(report["input"]["kind"], "lerobot");

    std::fs::write(&file, "[chunks]\npred_horizon = 39\n").expect("config");
    let refused = crate::common::dpdata(&["config", "check", s(&file), "--input", s(&input)]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(1), "{stderr}");
    for needle in [
        "chunks.pred_horizon",
        "39 frames",
        "the longest has 30 frames",
        "no chunk rows",
    ] {
        assert!(stderr.contains(needle), "lacks {needle}: {stderr}");
    }
    // A folder of logs: the mapping planned against the first, the files counted.
    let logs = dir.path().join("logs");
    dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "2"]);
    let preset = root().join("presets/sample.toml");
    let report = crate::common::json(&dpdata_ok(&[
        "config",
        "check",
        s(&preset),
        "--input",
        s(&logs),
        "--json",
    ]));
    assert_eq!(report["input"]["files"], 2);
    assert_eq!(report["input"]["kind"], "mcap");
    assert_eq!(
        report["input"]["features"],
        serde_json::json!(["action", "observation.image", "observation.state"])
    );
    // The mapping is planned against the input: a feature it cannot give is named.
    std::fs::write(
        &file,
        "[features.\"observation.state\"]\narray = \"nowhere\"\n",
    )
    .expect("config");
    let unmapped = crate::common::dpdata(&["config", "check", s(&file), "--input", s(&input)]);
    let stderr = String::from_utf8_lossy(&unmapped.stderr);
    assert_eq!(unmapped.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("nowhere"), "{stderr}");
}
