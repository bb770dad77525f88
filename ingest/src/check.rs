//! `dpdata check`: what is wrong with a LeRobot v2.0/v2.1/v3.0 dataset, whoever wrote it. Every
//! problem found is reported (the check does not stop at the first), each a [`Finding`] with one
//! severity, one kind, and the file, episode and frame it is about.
//!
//! Checked: the metadata against the data (episode and frame totals, each episode's length, v3.0's
//! `dataset_from_index`/`to_index`), `frame_index` and `index` gaps and duplicates, timestamps
//! (each `1 / fps` after the one before, within LeRobot's tolerance), tasks referenced but not
//! listed, features missing from the data or of another shape than `info.json` declares, files
//! missing or unreadable (a data file's footer, a video file, an image frame's PNG or JPEG header
//! and size, and with `deep` its pixels), each video's duration against the episodes it holds (and
//! with `deep`, every frame decoded once and each episode frame's time found within the dataset's
//! tolerance), statistics against the values recomputed from the data, and a
//! version tag that disagrees with the layout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use dpdata_media::images;
use dpdata_media::video::{frame_times, probe};
use dpdata_schemas::arrow_util::{
    read_parquet_columns, read_parquet_footer, to_f64_values, to_i64_values,
};
use dpdata_schemas::episode::FeatureShape;
use dpdata_schemas::lerobot::info::{CodebaseVersion, FeatureInfo, DEFAULT_COLUMNS};
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::stats::VectorStats;
use rayon::prelude::*;
use serde::Serialize;

/// LeRobot's `tolerance_s` (how far two frames' timestamps may be from `1 / fps` apart).
pub const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;

/// How bad a finding is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    /// Training on the dataset as it is reads wrong or missing data.
    Error,
    /// Suspicious, but readers cope.
    Warning,
}

/// What a finding is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FindingKind {
    /// The metadata disagrees with the data (totals, lengths, index ranges).
    Metadata,
    /// `frame_index` or `index` has a gap or a duplicate.
    Index,
    /// A timestamp that goes back, or is off `frame_index / fps`.
    Timestamp,
    /// A task referenced but not listed.
    Task,
    /// A feature whose column is missing, or whose values do not fit the shape `info.json` declares.
    Feature,
    /// A file that is missing.
    MissingFile,
    /// A file that cannot be read (a parquet footer, a damaged page).
    UnreadableFile,
    /// `codebase_version` disagrees with the files.
    Version,
    /// Statistics (`meta/stats.json`, v2.1's `meta/episodes_stats.jsonl`) that differ from the
    /// values recomputed from the data beyond a tolerance.
    Stats,
    /// A video whose frames do not cover an episode's (its duration, or with `--deep` a frame not
    /// decoded within LeRobot's tolerance of its time).
    Video,
}

/// One problem.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// How bad it is.
    pub severity: Severity,
    /// What it is about.
    pub kind: FindingKind,
    /// The file, relative to the dataset root.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// The episode (`episode_index`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episode: Option<usize>,
    /// The frame (`frame_index`) within the episode.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame: Option<usize>,
    /// What is wrong.
    pub message: String,
}

/// Everything `check` found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// The dataset.
    pub dataset: String,
    /// Its `codebase_version`, when `meta/info.json` reads.
    pub version: Option<String>,
    /// Episodes its metadata lists.
    pub episodes: usize,
    /// Frames its metadata lists.
    pub frames: usize,
    /// Every problem, by file then episode then frame.
    pub findings: Vec<Finding>,
}

impl CheckReport {
    /// Findings of severity `severity`.
    pub fn count(&self, severity: Severity) -> usize {
        self.findings
            .iter()
            .filter(|f| f.severity == severity)
            .count()
    }
}

/// Builds findings about one file.
struct At {
    file: Option<String>,
}

impl At {
    fn error(
        &self,
        kind: FindingKind,
        episode: Option<usize>,
        frame: Option<usize>,
        message: String,
    ) -> Finding {
        Finding {
            severity: Severity::Error,
            kind,
            file: self.file.clone(),
            episode,
            frame,
            message,
        }
    }

