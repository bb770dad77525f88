//! `dpdata rebuild PIPELINE.toml`: an incremental, crash-safe rebuild of a dataset from a growing set
//! of inputs. Each input is ingested once into `ROOT/cache/<key>` (key: its path, sha256, the config's
//! hash and the dpdata version); a build merges the cached inputs in order (`dpdata merge`, which
//! gives the bytes one ingest of all of them gives), runs the augment config if the pipeline names
//! one, reads the result back, and only then points `ROOT/current` at it. A second rebuild of the
//! same root exits with code 75 while the first holds the lock.

mod pipeline;
mod root;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use dpdata_ingest::merge::{merge_parts, Part};
use dpdata_ingest::IngestRequest;
use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::config::hex;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::fingerprint;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use pipeline::Pipeline;
pub use root::Busy;
use root::{write_file, Root, Seen};

/// An input the build left out, and why (it is retried when it changes): the record ingest's
/// `--keep-going` makes.
pub use dpdata_ingest::SkippedInput;

/// One input of a build.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BuildInput {
    /// The path.
    pub path: String,
    /// Its sha256.
    pub sha256: String,
    /// Its cache key.
    pub key: String,
}

/// What a rebuild did (also `ROOT/reports/<id>.json` for a build).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RebuildReport {
    /// `built`, `unchanged` or `dry-run`.
    pub status: String,
    /// The build made (`built`) or the current one (`unchanged`).
    pub build: Option<String>,
    /// Inputs not in the current build.
    pub added: Vec<String>,
    /// Inputs whose content differs from the current build's.
    pub changed: Vec<String>,
    /// Inputs of the current build that are gone.
    pub removed: Vec<String>,
    /// Inputs read to hash them (new, or their size or modification time changed).
    pub read: Vec<String>,
    /// Inputs ingested (not in the cache); for a dry run, those that would be.
    pub ingested: Vec<String>,
    /// Inputs taken from the cache.
    pub cached: usize,
    /// Inputs left out, with their errors.
    pub skipped: Vec<SkippedInput>,
    /// Episodes in the build.
    pub episodes: usize,
    /// Frames in the build.
    pub frames: usize,
    /// Every input of the pipeline (those in `skipped` included), in order.
    pub inputs: Vec<BuildInput>,
    /// sha256 of the augment config, when there is one.
    pub augment_sha256: Option<String>,
    /// Builds removed beyond `keep`.
    pub pruned: Vec<String>,
    /// Wall time.
    pub seconds: f64,
}

/// How a pipeline's inputs differ from the current build's, by path and content.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct Diff {
    /// Paths not in the current build, in path order.
    added: Vec<String>,
    /// Paths in both whose sha256 differs, in path order.
    changed: Vec<String>,
    /// Paths of the current build that are gone, in path order.
    removed: Vec<String>,
}

impl Diff {
    /// The difference from the inputs `old` (the current build's) to `new`.
    fn between(old: &[BuildInput], new: &[BuildInput]) -> Diff {
        let by_path = |inputs: &[BuildInput]| -> BTreeMap<String, String> {
            inputs
                .iter()
                .map(|i| (i.path.clone(), i.sha256.clone()))
                .collect()
        };
        let (old, new) = (by_path(old), by_path(new));
        let mut diff = Diff::default();
        for (path, sha) in &new {
            match old.get(path) {
                None => diff.added.push(path.clone()),
                Some(before) if before != sha => diff.changed.push(path.clone()),
                Some(_) => {}
            }
        }
        diff.removed = old.into_keys().filter(|p| !new.contains_key(p)).collect();
        diff
    }
}

/// The cache key of input `path` with content `sha256` under the config of hash `config_hash`.
fn cache_key(path: &str, sha256: &str, config_hash: &str) -> String {
    let mut hasher = Sha256::new();
    for part in [path, sha256, config_hash, env!("CARGO_PKG_VERSION")] {
        hasher.update(part.as_bytes());
        hasher.update([0]);
    }
    hex(&hasher.finalize())[..32].to_string()
}

