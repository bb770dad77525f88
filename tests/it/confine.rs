//! Paths a dataset's metadata names stay inside the dataset: `../`, absolute paths, symlinks out,
//! `/dev/zero` and FIFOs are refused with the key named, within a time limit; a real Hugging Face
//! Hub cache (symlinks into `blobs/`) reads.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{make_input, python, run_python, s, ChildGuard};

/// Every refusal must come well within this: a read of a FIFO would block forever.
const LIMIT: Duration = Duration::from_secs(60);

/// `dpdata ARGS` with a deadline: its exit code and stderr, or a failed test if it outlives [`LIMIT`].
fn dpdata_within(args: &[&str]) -> (Option<i32>, String) {
    let mut child = ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_dpdata"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let start = Instant::now();
    loop {
        if let Some(status) = child.0.try_wait().expect("wait") {
            let mut stderr = String::new();
            std::io::Read::read_to_string(
                child.0.stderr.as_mut().expect("stderr piped"),
                &mut stderr,
            )
            .expect("read stderr");
            return (status.code(), stderr);
        }
        assert!(start.elapsed() < LIMIT, "dpdata {args:?} still running");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Ingests `input` expecting a refusal whose message says each of `expected`; nothing is written.
fn assert_refused(input: &Path, extra: &[&str], expected: &[&str]) {
    let out = input.with_file_name("out");
    let mut args = vec!["ingest", s(input), "--out", s(&out)];
    args.extend_from_slice(extra);
    let (code, stderr) = dpdata_within(&args);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for needle in expected {
        assert!(stderr.contains(needle), "lacks `{needle}`: {stderr}");
    }
    assert!(!out.exists(), "nothing written at {}", out.display());
}

/// Sets `key` of the dataset's `meta/info.json` to `value`.
fn set_info(root: &Path, key: &str, value: &str) {
    let path = root.join("meta/info.json");
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).expect("read info")).expect("info JSON");
    info[key] = serde_json::Value::String(value.to_string());
    std::fs::write(&path, serde_json::to_vec_pretty(&info).expect("JSON")).expect("write info");
}

/// A LeRobot input of `kind` in a folder of its own under a new temporary folder (the folder
/// around it is "outside").
fn input(test: &str, kind: &str) -> Option<(tempfile::TempDir, PathBuf)> {
    let python = python(test, &["pyarrow"])?;
    let dir = tempfile::tempdir().expect("tempdir");
    let root = make_input(&python, kind, dir.path());
    Some((dir, root))
}

const V21_DATA: &str = "data/chunk-000/episode_000000.parquet";

#[test]
fn a_data_path_that_climbs_out_is_refused() {
    let Some((dir, root)) = input("a_data_path_that_climbs_out_is_refused", "lerobot-v21") else {
        return;
    };
    std::fs::create_dir_all(dir.path().join("outside")).expect("mkdir");
    std::fs::copy(
        root.join(V21_DATA),
        dir.path().join("outside/secret.parquet"),
    )
    .expect("copy");
    set_info(&root, "data_path", "../outside/secret.parquet");
    assert_refused(
        &root,
        &[],
        &["`data_path`", "../outside/secret.parquet", "climbs out"],
    );
    let absolute = dir.path().join("outside/secret.parquet");
    set_info(&root, "data_path", s(&absolute));
    assert_refused(&root, &[], &["`data_path`", s(&absolute), "absolute"]);
}

#[test]
fn a_video_path_that_climbs_out_is_refused() {
    let Some((_dir, root)) = input("a_video_path_that_climbs_out_is_refused", "lerobot-v30") else {
        return;
    };
    set_info(
        &root,
        "video_path",
        "../videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
    );
    assert_refused(&root, &[], &["`video_path`", "climbs out"]);
}