    fn warning(&self, kind: FindingKind, message: String) -> Finding {
        Finding {
            severity: Severity::Warning,
            ..self.error(kind, None, None, message)
        }
    }
}

pub(crate) fn relative(root: &Path, path: &Path) -> String {
    path.strip_prefix(root)
        .unwrap_or(path)
        .display()
        .to_string()
}

/// Checks the dataset at `root`.
pub fn check(root: &Path, deep: bool) -> CheckReport {
    let mut report = CheckReport {
        dataset: root.display().to_string(),
        version: None,
        episodes: 0,
        frames: 0,
        findings: Vec::new(),
    };
    report.findings.extend(version_findings(root));
    let dataset = match LeRobotDataset::open(root) {
        Ok(dataset) => dataset,
        Err(_) if !report.findings.is_empty() => return report,
        Err(e) => {
            let kind = if root.join("meta/info.json").is_file() {
                FindingKind::Metadata
            } else {
                FindingKind::MissingFile
            };
            let at = At {
                file: Some("meta".into()),
            };
            report
                .findings
                .push(at.error(kind, None, None, e.to_string()));
            return report;
        }
    };
    report.version = Some(dataset.info.version.as_str().into());
    report.episodes = dataset.episodes.len();
    report.frames = dataset.total_frames();
    report.findings.extend(total_findings(&dataset));
    let (findings, stats) = file_findings(&dataset, deep);
    report.findings.extend(findings);
    report.findings.extend(stats_findings(&dataset, &stats));
    report.findings.extend(video_findings(&dataset, deep));
    report.findings.sort_by(|a, b| {
        (&a.file, a.episode, a.frame, a.kind).cmp(&(&b.file, b.episode, b.frame, b.kind))
    });
    report
}

/// A `codebase_version` that disagrees with the layout (a stale tag reads the wrong files), read
/// before the dataset is opened by its tag.
fn version_findings(root: &Path) -> Vec<Finding> {
    let tag = std::fs::read(root.join("meta/info.json"))
        .ok()
        .and_then(|bytes| serde_json::from_slice::<serde_json::Value>(&bytes).ok())
        .and_then(|info| info.get("codebase_version")?.as_str().map(str::to_string));
    let Some(tag) = tag else {
        return Vec::new();
    };
    let has_jsonl = root.join("meta/episodes.jsonl").is_file();
    let has_parquet = root.join("meta/episodes").is_dir();
    let wrong = match tag.as_str() {
        "v3.0" if has_jsonl => Some("meta/episodes.jsonl, a v2.x layout"),
        "v2.0" | "v2.1" if has_parquet && !has_jsonl => Some("meta/episodes/, a v3.0 layout"),
        _ => None,
    };
    let at = At {
        file: Some("meta/info.json".into()),
    };
    wrong
        .map(|what| {
            at.error(
                FindingKind::Version,
                None,
                None,
                format!("codebase_version {tag}, but the dataset has {what}"),
            )
        })
        .into_iter()
        .collect()
}

fn total_findings(dataset: &LeRobotDataset) -> Vec<Finding> {
    let at = At {
        file: Some("meta/info.json".into()),
    };
    let mut out = Vec::new();
    let (episodes, frames) = (dataset.episodes.len(), dataset.total_frames());
    if dataset.info.total_episodes != episodes {
        out.push(at.error(
            FindingKind::Metadata,
            None,
            None,
            format!(
                "total_episodes {} but the episode metadata lists {episodes}",
                dataset.info.total_episodes
            ),
        ));
    }
    if dataset.info.total_frames != frames {
        out.push(at.error(
            FindingKind::Metadata,
            None,
            None,
            format!(
                "total_frames {} but the episodes' lengths add up to {frames}",
                dataset.info.total_frames
            ),
        ));
    }
    let mut seen = BTreeMap::new();
    for entry in &dataset.episodes {
        *seen.entry(entry.index).or_insert(0) += 1;
    }
    for (index, count) in seen.iter().filter(|(_, c)| **c > 1) {
        out.push(at.error(
            FindingKind::Index,
            Some(*index),
            None,
            format!("episode {index} is listed {count} times"),
        ));
    }
    for entry in &dataset.episodes {
        for task in &entry.tasks {
            if !dataset.tasks.contains(task) {
                out.push(at.error(
                    FindingKind::Task,
                    Some(entry.index),
                    None,
                    format!("task {task:?} is not in meta/tasks"),
                ));
            }
        }
    }
    out
}