/// The size and modification time of a file (`None` for a folder: always hashed).
fn stat(path: &Path) -> Option<(u64, u128)> {
    let meta = std::fs::metadata(path).ok().filter(|m| m.is_file())?;
    let mtime = meta
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos();
    Some((meta.len(), mtime))
}

/// Runs the pipeline at `path` (or, with `dry_run`, says what it would do).
pub fn rebuild(path: &Path, dry_run: bool) -> anyhow::Result<RebuildReport> {
    let started = Instant::now();
    let pipeline = Pipeline::read(path)?;
    let root = Root::lock(&pipeline.root)?;
    let config = crate::requests::ingest_config(pipeline.config.as_deref())?;
    let config_hash = config.hash();
    let augment_sha256 = pipeline
        .augment
        .as_deref()
        .map(|a| fingerprint(a).map(|(_, sha)| sha))
        .transpose()?;

    // What each input is now; unchanged files (same size and time) are not read.
    let before = root.seen();
    let mut seen = BTreeMap::new();
    let mut inputs = Vec::new();
    let mut read = Vec::new();
    for input in pipeline.inputs()? {
        let name = input.display().to_string();
        let stat = stat(&input);
        let known = before
            .get(&name)
            .filter(|s| stat == Some((s.size, s.mtime_ns)))
            .map(|s| s.sha256.clone());
        let sha256 = match known {
            Some(sha) => sha,
            None => {
                read.push(name.clone());
                fingerprint(&input)?.1
            }
        };
        if let Some((size, mtime_ns)) = stat {
            let sha256 = sha256.clone();
            seen.insert(
                name.clone(),
                Seen {
                    size,
                    mtime_ns,
                    sha256,
                },
            );
        }
        let key = cache_key(&name, &sha256, &config_hash);
        inputs.push(BuildInput {
            path: name,
            sha256,
            key,
        });
    }

    let current = root.current();
    let previous: Option<RebuildReport> = current
        .as_ref()
        .and_then(|id| std::fs::read(root.build_report(id)).ok())
        .and_then(|bytes| serde_json::from_slice(&bytes).ok());
    let diff = Diff::between(
        previous.as_ref().map_or(&[][..], |p| p.inputs.as_slice()),
        &inputs,
    );
    let uncached: Vec<&BuildInput> = inputs
        .iter()
        .filter(|i| !root.cache_entry(&i.key).is_dir() && !root.cache_error(&i.key).is_file())
        .collect();
    let mut report = RebuildReport {
        status: String::new(),
        build: None,
        added: diff.added,
        changed: diff.changed,
        removed: diff.removed,
        read,
        ingested: uncached.iter().map(|i| i.path.clone()).collect(),
        cached: inputs.len() - uncached.len(),
        skipped: Vec::new(),
        episodes: 0,
        frames: 0,
        inputs: Vec::new(),
        augment_sha256,
        pruned: Vec::new(),
        seconds: 0.0,
    };
    if let Some(previous) = previous.as_ref().filter(|p| {
        p.inputs
            .iter()
            .map(|i| &i.key)
            .eq(inputs.iter().map(|i| &i.key))
            && p.augment_sha256 == report.augment_sha256
    }) {
        report.status = "unchanged".into();
        report.build = current;
        report.episodes = previous.episodes;
        report.frames = previous.frames;
        report.inputs = inputs;
        report.ingested.clear();
        if !dry_run {
            root.save_seen(&seen)?;
        }
        report.seconds = started.elapsed().as_secs_f64();
        return Ok(report);
    }
    if dry_run {
        report.status = "dry-run".into();
        report.inputs = inputs;
        report.seconds = started.elapsed().as_secs_f64();
        return Ok(report);
    }

    // Ingest what the cache lacks, each input on its own, on as many threads as there are cores
    // (most of a small input's ingest is writing and syncing its files). Plain threads, not the
    // rayon pool: an ingest waits on threads of its own that use the pool. An input that fails is
    // left out. Meanwhile the cached inputs are opened for the merge, which hides the ingests'
    // waits on the disk.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (failed, cached): (Vec<(&BuildInput, dpdata_ingest::Error)>, _) =
        std::thread::scope(|scope| {
            let workers: Vec<_> = (0..threads.min(uncached.len()))
                .map(|_| {
                    scope.spawn(|| {
                        let mut failed = Vec::new();
                        loop {
                            let at = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(input) = uncached.get(at) else {
                                return failed;
                            };
                            let request = IngestRequest {
                                inputs: vec![PathBuf::from(&input.path)],
                                kind: None,
                                config: config.clone(),
                                out: root.cache_entry(&input.key),
                                overwrite: true,
                                keep_going: false,
                                shard: None,
                                selection: Default::default(),
                            };
                            if let Err(error) = dpdata_ingest::ingest(&request) {
                                failed.push((*input, error));
                            }
                        }
                    })
                })
                .collect();
            let ingesting: BTreeSet<&str> = uncached.iter().map(|i| i.key.as_str()).collect();
            let cached: BTreeMap<&str, dpdata_ingest::Result<Part>> = inputs
                .par_iter()
                .filter(|i| {
                    !ingesting.contains(i.key.as_str()) && !root.cache_error(&i.key).is_file()
                })
                .map(|i| (i.key.as_str(), Part::open(&root.cache_entry(&i.key))))
                .collect();
            let mut failed: Vec<_> = workers
                .into_iter()
                .flat_map(|w| w.join().unwrap_or_default())
                .collect();
            failed.sort_by_key(|(input, _)| input.path.clone());
            (failed, cached)
        });
    for (input, error) in failed {
        let skipped = SkippedInput {
            path: input.path.clone(),
            error: error.to_string(),
        };
        write_file(
            &root.cache_error(&input.key),
            &serde_json::to_vec(&skipped)?,
        )?;
    }
    let mut kept = Vec::new();
    for input in &inputs {
        let error = root.cache_error(&input.key);
        match std::fs::read(&error) {
            Ok(bytes) => report.skipped.push(
                serde_json::from_slice(&bytes).with_context(|| format!("{}", error.display()))?,
            ),
            Err(_) => kept.push(input),
        }
    }
    // The inputs just ingested are opened now.
    let mut opened = cached;
    let fresh: Vec<_> = kept
        .par_iter()
        .filter(|i| !opened.contains_key(i.key.as_str()))
        .map(|i| (i.key.as_str(), Part::open(&root.cache_entry(&i.key))))
        .collect();
    opened.extend(fresh);
    let parts = kept
        .iter()
        .filter_map(|i| opened.remove(i.key.as_str()))
        .collect::<dpdata_ingest::Result<Vec<_>>>()?;
    report.inputs = inputs.clone();
    if parts.is_empty() {
        anyhow::bail!(
            "{}: no input could be ingested ({} skipped)",
            pipeline.file.display(),
            report.skipped.len()
        );
    }

    let id = root.next_id();
    let build = root.build(&id);
    let merged = match &pipeline.augment {
        None => build.clone(),
        Some(_) => root.path().join("work").join(&id),
    };
    let written = merge_parts(parts, &merged, true)?;
    (report.episodes, report.frames) = (written.episodes, written.frames);
    if let Some(augment) = &pipeline.augment {
        let request = crate::requests::augment_request(&merged, &build, augment, true)?;
        let augmented = dpdata_augment::augment(&request)?;
        (report.episodes, report.frames) = (augmented.episodes, augmented.frames);
        std::fs::remove_dir_all(&merged).with_context(|| format!("{}", merged.display()))?;
    }
    if let Err(error) = validate(&build, report.episodes) {
        // Not swapped in: `current` stays on the last good build.
        let _ = std::fs::remove_dir_all(&build);
        root.append_history(&serde_json::json!({
            "build": id,
            "status": "failed",
            "error": format!("{error:#}"),
        }))?;
        return Err(error.context(format!("build {id} was not swapped in")));
    }
    report.status = "built".into();
    report.build = Some(id.clone());
    report.seconds = started.elapsed().as_secs_f64();
    write_file(
        &root.build_report(&id),
        &serde_json::to_vec_pretty(&report)?,
    )?;
    root.set_current(&id)?;
    root.append_history(&serde_json::json!({
        "build": id,
        "status": "built",
        "time": std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0),
        "added": report.added,
        "changed": report.changed,
        "removed": report.removed,
        "ingested": report.ingested.len(),
        "cached": report.cached,
        "skipped": report.skipped,
        "episodes": report.episodes,
        "frames": report.frames,
        "seconds": report.seconds,
    }))?;
    report.pruned = root.prune(pipeline.keep)?;
    prune_cache(&root, &inputs)?;
    root.save_seen(&seen)?;
    Ok(report)
}

