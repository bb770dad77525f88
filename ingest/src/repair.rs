//! `dpdata check DATASET --repair --out DIR`: the largest consistent subset of a LeRobot dataset.
//! [`check`] names what is damaged; every episode an error is about (its own finding, or one on a
//! file its data or video lives in; statistics aside, which are recomputed) is left out, and the rest is ingested through the same
//! pipeline and writer as `dpdata ingest` (re-indexed, stats and chunks recomputed), with
//! `--keep-going` so that an episode that fails to read is left out too. The source is only read.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use dpdata_schemas::Config;
use serde::Serialize;

use crate::check::{check, relative, CheckReport, FindingKind, Severity};
use crate::{Error, IngestRequest, Result, SourceKind};

/// What to repair, and where to.
#[derive(Debug, Clone)]
pub struct RepairRequest {
    /// The LeRobot dataset (never written).
    pub source: PathBuf,
    /// The dataset to create.
    pub out: PathBuf,
    /// Replace an existing dataset at `out`.
    pub overwrite: bool,
    /// Decode every video frame in the check ([`check`]'s `deep`).
    pub deep: bool,
}

/// What became of one source episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Fate {
    /// Written whole, as `episode_index` `new_index` of the repaired dataset.
    Kept,
    /// Left out.
    Dropped,
}

/// One source episode in the repair.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeFate {
    /// Its `episode_index` in the source.
    pub episode: usize,
    /// Kept or dropped.
    pub fate: Fate,
    /// Its `episode_index` in the repaired dataset, when kept.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub new_index: Option<usize>,
    /// Why it was dropped: the findings about it.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub reasons: Vec<String>,
}

/// What a repair did.
#[derive(Debug, Clone, Serialize)]
pub struct RepairReport {
    /// What `check` found in the source.
    pub check: CheckReport,
    /// Every episode the source lists, in order.
    pub episodes: Vec<EpisodeFate>,
    /// Episodes written.
    pub kept: usize,
    /// Frames written.
    pub frames: usize,
    /// The repaired dataset.
    pub out: String,
}

/// The errors about each episode: its own, and those on a file it reads from.
fn damaged(dataset: &LeRobotDataset, report: &CheckReport) -> BTreeMap<usize, Vec<String>> {
    let relative = |path: &Path| relative(&dataset.root, path);
    let mut out: BTreeMap<usize, Vec<String>> = BTreeMap::new();
    // Statistics that drifted say nothing against the frames: the writer recomputes them.
    for finding in report
        .findings
        .iter()
        .filter(|f| f.severity == Severity::Error && f.kind != FindingKind::Stats)
    {
        let kind = serde_json::to_value(finding.kind)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        let reason = match &finding.file {
            Some(file) => format!("[{kind}] {file}: {}", finding.message),
            None => format!("[{kind}] {}", finding.message),
        };
        let about: Vec<usize> = match (finding.episode, &finding.file) {
            (Some(episode), _) => vec![episode],
            (None, Some(file)) => dataset
                .episodes
                .iter()
                .filter(|e| {
                    relative(&e.data_file) == *file
                        || e.videos.iter().any(|v| relative(&v.file) == *file)
                })
                .map(|e| e.index)
                .collect(),
            // A dataset-wide disagreement (totals, a version tag) is rewritten by the writer.
            (None, None) => Vec::new(),
        };
        for episode in about {
            out.entry(episode).or_default().push(reason.clone());
        }
    }
    out
}

/// Repairs `request.source` into `request.out` (see the module's doc).
pub fn repair(request: &RepairRequest) -> Result<RepairReport> {
    let report = check(&request.source, request.deep);
    let dataset = LeRobotDataset::open(&request.source).map_err(|e| {
        Error::input(
            &request.source,
            format!("cannot be repaired, its metadata does not read: {e}"),
        )
    })?;
    let damaged = damaged(&dataset, &report);
    let leave_out: BTreeSet<usize> = damaged.keys().copied().collect();
    if dataset
        .episodes
        .iter()
        .all(|e| leave_out.contains(&e.index))
    {
        return Err(Error::input(
            &request.source,
            format!(
                "no episode is whole ({} errors); nothing to repair",
                report.count(Severity::Error)
            ),
        ));
    }
    let ingest = crate::ingest(&IngestRequest {
        inputs: vec![request.source.clone()],
        kind: Some(SourceKind::Lerobot),
        config: Config::default(),
        out: request.out.clone(),
        overwrite: request.overwrite,
        keep_going: true,
        shard: None,
        leave_out,
    })?;
    let manifest = Manifest::read(&request.out.join("dpdata/manifest.json"))?;
    let written: BTreeMap<usize, usize> = manifest
        .episodes
        .iter()
        .map(|e| (e.origin.source_episode, e.episode_index))
        .collect();
    let episodes = dataset
        .episodes
        .iter()
        .map(|e| match (written.get(&e.index), damaged.get(&e.index)) {
            (Some(new), _) => EpisodeFate {
                episode: e.index,
                fate: Fate::Kept,
                new_index: Some(*new),
                reasons: Vec::new(),
            },
            (None, reasons) => EpisodeFate {
                episode: e.index,
                fate: Fate::Dropped,
                new_index: None,
                reasons: reasons.cloned().unwrap_or_else(|| {
                    vec!["its frames could not be read (see dpdata/report.json)".into()]
                }),
            },
        })
        .collect();
    Ok(RepairReport {
        check: report,
        episodes,
        kept: ingest.episodes,
        frames: ingest.frames,
        out: request.out.display().to_string(),
    })
}