/// The features `info.json` declares against a data file of one row per `episode_index` entry:
/// each stored in the file (video features are not), a number feature holding `rows x` its
/// shape's values, an image feature a struct of bytes and path; and, from the same values, each
/// number feature's statistics by episode (a feature that does not fit is left out).
fn feature_findings(
    dataset: &LeRobotDataset,
    path: &Path,
    at: &At,
    batches: &[arrow::array::RecordBatch],
    episode_index: &[i64],
) -> (Vec<Finding>, EpisodeStats) {
    let rows = episode_index.len();
    let mut out = Vec::new();
    let mut stats = EpisodeStats::new();
    let (stored, numbers) = stored_features(dataset);
    let schema = match read_parquet_footer(path) {
        Ok(footer) => footer.schema().clone(),
        Err(e) => {
            out.push(at.error(FindingKind::UnreadableFile, None, None, e.to_string()));
            return (out, stats);
        }
    };
    for feature in stored {
        if schema.field_with_name(&feature.name).is_err() {
            out.push(at.error(
                FindingKind::Feature,
                None,
                None,
                format!(
                    "feature `{}` is declared in info.json but has no column",
                    feature.name
                ),
            ));
            continue;
        }
        if !numbers.contains(&feature.name.as_str()) {
            continue;
        }
        let width: usize = feature.shape.iter().product::<usize>().max(1);
        let mut count = 0usize;
        let mut whole = true;
        let mut per_episode: BTreeMap<usize, VectorStats> = BTreeMap::new();
        for batch in batches {
            let Some(column) = batch.column_by_name(&feature.name) else {
                continue;
            };
            match to_f64_values(column.as_ref(), &feature.name, path) {
                Ok(values) => {
                    whole &= values.len() == batch.num_rows() * width;
                    if whole {
                        let first = count / width;
                        for (k, values) in values.chunks_exact(width).enumerate() {
                            let episode = episode_index
                                .get(first + k)
                                .and_then(|e| usize::try_from(*e).ok());
                            let Some(episode) = episode else { continue };
                            per_episode
                                .entry(episode)
                                .or_insert_with(|| VectorStats::new(width))
                                .dims
                                .iter_mut()
                                .zip(values)
                                .for_each(|(d, v)| d.push(*v));
                        }
                    }
                    count += values.len();
                }
                Err(e) => {
                    out.push(at.error(FindingKind::Feature, None, None, e.to_string()));
                    count = rows * width;
                    whole = false;
                    break;
                }
            }
        }
        if whole && count == rows * width {
            for (episode, episode_stats) in per_episode {
                stats
                    .entry(episode)
                    .or_default()
                    .insert(feature.name.clone(), episode_stats);
            }
        }
        if count != rows * width {
            out.push(at.error(
                FindingKind::Feature,
                None,
                None,
                format!(
                    "feature `{}` holds {count} values for {rows} rows of shape {:?} ({} as \
                     info.json declares it)",
                    feature.name, feature.shape, feature.dtype
                ),
            ));
        }
    }
    (out, stats)
}

/// The features a data file stores (all but video and the default columns), and of those the
/// number features, whose values are read.
fn stored_features(dataset: &LeRobotDataset) -> (Vec<&FeatureInfo>, Vec<&str>) {
    let stored: Vec<&FeatureInfo> = dataset
        .info
        .features
        .iter()
        .filter(|f| f.dtype != "video" && !DEFAULT_COLUMNS.iter().any(|(n, _)| *n == f.name))
        .collect();
    let numbers = stored
        .iter()
        .filter(|f| !matches!(f.dtype.as_str(), "image" | "string" | "language"))
        .map(|f| f.name.as_str())
        .collect();
    (stored, numbers)
}