/// A build is good when it reads back: its episodes, every frame of them, and its chunk table.
fn validate(build: &Path, episodes: usize) -> anyhow::Result<()> {
    let dataset = LeRobotDataset::open(build)?;
    let mut read = 0;
    dataset.read_episodes(0, |_| -> dpdata_schemas::Result<()> {
        read += 1;
        Ok(())
    })?;
    ChunksFile::read(&build.join("dpdata/chunks.json"))?;
    anyhow::ensure!(
        read == episodes,
        "{}: the build reads back {read} episodes, not {episodes}",
        build.display()
    );
    Ok(())
}

/// Removes the cache entries no input of this build uses (and what a killed ingest left).
fn prune_cache(root: &Root, inputs: &[BuildInput]) -> anyhow::Result<()> {
    let keys: BTreeSet<&str> = inputs.iter().map(|i| i.key.as_str()).collect();
    let folder = root.path().join("cache");
    let Ok(entries) = std::fs::read_dir(&folder) else {
        return Ok(());
    };
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name().to_string_lossy().into_owned();
        let key = name.strip_suffix(".error").unwrap_or(&name);
        if keys.contains(key) {
            continue;
        }
        let path = entry.path();
        if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        }
        .with_context(|| format!("{}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(path: &str, sha256: &str) -> BuildInput {
        BuildInput {
            path: path.into(),
            sha256: sha256.into(),
            key: cache_key(path, sha256, "config"),
        }
    }

    #[test]
    fn a_diff_finds_added_changed_and_removed_inputs_in_path_order() {
        let old = [
            input("b.mcap", "1"),
            input("a.mcap", "2"),
            input("c.mcap", "3"),
        ];
        let new = [
            input("d.mcap", "4"),
            input("a.mcap", "2"),
            input("c.mcap", "9"),
        ];
        let diff = Diff::between(&old, &new);
        assert_eq!(diff.added, ["d.mcap"]);
        assert_eq!(diff.changed, ["c.mcap"]);
        assert_eq!(diff.removed, ["b.mcap"]);
        // Nothing differs from itself, and the first build adds everything in path order.
        assert_eq!(Diff::between(&new, &new), Diff::default());
        let first = Diff::between(&[], &old);
        assert_eq!(first.added, ["a.mcap", "b.mcap", "c.mcap"]);
        assert!(first.changed.is_empty() && first.removed.is_empty());
    }

    #[test]
    fn a_cache_key_changes_with_path_content_and_config_only() {
        let key = cache_key("a.mcap", "sha", "config");
        assert_eq!(key.len(), 32);
        assert_eq!(key, cache_key("a.mcap", "sha", "config"));
        assert_ne!(key, cache_key("b.mcap", "sha", "config"));
        assert_ne!(key, cache_key("a.mcap", "other", "config"));
        assert_ne!(key, cache_key("a.mcap", "sha", "other"));
        // The parts are separated, so moving a character between them is another key.
        assert_ne!(cache_key("ab", "c", "d"), cache_key("a", "bc", "d"));
    }
}
