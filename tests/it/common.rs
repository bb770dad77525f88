//! Helpers: the binary, the fixtures folder, the project venv's Python, temporary inputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `dpdata` with `args`.
pub fn dpdata(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(args)
        .output()
        .expect("run dpdata")
}

/// Runs `dpdata` and insists on success, returning stdout.
pub fn dpdata_ok(args: &[&str]) -> String {
    let out = dpdata(args);
    assert!(
        out.status.success(),
        "dpdata {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Records that `test` could not run and why: a line in `DPDATA_SKIP_LOG` (set by `make test`, which
/// counts and lists the skips in its summary), and on stderr.
pub fn skip(test: &str, why: &str) {
    eprintln!("skipped {test}: {why}");
    if let Some(log) = std::env::var_os("DPDATA_SKIP_LOG") {
        use std::io::Write;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log);
        if let Ok(mut file) = file {
            let _ = writeln!(file, "{test}: {why}");
        }
    }
}

/// The shared fixtures (`DPDATA_FIXTURES`, else `../shared/fixtures`), or `None` after recording a
/// skip. Under CI, which always has them, their absence fails the test.
pub fn fixtures(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("DPDATA_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/fixtures"));
    if dir.is_dir() {
        return Some(dir);
    }
    let why = format!("no fixtures at {} (set DPDATA_FIXTURES)", dir.display());
    assert!(
        std::env::var_os("CI").is_none(),
        "{test}: {why}: CI must have the shared fixtures"
    );
    skip(test, &why);
    None
}

/// The project venv's Python (`DPDATA_PYTHON`, else `.venv/bin/python`) when it imports every
/// module of `packages`: the ones the test's scripts and its embedded Python use, so a missing
/// package skips only the tests that need it. Without them the test is skipped, except under CI,
/// where `make test` must have installed them.
pub fn python(test: &str, packages: &[&str]) -> Option<PathBuf> {
    let python = std::env::var_os("DPDATA_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    let probe = format!(
        "import sys{}",
        packages
            .iter()
            .map(|p| format!(", {p}"))
            .collect::<String>()
    );
    let works = Command::new(&python)
        .args(["-c", &probe])
        .output()
        .is_ok_and(|o| o.status.success());
    if works {
        return Some(python);
    }
    let why = format!(
        "no Python at {} that imports {} (run `make venv`)",
        python.display(),
        if packages.is_empty() {
            "sys".to_string()
        } else {
            packages.join(", ")
        }
    );
    assert!(std::env::var_os("CI").is_none(), "{test}: {why}");
    skip(test, &why);
    None
}

/// A child process started in a process group of its own, ended with its whole group (SIGKILL, then
/// waited for) when the guard is dropped: also when the test fails or panics.
pub struct ChildGuard(pub std::process::Child);

impl ChildGuard {
    /// Starts `command` in a new process group.
    pub fn spawn(command: &mut Command) -> ChildGuard {
        use std::os::unix::process::CommandExt;
        ChildGuard(
            command
                .process_group(0)
                .spawn()
                .expect("spawn a child process"),
        )
    }

    /// Sends `signal` (`-INT`, `-TERM`, ...) to the child's whole process group.
    pub fn signal(&self, signal: &str) {
        // A group that has already gone is fine: kill's complaint is not shown.
        let _ = Command::new("kill")
            .args([signal, "--", &format!("-{}", self.0.id())])
            .stderr(std::process::Stdio::null())
            .status();
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        // The child and anything it started in its group, whether or not the child is still running.
        self.signal("-KILL");
        let _ = self.0.wait();
    }
}

/// Runs a script from `tests/python` and returns its stdout, failing the test with its output otherwise.
pub fn run_python(python: &Path, script: &str, args: &[&str]) -> String {
    let out = Command::new(python)
        .arg(root().join("tests/python").join(script))
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{script} {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

/// Writes an input of `kind` (see tests/python/make_inputs.py) under `dir`.
pub fn make_input(python: &Path, kind: &str, dir: &Path) -> PathBuf {
    let path = dir.join(kind);
    run_python(
        python,
        "make_inputs.py",
        &[kind, path.to_str().expect("utf-8 path")],
    );
    path
}

/// Every file under `dir` with its bytes, sorted by relative path.
pub fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).expect("read_dir") {
            let p = entry.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("prefix").display().to_string();
                out.push((rel, std::fs::read(&p).expect("read")));
            }
        }
    }
    out.sort();
    out
}

/// The config used for the test zarr (tests/python/make_inputs.py).
pub const ZARR_CONFIG: &str = "fps = 15\n\
[features.\"observation.state\"]\narray = \"state\"\n\
[features.action]\narray = \"action\"\n\
[features.\"observation.image\"]\narray = \"img\"\n\
[chunks]\nstate_dims = [0, 1]\n";

/// Parses stdout as one JSON object.
pub fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("not one JSON object ({e}): {stdout}"))
}

/// `dpdata ingest INPUT [--config CONFIG] --out OUT --json`, insisting on success; the parsed report.
pub fn ingest_json(input: &Path, config: Option<&Path>, out: &Path) -> serde_json::Value {
    let mut args = vec!["ingest", input.to_str().expect("utf-8 path")];
    if let Some(config) = config {
        args.extend(["--config", config.to_str().expect("utf-8 path")]);
    }
    args.extend(["--out", out.to_str().expect("utf-8 path"), "--json"]);
    json(&dpdata_ok(&args))
}