/// Statistics missing: LeRobot normalizes with them (dpdata computes its own, so a warning).
fn stats_findings(dataset: &LeRobotDataset, recomputed: &EpisodeStats) -> Vec<Finding> {
    let file = match dataset.info.version {
        CodebaseVersion::V21 => "meta/episodes_stats.jsonl",
        CodebaseVersion::V20 | CodebaseVersion::V30 => "meta/stats.json",
    };
    let at = At {
        file: Some(file.into()),
    };
    let path = dataset.root.join(file);
    if !path.is_file() {
        return vec![at.warning(
            FindingKind::MissingFile,
            format!(
                "no {file}: LeRobot normalizes with these statistics (dpdata computes its own)"
            ),
        )];
    }
    let unreadable = |e: String| vec![at.error(FindingKind::Stats, None, None, e)];
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) => return unreadable(e.to_string()),
    };
    let mut out = Vec::new();
    if dataset.info.version == CodebaseVersion::V21 {
        for (n, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
            let Ok(value) = serde_json::from_str::<serde_json::Value>(line) else {
                return unreadable(format!("line {} is not JSON", n + 1));
            };
            let episode = value["episode_index"].as_u64().map(|e| e as usize);
            let Some(ours) = episode.and_then(|e| recomputed.get(&e)) else {
                continue;
            };
            for (feature, stats) in ours {
                if let Some(drift) = drift(feature, stats, &value["stats"][feature]) {
                    out.push(at.error(FindingKind::Stats, episode, None, drift));
                }
            }
        }
        return out;
    }
    let Ok(stored) = serde_json::from_str::<serde_json::Value>(&text) else {
        return unreadable("not JSON".into());
    };
    let mut whole: BTreeMap<&String, VectorStats> = BTreeMap::new();
    for features in recomputed.values() {
        for (feature, stats) in features {
            match whole.get_mut(feature) {
                Some(all) => all.merge(stats),
                None => {
                    whole.insert(feature, stats.clone());
                }
            }
        }
    }
    for (feature, stats) in whole {
        if let Some(drift) = drift(feature, &stats, &stored[feature.as_str()]) {
            out.push(at.error(FindingKind::Stats, None, None, drift));
        }
    }
    out
}

/// Each episode's statistics of the number features, recomputed from the data.
type EpisodeStats = BTreeMap<usize, BTreeMap<String, VectorStats>>;

/// How far stored statistics may be from the recomputed: min and max to float32 rounding, the mean
/// to 1e-4 of its scale, the std to 1 % (LeRobot's `E[x^2] - E[x]^2` loses digits in float32).
fn drift(feature: &str, ours: &VectorStats, stored: &serde_json::Value) -> Option<String> {
    let summary = ours.summary();
    for (key, values) in [
        ("min", &summary.min),
        ("max", &summary.max),
        ("mean", &summary.mean),
        ("std", &summary.std),
    ] {
        let Some(theirs) = stored.get(key).and_then(serde_json::Value::as_array) else {
            continue;
        };
        let theirs: Vec<f64> = theirs.iter().flat_map(flatten_numbers).collect();
        if theirs.len() != values.len() {
            return Some(format!(
                "`{feature}` {key} has {} values, the data {}",
                theirs.len(),
                values.len()
            ));
        }
        for (dim, (a, b)) in values.iter().zip(&theirs).enumerate() {
            let (mean, std) = (summary.mean[dim].abs(), summary.std[dim]);
            let tolerance = match key {
                "min" | "max" => 1e-6 * (1.0 + a.abs()),
                "mean" => 1e-4 * (mean + std) + 1e-6,
                _ => 1e-2 * std + 1e-3 * mean + 1e-6,
            };
            if (a - b).abs() > tolerance {
                return Some(format!(
                    "`{feature}`[{dim}] {key} is {b} in the file, {a} in the data (tolerance \
                     {tolerance:.2e})"
                ));
            }
        }
    }
    None
}

