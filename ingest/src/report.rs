//! What an ingest reports: per input, per dataset, and the inputs `--keep-going` left out.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::os::unix::fs::FileExt;
use std::path::Path;

use dpdata_schemas::dataset::DatasetReport;
use dpdata_schemas::lerobot::PreparedEpisode;
use serde::ser::{Error as _, SerializeSeq};
use serde::{Deserialize, Serialize, Serializer};

use crate::kind::SourceKind;
use crate::logs::{LogOutcome, LogReport};
use crate::{Error, Result};

/// An input `--keep-going` left out, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedInput {
    /// The path as given.
    pub path: String,
    /// The error that stopped it.
    pub error: String,
}

/// What ingest saw of one input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<LogReport>,
}

impl InputReport {
    /// The report of the log at `path` that gave `episodes`.
    pub fn of_log(
        path: &Path,
        kind: SourceKind,
        episodes: &[PreparedEpisode],
        outcome: LogOutcome,
    ) -> InputReport {
        InputReport {
            path: path.display().to_string(),
            kind,
            episodes: episodes.len(),
            frames: episodes.iter().map(|e| e.episode().length).sum(),
            warnings: outcome.warnings,
            truncated: outcome.truncated,
            log: Some(outcome.log),
        }
    }
}

/// The result of an ingest (also written to `dpdata/report.json`).
#[derive(Debug, Serialize)]
pub struct IngestReport {
    /// Per input.
    pub inputs: InputReports,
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

/// Every input's report, in input order, kept in an unnamed temporary file (a JSON line each) rather
/// than in memory: a folder of tens of thousands of logs has as many reports, each with its topics
/// and staleness. Serializes as the list of reports.
#[derive(Debug)]
pub struct InputReports {
    file: File,
    len: usize,
}

/// Appends reports to an [`InputReports`] as the inputs are written.
pub struct InputReportsWriter {
    out: BufWriter<File>,
    len: usize,
    episodes: usize,
    frames: usize,
}

impl InputReportsWriter {
    /// An empty list, in a new temporary file.
    pub fn new() -> Result<InputReportsWriter> {
        let file = tempfile::tempfile().map_err(Error::ReportSpill)?;
        Ok(InputReportsWriter {
            out: BufWriter::new(file),
            len: 0,
            episodes: 0,
            frames: 0,
        })
    }

    /// Appends the next input's report.
    pub fn push(&mut self, report: &InputReport) -> Result<()> {
        serde_json::to_writer(&mut self.out, report)
            .map_err(std::io::Error::from)
            .and_then(|()| self.out.write_all(b"\n"))
            .map_err(Error::ReportSpill)?;
        self.len += 1;
        self.episodes += report.episodes;
        self.frames += report.frames;
        Ok(())
    }

    /// Episodes over the reports pushed.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// Frames over the reports pushed.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The list, readable.
    pub fn finish(self) -> Result<InputReports> {
        let file = self
            .out
            .into_inner()
            .map_err(|e| Error::ReportSpill(e.into_error()))?;
        Ok(InputReports {
            file,
            len: self.len,
        })
    }
}

/// Reads a file from its start, whatever the position of other readers of it.
struct FromStart<'a> {
    file: &'a File,
    offset: u64,
}

impl Read for FromStart<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.file.read_at(buf, self.offset)?;
        self.offset += n as u64;
        Ok(n)
    }
}

impl InputReports {
    /// The reports in input order, read back one at a time.
    pub fn iter(&self) -> impl Iterator<Item = Result<InputReport>> + '_ {
        let lines = BufReader::new(FromStart {
            file: &self.file,
            offset: 0,
        })
        .lines();
        lines.map(|line| {
            line.and_then(|l| serde_json::from_str(&l).map_err(std::io::Error::from))
                .map_err(Error::ReportSpill)
        })
    }
}

impl Serialize for InputReports {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        let mut seq = serializer.serialize_seq(Some(self.len))?;
        for report in self.iter() {
            seq.serialize_element(&report.map_err(S::Error::custom)?)?;
        }
        seq.end()
    }
}

impl DatasetReport for IngestReport {
    fn set_chunk_rows(&mut self, rows: usize) {
        self.chunk_rows = rows;
    }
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
