//! `dpdata check DATASET --repair --out DIR`: the largest consistent subset of a LeRobot dataset.
//! [`check`] names what is damaged; every episode an error is about (its own finding, or one on a
//! file its data or video lives in; statistics aside, which are recomputed) is left out, or with
//! `--keep-prefix` cut to its verified prefix (the frames before the first one an error is about,
//! when every error about the episode names a frame), and the rest is ingested through the same
//! pipeline and writer as `dpdata ingest` (re-indexed, stats and chunks recomputed), with
//! `--keep-going` so that an episode that fails to read is left out too. The source is only read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use dpdata_schemas::Config;
use serde::Serialize;

use crate::check::{check, relative, CheckReport, FindingKind, Severity};
use crate::{EpisodeSelection, Error, IngestRequest, Result, SourceKind};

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
    /// Keep the verified prefix of an episode cut short instead of dropping it.
    pub keep_prefix: bool,
}

/// What became of one source episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Fate {
    /// Written whole, as `episode_index` `new_index` of the repaired dataset.
    Kept,
    /// Its verified prefix written (`--keep-prefix`), as `new_index`.
    Cut,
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
    /// Its `episode_index` in the repaired dataset, when kept or cut.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub new_index: Option<usize>,
    /// The frames written of a cut episode (of its `length` in the source).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
    /// Why it was cut or dropped: the findings about it.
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

/// The errors about one episode: each finding's line for the report, and the first frame each is
/// about (`None`: the whole episode, or a file it reads from).
type Damage = Vec<(String, Option<usize>)>;

/// The errors about each episode: its own, and those on a file it reads from.
fn damaged(dataset: &LeRobotDataset, report: &CheckReport) -> BTreeMap<usize, Damage> {
    let relative = |path: &Path| relative(&dataset.root, path);
    let mut out: BTreeMap<usize, Damage> = BTreeMap::new();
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
        let place = match finding.frame {
            Some(frame) => format!(" (frame {frame})"),
            None => String::new(),
        };
        let reason = match &finding.file {
            Some(file) => format!("[{kind}] {file}{place}: {}", finding.message),
            None => format!("[{kind}]{place} {}", finding.message),
        };
        let about: Vec<(usize, Option<usize>)> = match (finding.episode, &finding.file) {
            (Some(episode), _) => vec![(episode, finding.frame)],
            (None, Some(file)) => dataset
                .episodes
                .iter()
                .filter(|e| {
                    relative(&e.data_file) == *file
                        || e.videos.iter().any(|v| relative(&v.file) == *file)
                })
                .map(|e| (e.index, None))
                .collect(),
            // A dataset-wide disagreement (totals, a version tag) is rewritten by the writer.
            (None, None) => Vec::new(),
        };
        for (episode, frame) in about {
            out.entry(episode)
                .or_default()
                .push((reason.clone(), frame));
        }
    }
    out
}

/// An episode's verified prefix: the frames before the first one an error is about, when every
/// error names a frame and at least one frame comes before them.
fn verified_prefix(damage: &Damage) -> Option<usize> {
    let first = damage
        .iter()
        .map(|(_, frame)| *frame)
        .collect::<Option<Vec<usize>>>()?
        .into_iter()
        .min()?;
    (first > 0).then_some(first)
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
    let mut selection = EpisodeSelection::default();
    for (&episode, damage) in &damaged {
        if let Some(frames) = verified_prefix(damage).filter(|_| request.keep_prefix) {
            selection.prefixes.insert(episode, frames);
        } else {
            selection.leave_out.insert(episode);
        }
    }
    if dataset
        .episodes
        .iter()
        .all(|e| selection.leave_out.contains(&e.index))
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
        selection: selection.clone(),
    })?;
    let manifest = Manifest::read(&request.out.join("dpdata/manifest.json"))?;
    let written: BTreeMap<usize, usize> = manifest
        .episodes
        .iter()
        .map(|e| (e.origin.source_episode, e.episode_index))
        .collect();
    let reasons = |episode: usize| -> Vec<String> {
        damaged
            .get(&episode)
            .map(|damage| damage.iter().map(|(reason, _)| reason.clone()).collect())
            .unwrap_or_default()
    };
    let episodes = dataset
        .episodes
        .iter()
        .map(|e| {
            let cut = selection.prefixes.get(&e.index).copied();
            match written.get(&e.index) {
                Some(new) => EpisodeFate {
                    episode: e.index,
                    fate: if cut.is_some() { Fate::Cut } else { Fate::Kept },
                    new_index: Some(*new),
                    frames: cut,
                    reasons: reasons(e.index),
                },
                None => EpisodeFate {
                    episode: e.index,
                    fate: Fate::Dropped,
                    new_index: None,
                    frames: None,
                    reasons: match reasons(e.index) {
                        found if !found.is_empty() && cut.is_none() => found,
                        _ => vec!["its frames could not be read (see dpdata/report.json)".into()],
                    },
                },
            }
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