/// The numbers of a JSON value, nested lists flattened.
fn flatten_numbers(value: &serde_json::Value) -> Vec<f64> {
    match value {
        serde_json::Value::Array(items) => items.iter().flat_map(flatten_numbers).collect(),
        other => other.as_f64().into_iter().collect(),
    }
}

/// The image features stored in the data files (PNG or JPEG bytes, or a path), each with its
/// `[height, width]`.
fn image_features(dataset: &LeRobotDataset) -> Vec<(&str, [u32; 2])> {
    dataset
        .spec
        .features
        .iter()
        .filter(|f| !dataset.videos.contains(&f.name))
        .filter_map(|f| match f.shape {
            FeatureShape::Image { height, width, .. } => Some((f.name.as_str(), [height, width])),
            FeatureShape::Vector { .. } => None,
        })
        .collect()
}

/// Each episode's first image frame that does not read: bytes that are not a PNG or JPEG, a
/// header of another size than `info.json` declares (a [`FindingKind::Feature`]), a path that
/// leaves the dataset or is missing, or with `deep` pixels that do not decode (each frame once,
/// the rows in parallel).
fn image_findings(
    dataset: &LeRobotDataset,
    at: &At,
    images: &[(&str, [u32; 2])],
    (batches, frames): (&[arrow::array::RecordBatch], &Frames),
    deep: bool,
) -> Vec<Finding> {
    let mut out = Vec::new();
    for &(name, [height, width]) in images {
        let mut cells: Vec<ImageCell> = Vec::new();
        for batch in batches {
            let Some(column) = batch.column_by_name(name) else {
                continue;
            };
            let Some(structs) = column.as_struct_opt() else {
                out.push(at.error(
                    FindingKind::Feature,
                    None,
                    None,
                    format!(
                        "image column `{name}` is {}, not struct<bytes, path>",
                        column.data_type()
                    ),
                ));
                break;
            };
            let bytes = structs
                .column_by_name("bytes")
                .and_then(|b| b.as_binary_opt::<i32>());
            let paths = structs
                .column_by_name("path")
                .and_then(|p| p.as_string_opt::<i32>());
            for row in 0..structs.len() {
                cells.push(match (bytes, paths) {
                    (Some(b), _) if b.is_valid(row) => ImageCell::Bytes(b.value(row)),
                    (_, Some(p)) if p.is_valid(row) => ImageCell::Path(p.value(row)),
                    _ => ImageCell::Missing,
                });
            }
        }
        let problems: Vec<Option<(FindingKind, String)>> = cells
            .par_iter()
            .map(|cell| image_problem(dataset, cell, (name, [height, width]), deep))
            .collect();
        let mut reported = std::collections::BTreeSet::new();
        for (row, problem) in problems.into_iter().enumerate() {
            let (Some((kind, message)), Some(&episode)) = (problem, frames.episode_index.get(row))
            else {
                continue;
            };
            if reported.insert(episode) {
                let frame = frames.frame_index.get(row).map(|f| (*f).max(0) as usize);
                out.push(at.error(kind, usize::try_from(episode).ok(), frame, message));
            }
        }
    }
    out
}

/// One row's image in a data file.
enum ImageCell<'a> {
    Bytes(&'a [u8]),
    Path(&'a str),
    Missing,
}

/// What is wrong with one image frame, if anything.
fn image_problem(
    dataset: &LeRobotDataset,
    cell: &ImageCell,
    (name, [height, width]): (&str, [u32; 2]),
    deep: bool,
) -> Option<(FindingKind, String)> {
    let unreadable = |why: String| Some((FindingKind::UnreadableFile, format!("`{name}`: {why}")));
    let read;
    let bytes: &[u8] = match cell {
        ImageCell::Bytes(bytes) => bytes,
        ImageCell::Path(relative) => {
            match dpdata_schemas::confine::join(&dataset.root, relative, &format!("{name}.path"))
                .map_err(|e| e.to_string())
                .and_then(|file| {
                    std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))
                }) {
                Ok(bytes) => {
                    read = bytes;
                    &read
                }
                Err(e) => return unreadable(e),
            }
        }
        ImageCell::Missing => return unreadable("neither bytes nor a path".into()),
    };
    match images::dimensions(bytes) {
        Err(e) => return unreadable(e.to_string()),
        Ok((w, h)) if (h, w) != (height, width) => {
            return Some((
                FindingKind::Feature,
                format!("`{name}` is a {h}x{w} image, info.json declares {height}x{width}"),
            ))
        }
        Ok(_) => {}
    }
    if deep {
        if let Err(e) = images::decode_at_most(bytes, name, [height, width]) {
            return unreadable(e.to_string());
        }
    }
    None
}

