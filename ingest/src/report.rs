//! What an ingest reports: per input, per dataset, and the inputs `--keep-going` left out.

use std::path::Path;

use serde::Serialize;

use crate::kind::SourceKind;
use crate::logs::LogReport;
use crate::Error;

/// An input `--keep-going` left out, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SkippedInput {
    /// The path as given.
    pub path: String,
    /// The error that stopped it.
    pub error: String,
}

/// What ingest saw of one input.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InputReport {
    /// The path as given.
    pub path: String,
    /// Its kind.
    pub kind: SourceKind,
    /// Episodes taken from it.
    pub episodes: usize,
    /// Frames taken from it.
    pub frames: usize,
    /// Things skipped or worth knowing.
    pub warnings: Vec<String>,
    /// Whether the input ended early (a cut or damaged log): what was complete was ingested.
    pub truncated: bool,
    /// Logs: per topic counts and synchronization.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log: Option<LogReport>,
}

/// The result of an ingest (also written to `dpdata/report.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IngestReport {
    /// Per input.
    pub inputs: Vec<InputReport>,
    /// Episodes in the dataset.
    pub episodes: usize,
    /// Frames in the dataset.
    pub frames: usize,
    /// Training chunk rows.
    pub chunk_rows: usize,
    /// Inputs left out by `--keep-going`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<SkippedInput>,
}

impl SkippedInput {
    /// `path` left out because of `error`.
    pub fn new(path: &Path, error: &Error) -> SkippedInput {
        SkippedInput {
            path: path.display().to_string(),
            error: error.to_string(),
        }
    }
}

/// The skipped inputs in one line, for an error that has nothing left to ingest.
pub fn describe_skipped(skipped: &[SkippedInput]) -> String {
    skipped
        .iter()
        .map(|s| s.error.as_str())
        .collect::<Vec<_>>()
        .join("; ")
}