/// A test zarr of `kind` (`zarr` or `zarr-mismatch`) and the config that maps it.
pub fn zarr_input(python: &Path, kind: &str, dir: &Path) -> (PathBuf, PathBuf) {
    let input = make_input(python, kind, dir);
    let config = dir.join("dpdata.toml");
    std::fs::write(&config, ZARR_CONFIG).expect("write config");
    (input, config)
}

/// Every frame's values of a vector feature of a LeRobot dataset, in episode order.
pub fn vector_values(dataset: &dpdata_schemas::lerobot::LeRobotDataset, feature: &str) -> Vec<f32> {
    let index = dataset.spec.feature_index(feature).expect("feature exists");
    let mut values = Vec::new();
    dataset
        .read_episodes(0, |episode| -> dpdata_schemas::Result<()> {
            if let dpdata_schemas::Column::Vector(v) = &episode.columns[index] {
                values.extend_from_slice(v);
            }
            Ok(())
        })
        .expect("read episodes");
    values
}

/// A path as the `&str` a command line takes.
pub fn s(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// JSON lines (`dpdata cat`, rosbags_dump.py) grouped by topic, each topic's messages in log-time order.
pub fn by_topic(lines: &str) -> std::collections::BTreeMap<String, Vec<serde_json::Value>> {
    let mut topics: std::collections::BTreeMap<String, Vec<serde_json::Value>> = Default::default();
    for line in lines.lines().filter(|l| !l.trim().is_empty()) {
        let value: serde_json::Value = serde_json::from_str(line).expect("json line");
        let topic = value["topic"].as_str().expect("topic").to_string();
        topics.entry(topic).or_default().push(value);
    }
    for messages in topics.values_mut() {
        messages.sort_by_key(|m| m["log_time"].as_u64());
    }
    topics
}

/// diffusion_policy's Push-T demonstrations (the shared fixture) ingested with `presets/pusht.toml`.
pub fn pusht_dataset(fixtures: &Path, dir: &Path) -> PathBuf {
    let out = dir.join("pusht");
    ingest_json(
        &fixtures.join("pusht/pusht_cchi_v7_replay.zarr"),
        Some(&root().join("presets/pusht.toml")),
        &out,
    );
    out
}

/// The sample task's logs (40 demos, 3:1 left/right) ingested with `presets/sample.toml`: `logs`
/// and `dataset` in `dir`, copied from the one ingest the tests share (the test may change its copy).
pub fn sample_dataset(dir: &Path) -> PathBuf {
    let shared = shared_sample_dataset();
    for part in ["logs", "dataset"] {
        copy_tree(&shared.join(part), &dir.join(part));
    }
    dir.join("dataset")
}

/// The one sample ingest this test process's tests share.
fn shared_sample_dataset() -> &'static Path {
    static SHARED: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    SHARED.get_or_init(|| {
        let folder = shared_folder("sample-dataset");
        let logs = folder.join("logs");
        dpdata_ok(&["sample-data", "--out", s(&logs)]);
        let preset = root().join("presets/sample.toml");
        ingest_json(&logs, Some(&preset), &folder.join("dataset"));
        folder
    })
}

/// An empty folder for what the tests of this process share, made once per process by its caller
/// (`NAME/PID` under the cargo target's test folder); the folders of earlier runs are removed.
pub fn shared_folder(name: &str) -> PathBuf {
    let parent = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let pid = std::process::id().to_string();
    for entry in std::fs::read_dir(&parent).into_iter().flatten().flatten() {
        let other = entry.file_name();
        if other != pid.as_str() && !Path::new("/proc").join(&other).exists() {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
    let folder = parent.join(pid);
    let _ = std::fs::remove_dir_all(&folder);
    std::fs::create_dir_all(&folder).expect("the shared folder");
    folder
}

/// Copies the folder `from` (files and folders) to the new folder `to`.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create folder");
    for entry in std::fs::read_dir(from).expect("read folder").flatten() {
        let target = to.join(entry.file_name());
        if entry.file_type().expect("file type").is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).expect("copy file");
        }
    }
}

/// Checks no staging folder (`.NAME.partial-PID`) is left in `folder`.
pub fn assert_no_staging_folders(folder: &Path) {
    let left: Vec<String> = file_names(folder)
        .into_iter()
        .filter(|n| n.contains(".partial-"))
        .collect();
    assert!(left.is_empty(), "staging folders left: {left:?}");
}

/// The names of the entries of `folder`, sorted.
pub fn file_names(folder: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(folder)
        .unwrap_or_else(|e| panic!("{}: {e}", folder.display()))
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// A config under `dir` that maps a LeRobot input's `observation.state` and `action` only (its
/// cameras are not read).
pub fn state_and_action_config(dir: &Path) -> PathBuf {
    let config = dir.join("state-and-action.toml");
    std::fs::write(
        &config,
        "[features.\"observation.state\"]\narray = \"observation.state\"\n\
         [features.action]\narray = \"action\"\n",
    )
    .expect("config");
    config
}

/// `dpdata serve ARGS...` fed `input` on stdin until it closes: its replies, one JSON value per
/// line, after checking that it exited 0.
pub fn serve_replies(args: &[&str], input: &[&[u8]]) -> Vec<serde_json::Value> {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .arg("serve")
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn serve");
    let mut stdin = child.stdin.take().expect("stdin");
    for part in input {
        stdin.write_all(part).expect("write");
    }
    drop(stdin);
    let output = child.wait_with_output().expect("serve");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("reply is JSON"))
        .collect()
}