/// The per-frame columns every LeRobot data file holds.
struct Frames {
    episode_index: Vec<i64>,
    frame_index: Vec<i64>,
    index: Vec<i64>,
    timestamp: Vec<f64>,
    task_index: Option<Vec<i64>>,
}

/// The per-frame columns of the data file at `path`, and the batches read with them, which also
/// hold the `others` features (the numbers and images): the file's pages are read once.
fn read_frames(
    path: &Path,
    others: &[&str],
) -> dpdata_schemas::Result<(Frames, Vec<arrow::array::RecordBatch>)> {
    let mut columns = vec![
        "episode_index",
        "frame_index",
        "index",
        "timestamp",
        "task_index",
    ];
    columns.extend_from_slice(others);
    let batches = read_parquet_columns(path, &columns)?;
    let mut frames = Frames {
        episode_index: Vec::new(),
        frame_index: Vec::new(),
        index: Vec::new(),
        timestamp: Vec::new(),
        task_index: Some(Vec::new()),
    };
    for batch in &batches {
        let ints = |name: &str| {
            dpdata_schemas::arrow_util::column(batch, name, path)
                .and_then(|c| to_i64_values(c.as_ref(), name, path))
        };
        frames.episode_index.extend(ints("episode_index")?);
        frames.frame_index.extend(ints("frame_index")?);
        frames.index.extend(ints("index")?);
        let timestamps = dpdata_schemas::arrow_util::column(batch, "timestamp", path)?;
        frames
            .timestamp
            .extend(to_f64_values(timestamps.as_ref(), "timestamp", path)?);
        match (batch.column_by_name("task_index"), &mut frames.task_index) {
            (Some(_), Some(tasks)) => tasks.extend(ints("task_index")?),
            _ => frames.task_index = None,
        }
    }
    Ok((frames, batches))
}

/// The data and video files of every episode, each read once (the files in parallel).
fn file_findings(dataset: &LeRobotDataset, deep: bool) -> (Vec<Finding>, EpisodeStats) {
    let root = &dataset.root;
    let mut files: BTreeMap<&PathBuf, Vec<usize>> = BTreeMap::new();
    for (position, entry) in dataset.episodes.iter().enumerate() {
        files.entry(&entry.data_file).or_default().push(position);
    }
    // The global index of each episode's first frame, by position.
    let first_index: Vec<usize> = dataset
        .episodes
        .iter()
        .scan(0, |start, e| {
            let here = *start;
            *start += e.length;
            Some(here)
        })
        .collect();
    let read: Vec<(Vec<Finding>, EpisodeStats)> = files
        .par_iter()
        .map(|(path, positions)| data_file_findings(dataset, path, positions, &first_index, deep))
        .collect();
    let mut out = Vec::new();
    let mut stats = EpisodeStats::new();
    for (findings, file_stats) in read {
        out.extend(findings);
        stats.extend(file_stats);
    }
    let mut videos: BTreeMap<&PathBuf, Vec<usize>> = BTreeMap::new();
    for entry in &dataset.episodes {
        for segment in &entry.videos {
            videos.entry(&segment.file).or_default().push(entry.index);
        }
    }
    for (path, episodes) in videos {
        if !path.is_file() {
            let at = At {
                file: Some(relative(root, path)),
            };
            out.extend(episodes.iter().map(|&e| {
                at.error(
                    FindingKind::MissingFile,
                    Some(e),
                    None,
                    format!("video file {} is missing", relative(root, path)),
                )
            }));
        }
    }
    (out, stats)
}