#[test]
fn a_symlink_out_is_refused_unless_followed() {
    let Some((dir, root)) = input("a_symlink_out_is_refused_unless_followed", "lerobot-v21") else {
        return;
    };
    let outside = dir.path().join("secret.parquet");
    std::fs::rename(root.join(V21_DATA), &outside).expect("move out");
    std::os::unix::fs::symlink(&outside, root.join(V21_DATA)).expect("symlink");
    assert_refused(
        &root,
        &[],
        &["`data_path`", "episode_000000.parquet", "--follow-symlinks"],
    );
    let out = dir.path().join("followed");
    let (code, stderr) =
        dpdata_within(&["ingest", s(&root), "--out", s(&out), "--follow-symlinks"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(out.join("meta/info.json").is_file());
}

#[test]
fn devices_and_fifos_are_never_read() {
    let Some((dir, root)) = input("devices_and_fifos_are_never_read", "lerobot-v21") else {
        return;
    };
    let data = root.join(V21_DATA);
    std::fs::remove_file(&data).expect("remove");
    std::os::unix::fs::symlink("/dev/zero", &data).expect("symlink");
    // Followed or not, a device is refused.
    assert_refused(&root, &[], &["`data_path`", "/dev/zero"]);
    assert_refused(
        &root,
        &["--follow-symlinks"],
        &["`data_path`", "not a regular file"],
    );
    std::fs::remove_file(&data).expect("remove");
    let made = Command::new("mkfifo").arg(&data).status().expect("mkfifo");
    assert!(made.success());
    assert_refused(&root, &[], &["`data_path`", "not a regular file"]);
    // The metadata files themselves are checked too.
    let info = root.join("meta/info.json");
    std::fs::rename(&info, dir.path().join("info.json")).expect("move info");
    assert!(Command::new("mkfifo")
        .arg(&info)
        .status()
        .expect("mkfifo")
        .success());
    assert_refused(
        &root,
        &["--kind", "lerobot"],
        &["meta/info.json", "not a regular file"],
    );
}

#[test]
fn a_hub_cache_of_symlinks_into_blobs_reads() {
    let test = "a_hub_cache_of_symlinks_into_blobs_reads";
    let Some(python) = python(test, &["huggingface_hub", "pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let plain = make_input(&python, "lerobot-v30", dir.path());
    let cache = dir.path().join("hub");
    let snapshot = run_python(
        &python,
        "make_hub_cache.py",
        &[s(&plain), s(&cache), "someone/their-dataset"],
    );
    let snapshot = PathBuf::from(snapshot.trim());
    let from_cache = dir.path().join("from-cache");
    let from_plain = dir.path().join("from-plain");
    for (input, out) in [(&snapshot, &from_cache), (&plain, &from_plain)] {
        let (code, stderr) = dpdata_within(&["ingest", s(input), "--out", s(out)]);
        assert_eq!(code, Some(0), "{}: {stderr}", input.display());
    }
    let rows = |root: &Path| {
        std::fs::read(root.join("data/chunk-000/file-000.parquet")).expect("data file")
    };
    assert_eq!(rows(&from_cache), rows(&from_plain), "the same frames");
}

#[test]
fn a_zarr_chunk_linked_out_is_refused() {
    let test = "a_zarr_chunk_linked_out_is_refused";
    let Some(python) = python(test, &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let (store, config) = crate::common::zarr_input(&python, "zarr", dir.path());
    let array = store.join("data/action");
    let chunk = std::fs::read_dir(&array)
        .expect("list action")
        .map(|e| e.expect("entry").path())
        .find(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .expect("a chunk file");
    let outside = dir.path().join("elsewhere");
    std::fs::rename(&chunk, &outside).expect("move out");
    std::os::unix::fs::symlink(&outside, &chunk).expect("symlink");
    assert_refused(
        &store,
        &["--config", s(&config)],
        &["`zarr store`", "outside"],
    );
    // A FIFO in its place is refused by its kind in the listing, never opened.
    std::fs::remove_file(&chunk).expect("unlink");
    let made = Command::new("mkfifo").arg(&chunk).status().expect("mkfifo");
    assert!(made.success());
    assert_refused(
        &store,
        &["--config", s(&config)],
        &["`zarr store`", "not a regular file"],
    );
}
