//! The output root of `dpdata rebuild`: its lock, the per-input state and cache, the builds, the
//! `current` link and the history. Every file is written aside and renamed into place, so a kill at
//! any moment leaves the last complete state.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// Another rebuild holds the root's lock: the CLI exits with code 75 (`EX_TEMPFAIL`).
#[derive(Debug)]
pub struct Busy {
    /// The root.
    pub root: PathBuf,
    /// What the holder wrote into the lock file (its pid and start time).
    pub holder: String,
}

impl std::fmt::Display for Busy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: another rebuild is running ({}); try again when it is done",
            self.root.display(),
            self.holder.trim()
        )
    }
}

impl std::error::Error for Busy {}

/// What is known of an input from an earlier rebuild, so an unchanged file is not read again.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Seen {
    /// Bytes.
    pub size: u64,
    /// Modification time, ns since the epoch.
    pub mtime_ns: u128,
    /// Its sha256 (of every file's relative path and content, for a folder).
    pub sha256: String,
}

/// The output root, locked for one rebuild.
pub struct Root {
    path: PathBuf,
    /// Held while the rebuild runs; the OS releases it when the process dies.
    _lock: File,
}

impl Root {
    /// Creates the root if needed and takes its lock, or says who holds it.
    pub fn lock(path: &Path) -> anyhow::Result<Root> {
        std::fs::create_dir_all(path)
            .with_context(|| format!("{}: cannot create the output root", path.display()))?;
        let lock_path = path.join("lock");
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&lock_path)
            .with_context(|| format!("{}", lock_path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                file.read_to_string(&mut holder).ok();
                return Err(Busy {
                    root: path.to_path_buf(),
                    holder,
                }
                .into());
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("{}: cannot lock", lock_path.display()))
            }
        }
        let started = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| {
                writeln!(
                    file,
                    "pid {}, started at unix time {started}",
                    std::process::id()
                )
            })
            .with_context(|| format!("{}", lock_path.display()))?;
        Ok(Root {
            path: path.to_path_buf(),
            _lock: file,
        })
    }

    /// The root folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Where the cached single-input dataset of `key` is.
    pub fn cache_entry(&self, key: &str) -> PathBuf {
        self.path.join("cache").join(key)
    }

    /// Where the error of a cached input that could not be ingested is.
    pub fn cache_error(&self, key: &str) -> PathBuf {
        self.path.join("cache").join(format!("{key}.error"))
    }

    /// The folder of build `id`.
    pub fn build(&self, id: &str) -> PathBuf {
        self.path.join("builds").join(id)
    }

    /// The report of build `id`.
    pub fn build_report(&self, id: &str) -> PathBuf {
        self.path.join("reports").join(format!("{id}.json"))
    }

    /// The builds there are, oldest first (`b000001`, `b000002`, ...).
    pub fn builds(&self) -> Vec<String> {
        let mut ids: Vec<String> = std::fs::read_dir(self.path.join("builds"))
            .map(|entries| {
                entries
                    .filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with('b') && n[1..].chars().all(|c| c.is_ascii_digit()))
                    .collect()
            })
            .unwrap_or_default();
        ids.sort();
        ids
    }

    /// The id the next build takes: one past the last build, report or history entry.
    pub fn next_id(&self) -> String {
        let number = |id: &str| id.trim_start_matches('b').parse::<u64>().ok();
        let reports = std::fs::read_dir(self.path.join("reports"))
            .map(|entries| {
                entries
                    .filter_map(|e| e.ok())
                    .filter_map(|e| {
                        let name = e.file_name().to_string_lossy().into_owned();
                        name.strip_suffix(".json").and_then(number)
                    })
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default();
        let last = self
            .builds()
            .iter()
            .filter_map(|b| number(b))
            .chain(reports)
            .max()
            .unwrap_or(0);
        format!("b{:06}", last + 1)
    }

    /// The build `current` points at.
    pub fn current(&self) -> Option<String> {
        let target = std::fs::read_link(self.path.join("current")).ok()?;
        target.file_name().map(|n| n.to_string_lossy().into_owned())
    }

    /// Points `current` at build `id`, atomically (a new link renamed over the old).
    pub fn set_current(&self, id: &str) -> anyhow::Result<()> {
        let staged = self.path.join(".current.new");
        let _ = std::fs::remove_file(&staged);
        std::os::unix::fs::symlink(Path::new("builds").join(id), &staged)
            .with_context(|| format!("{}", staged.display()))?;
        std::fs::rename(&staged, self.path.join("current"))
            .with_context(|| format!("{}: cannot swap `current`", self.path.display()))?;
        sync_folder(&self.path)
    }

    /// Removes the builds (and reports) beyond the last `keep`, never the current one.
    pub fn prune(&self, keep: usize) -> anyhow::Result<Vec<String>> {
        let current = self.current();
        let builds = self.builds();
        let old = builds.len().saturating_sub(keep);
        let mut removed = Vec::new();
        for id in builds.into_iter().take(old) {
            if Some(&id) == current.as_ref() {
                continue;
            }
            std::fs::remove_dir_all(self.build(&id))
                .with_context(|| format!("{}", self.build(&id).display()))?;
            removed.push(id);
        }
        Ok(removed)
    }

    /// What the last rebuild knew of each input.
    pub fn seen(&self) -> BTreeMap<String, Seen> {
        std::fs::read(self.path.join("inputs.json"))
            .ok()
            .and_then(|bytes| serde_json::from_slice(&bytes).ok())
            .unwrap_or_default()
    }

    /// Records what is known of each input now.
    pub fn save_seen(&self, seen: &BTreeMap<String, Seen>) -> anyhow::Result<()> {
        write_file(
            &self.path.join("inputs.json"),
            &serde_json::to_vec_pretty(seen)?,
        )
    }

    /// Appends one line to `history.jsonl`, synced.
    pub fn append_history(&self, line: &serde_json::Value) -> anyhow::Result<()> {
        let path = self.path.join("history.jsonl");
        let mut file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("{}", path.display()))?;
        writeln!(file, "{line}")
            .and_then(|()| file.sync_all())
            .with_context(|| format!("{}", path.display()))
    }
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it into place.
pub fn write_file(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let folder = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(folder).with_context(|| format!("{}", folder.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let staged = folder.join(format!(".{name}.partial-{}", std::process::id()));
    let mut file = File::create(&staged).with_context(|| format!("{}", staged.display()))?;
    file.write_all(bytes)
        .and_then(|()| file.sync_all())
        .with_context(|| format!("{}", staged.display()))?;
    std::fs::rename(&staged, path).with_context(|| format!("{}", path.display()))?;
    sync_folder(folder)
}

fn sync_folder(folder: &Path) -> anyhow::Result<()> {
    File::open(folder)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("{}: cannot sync", folder.display()))
}