/// One episode's frames in a video file: its index, the file time of its first frame, its length.
type Segment = (usize, f64, usize);

/// The findings of every video file that exists (a missing one is [`file_findings`]'): ffprobe
/// reads it and its duration covers each episode's frames; with `deep`, every frame is decoded
/// once (files in parallel) and each of the episodes' frame times is found within the dataset's
/// tolerance.
fn video_findings(dataset: &LeRobotDataset, deep: bool) -> Vec<Finding> {
    let mut files: BTreeMap<&PathBuf, Vec<Segment>> = BTreeMap::new();
    for entry in &dataset.episodes {
        for segment in &entry.videos {
            files.entry(&segment.file).or_default().push((
                entry.index,
                segment.from_s,
                entry.length,
            ));
        }
    }
    files
        .par_iter()
        .filter(|(path, _)| path.is_file())
        .flat_map_iter(|(path, segments)| video_file_findings(dataset, path, segments, deep))
        .collect()
}

fn video_file_findings(
    dataset: &LeRobotDataset,
    path: &Path,
    segments: &[Segment],
    deep: bool,
) -> Vec<Finding> {
    let at = At {
        file: Some(relative(&dataset.root, path)),
    };
    let unreadable = |message: String| -> Vec<Finding> {
        segments
            .iter()
            .map(|(e, ..)| at.error(FindingKind::UnreadableFile, Some(*e), None, message.clone()))
            .collect()
    };
    let info = match probe(path) {
        Ok(info) => info,
        Err(e) => return unreadable(e.to_string()),
    };
    let fps = f64::from(dataset.info.fps.max(1));
    let mut out = Vec::new();
    for &(episode, from_s, length) in segments {
        let end = from_s + length as f64 / fps;
        if end > info.duration_s + 0.5 / fps {
            // About the first frame that ends past the video's end.
            let covered = ((info.duration_s - from_s) * fps + 0.5).floor().max(0.0) as usize;
            out.push(at.error(
                FindingKind::Video,
                Some(episode),
                Some(covered.min(length)),
                format!(
                    "the episode's {length} frames run to {end:.3} s, the video is {:.3} s long",
                    info.duration_s
                ),
            ));
        }
    }
    if !deep || !out.is_empty() {
        return out;
    }
    let times = match decoded_times(path) {
        Ok(times) => times,
        Err(e) => return unreadable(format!("decoding every frame: {e}")),
    };
    let tolerance = dataset.video_tolerance_s;
    for &(episode, from_s, length) in segments {
        let missing: Vec<usize> = (0..length)
            .filter(|k| {
                let t = from_s + *k as f64 / fps;
                let next = times.partition_point(|x| *x < t);
                let near = |i: usize| times.get(i).is_some_and(|x| (x - t).abs() <= tolerance);
                !(near(next) || next.checked_sub(1).is_some_and(near))
            })
            .collect();
        if let Some(&first) = missing.first() {
            out.push(at.error(
                FindingKind::Video,
                Some(episode),
                Some(first),
                format!(
                    "{} of the episode's {length} frames are not decoded within {tolerance} s of \
                     their time (the first at {:.4} s)",
                    missing.len(),
                    from_s + first as f64 / fps
                ),
            ));
        }
    }
    out
}

/// The time of every frame of `path`, decoded once, sorted.
fn decoded_times(path: &Path) -> dpdata_schemas::Result<Vec<f64>> {
    let mut times = frame_times(path)?;
    times.sort_by(f64::total_cmp);
    Ok(times)
}

/// The findings of one data file holding the episodes at `positions`, whose first frames have the
/// global indices `first_index` (by position).
fn data_file_findings(
    dataset: &LeRobotDataset,
    path: &Path,
    positions: &[usize],
    first_index: &[usize],
    deep: bool,
) -> (Vec<Finding>, EpisodeStats) {
    let at = At {
        file: Some(relative(&dataset.root, path)),
    };
    let entries = positions.iter().map(|&p| &dataset.episodes[p]);
    if !path.is_file() {
        let missing = entries
            .map(|e| {
                at.error(
                    FindingKind::MissingFile,
                    Some(e.index),
                    None,
                    "data file is missing".into(),
                )
            })
            .collect();
        return (missing, EpisodeStats::new());
    }
    let images = image_features(dataset);
    let mut columns = stored_features(dataset).1;
    columns.extend(images.iter().map(|(name, _)| *name));
    let (frames, batches) = match read_frames(path, &columns) {
        Ok(read) => read,
        Err(e) => {
            let unreadable = entries
                .map(|entry| {
                    at.error(
                        FindingKind::UnreadableFile,
                        Some(entry.index),
                        None,
                        e.to_string(),
                    )
                })
                .collect();
            return (unreadable, EpisodeStats::new());
        }
    };
    let (mut out, stats) = feature_findings(dataset, path, &at, &batches, &frames.episode_index);
    out.extend(image_findings(
        dataset,
        &at,
        &images,
        (&batches, &frames),
        deep,
    ));
    // Each episode's rows in the file, in file order.
    let mut rows: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for (row, episode) in frames.episode_index.iter().enumerate() {
        rows.entry(*episode).or_default().push(row);
    }
    let fps = f64::from(dataset.info.fps.max(1));
    for &position in positions {
        let entry = &dataset.episodes[position];
        let mine = rows.remove(&(entry.index as i64)).unwrap_or_default();
        let e = Some(entry.index);
        if mine.len() != entry.length {
            // About the first frame one of the two does not hold.
            out.push(at.error(
                FindingKind::Metadata,
                e,
                Some(mine.len().min(entry.length)),
                format!(
                    "the metadata says {} frames, the data file holds {}",
                    entry.length,
                    mine.len()
                ),
            ));
        }
        for (k, &row) in mine.iter().enumerate() {
            let frame = frames.frame_index[row];
            if frame != k as i64 {
                out.push(at.error(
                    FindingKind::Index,
                    e,
                    Some(k),
                    format!("frame_index {frame} where {k} was expected (a gap or a duplicate)"),
                ));
                break;
            }
            let expected = (first_index[position] + k) as i64;
            if frames.index[row] != expected {
                out.push(at.error(
                    FindingKind::Index,
                    e,
                    Some(k),
                    format!(
                        "index {} where {expected} was expected (a gap or a duplicate)",
                        frames.index[row]
                    ),
                ));
                break;
            }
        }
        // LeRobot's check: consecutive timestamps 1 / fps apart, within its tolerance.
        let period = 1.0 / fps;
        for (k, pair) in mine.windows(2).enumerate() {
            let (t0, t1) = (frames.timestamp[pair[0]], frames.timestamp[pair[1]]);
            let step = t1 - t0;
            if step <= 0.0 || (step - period).abs() > TIMESTAMP_TOLERANCE_S {
                out.push(at.error(
                    FindingKind::Timestamp,
                    e,
                    Some(k + 1),
                    format!(
                        "timestamp {t1} s is {step:.6} s after the frame before, not 1 / {} s \
                         (tolerance {TIMESTAMP_TOLERANCE_S} s)",
                        dataset.info.fps
                    ),
                ));
                break;
            }
        }
        if let Some(tasks) = &frames.task_index {
            if let Some(&row) = mine.iter().find(|&&row| {
                usize::try_from(tasks[row]).map_or(true, |t| t >= dataset.tasks.len())
            }) {
                out.push(at.error(
                    FindingKind::Task,
                    e,
                    Some(frames.frame_index[row].max(0) as usize),
                    format!(
                        "task_index {} is outside the {} tasks of meta/tasks",
                        tasks[row],
                        dataset.tasks.len()
                    ),
                ));
            }
        }
    }
    for (episode, extra) in rows {
        out.push(at.error(
            FindingKind::Metadata,
            usize::try_from(episode).ok(),
            None,
            format!(
                "{} rows of episode {episode}, which the metadata does not place in this file",
                extra.len()
            ),
        ));
    }
    (out, stats)
}
