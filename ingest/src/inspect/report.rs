//! What `dpdata inspect` reports, one typed report per kind of input: serialized for `--json`,
//! displayed for the terminal.

use std::collections::BTreeMap;
use std::fmt::{self, Display, Formatter};

use dpdata_schemas::chunk::build::ObsPart;
use dpdata_schemas::chunk::table::ChunkStatsView;
use dpdata_schemas::config::{ActionRepr, NormalizeMode};
use serde::Serialize;
use serde_json::Value;

/// Any inspected input.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum Inspected {
    /// A LeRobot (or dpdata) dataset.
    Dataset(Box<DatasetReport>),
    /// One MCAP file.
    Mcap(McapReport),
    /// A folder of MCAP files.
    McapFolder(McapFolderReport),
    /// A ROS 1 or ROS 2 bag.
    Bag(BagReport),
    /// A diffusion_policy zarr buffer.
    Zarr(ZarrReport),
}

/// The smallest, mean and largest episode length.
#[derive(Debug, Serialize)]
pub struct Lengths {
    /// Shortest (none without episodes).
    pub min: Option<usize>,
    /// Longest.
    pub max: Option<usize>,
    /// Mean (0 without episodes).
    pub mean: f64,
}

impl Lengths {
    /// The summary of `lengths`.
    pub fn of(lengths: &[usize]) -> Lengths {
        let total: usize = lengths.iter().sum();
        Lengths {
            min: lengths.iter().min().copied(),
            max: lengths.iter().max().copied(),
            mean: if lengths.is_empty() {
                0.0
            } else {
                total as f64 / lengths.len() as f64
            },
        }
    }
}

/// One feature or array: name, dtype, shape (and per-dim names for vectors).
#[derive(Debug, Serialize)]
pub struct Column {
    /// Name.
    pub name: String,
    /// `float32`, `image`, or a zarr dtype.
    pub dtype: String,
    /// Shape.
    pub shape: Vec<u64>,
    /// Per-dim names (vectors).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub names: Option<Vec<String>>,
}

/// A dataset: LeRobot's metadata, and dpdata's chunks, stats, lineage and ingest report when present.
#[derive(Debug, Serialize)]
pub struct DatasetReport {
    /// Always true.
    pub ok: bool,
    /// The folder.
    pub path: String,
    /// `lerobot`, or `dpdata` with chunks.
    pub kind: &'static str,
    /// `v2.0`, `v2.1` or `v3.0`.
    pub codebase_version: &'static str,
    /// Frames per second.
    pub fps: u32,
    /// The robot type.
    pub robot_type: Option<String>,
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Episode lengths.
    pub episode_length: Lengths,
    /// Task strings by index.
    pub tasks: Vec<String>,
    /// The features read.
    pub features: Vec<Column>,
    /// Features declared but not read, and why.
    pub skipped_features: Vec<String>,
    /// The features stored as video: their streams, files and episode time ranges.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub videos: Vec<VideoReport>,
    /// The chunk table (dpdata datasets).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chunks: Option<ChunksSummary>,
    /// The chunk rows' stats.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stats: Option<ChunkStatsView>,
    /// Episodes per lineage kind, with their validation counts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lineage: Option<BTreeMap<String, BTreeMap<&'static str, usize>>>,
    /// `dpdata/report.json` as written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<Value>,
}

/// A video feature: the stream (as `ffprobe` reads the first file), its files and where each episode is.
#[derive(Debug, Serialize)]
pub struct VideoReport {
    /// The feature.
    pub feature: String,
    /// What decodes the first file: `libdav1d <version>` in the process, or `ffmpeg (why not
    /// in the process)`.
    pub decoder: String,
    /// Codec, pixel format, size and frame rate of the first file's stream.
    pub codec: String,
    /// Pixel format.
    pub pix_fmt: String,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Frames per second.
    pub fps: f64,
    /// Every file, in order.
    pub files: Vec<VideoFileRow>,
    /// Every episode's file and time range in it.
    pub episodes: Vec<VideoEpisodeRow>,
}

/// One video file.
#[derive(Debug, Serialize)]
pub struct VideoFileRow {
    /// Relative to the dataset root.
    pub path: String,
    /// Bytes.
    pub bytes: u64,
    /// Duration, seconds.
    pub duration_s: f64,
}

/// Where one episode's frames are.
#[derive(Debug, Serialize)]
pub struct VideoEpisodeRow {
    /// Episode index.
    pub episode: usize,
    /// The file, relative to the dataset root.
    pub file: String,
    /// Seconds into the file of its first frame.
    pub from_s: f64,
    /// `from_s` plus its length over fps.
    pub to_s: f64,
    /// Whether the file exists.
    pub exists: bool,
}

/// Episode rows a text report lists per video feature (JSON has all).
const VIDEO_EPISODES_SHOWN: usize = 10;

impl Display for VideoReport {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        let bytes: u64 = self.files.iter().map(|file| file.bytes).sum();
        writeln!(
            f,
            "    {}: {} {} {}x{} {:.3} fps, {} files, {:.1} MB, decoded by {}",
            self.feature,
            self.codec,
            self.pix_fmt,
            self.width,
            self.height,
            self.fps,
            self.files.len(),
            bytes as f64 / 1e6,
            self.decoder
        )?;
        for file in &self.files {
            writeln!(
                f,
                "      {}  {:.3} s  {} bytes",
                file.path, file.duration_s, file.bytes
            )?;
        }
        for e in self.episodes.iter().take(VIDEO_EPISODES_SHOWN) {
            writeln!(
                f,
                "      episode {}: {} {:.4}-{:.4} s{}",
                e.episode,
                e.file,
                e.from_s,
                e.to_s,
                if e.exists { "" } else { " (file missing)" }
            )?;
        }
        if self.episodes.len() > VIDEO_EPISODES_SHOWN {
            writeln!(
                f,
                "      ... {} more episodes (--json lists them)",
                self.episodes.len() - VIDEO_EPISODES_SHOWN
            )?;
        }
        Ok(())
    }
}

/// The chunk spec and normalizers of a dpdata dataset.
#[derive(Debug, Serialize)]
pub struct ChunksSummary {
    /// Chunk rows.
    pub rows: usize,
    /// To.
    pub obs_horizon: usize,
    /// Tp.
    pub pred_horizon: usize,
    /// Ta.
    pub action_horizon: usize,
    /// The observation's parts.
    pub obs_features: Vec<ObsPart>,
    /// Observation width per step.
    pub obs_dim: usize,
    /// Camera features.
    pub image_features: Vec<String>,
    /// The action feature.
    pub action_feature: String,
    /// Values per action step.
    pub action_dim: usize,
    /// How actions are represented.
    pub action: ActionRepr,
    /// The state actions are relative to.
    pub relative_to: String,
    /// The action dims encoded.
    pub action_dims: Vec<usize>,
    /// The state dims they are relative to.
    pub state_dims: Vec<usize>,
    /// Normalization of observations and actions.
    pub normalize: Normalize,
}

/// The normalization modes.
#[derive(Debug, Serialize)]
pub struct Normalize {
    /// Of observations.
    pub obs: NormalizeMode,
    /// Of actions.
    pub action: NormalizeMode,
}

/// One channel of a log.
#[derive(Debug, Serialize)]
pub struct ChannelRow {
    /// Topic.
    pub topic: String,
    /// MCAP channel id (MCAP files).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub channel_id: Option<u16>,
    /// `cdr`, `ros1`, `json`, ...
    pub message_encoding: String,
    /// The schema's name.
    pub schema: Option<String>,
    /// The schema's encoding (MCAP files).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schema_encoding: Option<Option<String>>,
    /// Messages read.
    pub messages: u64,
    /// Messages per second over the channel's span (MCAP files).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
    /// Whether dpdata can decode it.
    pub decodable: bool,
    /// Why not.
    pub not_decodable: Option<String>,
}

/// An attachment, without its bytes.
#[derive(Debug, Serialize)]
pub struct AttachmentRow {
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Bytes.
    pub size: usize,
}

/// A metadata record.
#[derive(Debug, Serialize)]
pub struct MetadataRow {
    /// Name.
    pub name: String,
    /// Key-values.
    pub metadata: BTreeMap<String, String>,
}

/// One MCAP file.
#[derive(Debug, Serialize)]
pub struct McapReport {
    /// Always true.
    pub ok: bool,
    /// The file.
    pub path: String,
    /// `mcap`.
    pub kind: &'static str,
    /// Messages.
    pub messages: u64,
    /// First log time, ns.
    pub start_ns: Option<u64>,
    /// Last log time, ns.
    pub end_ns: Option<u64>,
    /// Seconds between them.
    pub duration_s: f64,
    /// Channels.
    pub channels: Vec<ChannelRow>,
    /// Attachments.
    pub attachments: Vec<AttachmentRow>,
    /// Metadata records.
    pub metadata: Vec<MetadataRow>,
    /// Messages of undeclared channels.
    pub orphan_messages: u64,
    /// Whether the file ends early.
    pub truncated: bool,
    /// Why.
    pub truncation: Option<String>,
}

/// A folder of MCAP files.
#[derive(Debug, Serialize)]
pub struct McapFolderReport {
    /// Always true.
    pub ok: bool,
    /// The folder.
    pub path: String,
    /// `mcap_folder`.
    pub kind: &'static str,
    /// Messages over every file.
    pub messages: u64,
    /// Messages per topic over every file.
    pub topics: BTreeMap<String, u64>,
    /// Whether any file ends early.
    pub truncated: bool,
    /// Each file.
    pub files: Vec<McapReport>,
}

/// A ROS bag, read through rosbags.
#[derive(Debug, Serialize)]
pub struct BagReport {
    /// Always true.
    pub ok: bool,
    /// The bag.
    pub path: String,
    /// `bag` or `rosbag2`.
    pub kind: &'static str,
    /// How it was read.
    pub reader: String,
    /// Messages.
    pub messages: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Channels.
    pub channels: Vec<ChannelRow>,
    /// Count mismatches and the like.
    pub warnings: Vec<String>,
}

/// A zarr ReplayBuffer.
#[derive(Debug, Serialize)]
pub struct ZarrReport {
    /// Always true.
    pub ok: bool,
    /// The folder.
    pub path: String,
    /// `zarr`.
    pub kind: &'static str,
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Episode lengths.
    pub episode_length: Lengths,
    /// The data arrays.
    pub arrays: Vec<Column>,
}

/// A value's serde name (`relative`, `min_max`).
fn serde_name(value: &impl Serialize) -> String {
    match serde_json::to_value(value) {
        Ok(Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => "-".into(),
    }
}

fn joined<T: Display>(values: &[T], separator: &str) -> String {
    values
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(separator)
}

fn short(values: &[f64]) -> String {
    joined(
        &values.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>(),
        ", ",
    )
}

fn or_dash(value: Option<&str>) -> &str {
    value.unwrap_or("-")
}

fn or_null<T: Display>(value: Option<T>) -> String {
    value.map_or_else(|| "null".into(), |v| v.to_string())
}

impl Display for Inspected {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        match self {
            Inspected::Dataset(r) => r.fmt(f),
            Inspected::Mcap(r) => r.fmt(f),
            Inspected::McapFolder(r) => r.fmt(f),
            Inspected::Bag(r) => r.fmt(f),
            Inspected::Zarr(r) => r.fmt(f),
        }
    }
}

impl Display for ChannelRow {
    /// Topic, encoding, type, count (and rate when known), why it cannot be decoded.
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        let rate = self
            .rate_hz
            .map_or(String::new(), |hz| format!(" {hz:>8.2} Hz"));
        writeln!(
            f,
            "    {:<32} {:<6} {:<36} {:>7} msgs{rate}",
            self.topic,
            self.message_encoding,
            or_dash(self.schema.as_deref()),
            self.messages,
        )?;
        if let Some(why) = &self.not_decodable {
            writeln!(f, "      not decodable: {why}")?;
        }
        Ok(())
    }
}

impl Display for McapReport {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} ({})", self.path, self.kind)?;
        writeln!(
            f,
            "  {} messages over {:.3} s",
            self.messages, self.duration_s
        )?;
        for c in &self.channels {
            c.fmt(f)?;
        }
        for a in &self.attachments {
            writeln!(
                f,
                "  attachment {} ({}, {} bytes)",
                a.name, a.media_type, a.size
            )?;
        }
        for m in &self.metadata {
            let keys: Vec<&String> = m.metadata.keys().collect();
            writeln!(f, "  metadata {}: keys {keys:?}", m.name)?;
        }
        if let Some(why) = &self.truncation {
            writeln!(f, "  truncated: {why}")?;
        }
        Ok(())
    }
}

impl Display for McapFolderReport {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} ({})", self.path, self.kind)?;
        for file in &self.files {
            file.fmt(f)?;
        }
        writeln!(
            f,
            "total: {} messages in {} files",
            self.messages,
            self.files.len()
        )?;
        for (topic, count) in &self.topics {
            writeln!(f, "    {topic:<32} {count:>7} msgs")?;
        }
        Ok(())
    }
}

impl Display for BagReport {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} ({})", self.path, self.kind)?;
        writeln!(f, "  {} messages, read by {}", self.messages, self.reader)?;
        for c in &self.channels {
            c.fmt(f)?;
        }
        for w in &self.warnings {
            writeln!(f, "  {w}")?;
        }
        Ok(())
    }
}

/// Episodes, frames and the length summary, as one line.
fn episodes_line(
    f: &mut Formatter<'_>,
    episodes: usize,
    frames: usize,
    l: &Lengths,
) -> fmt::Result {
    writeln!(
        f,
        "  {episodes} episodes, {frames} frames (episode length min {} / mean {:.1} / max {})",
        or_null(l.min),
        l.mean,
        or_null(l.max)
    )
}

fn columns_lines(f: &mut Formatter<'_>, key: &str, columns: &[Column]) -> fmt::Result {
    writeln!(f, "  {key}:")?;
    for c in columns {
        writeln!(
            f,
            "    {:<28} {:<8} [{}]",
            c.name,
            c.dtype,
            joined(&c.shape, ", ")
        )?;
    }
    Ok(())
}

impl Display for ZarrReport {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} ({})", self.path, self.kind)?;
        episodes_line(f, self.episodes, self.frames, &self.episode_length)?;
        columns_lines(f, "arrays", &self.arrays)
    }
}

impl Display for DatasetReport {
    fn fmt(&self, f: &mut Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} ({})", self.path, self.kind)?;
        writeln!(
            f,
            "  LeRobot {}, {} fps, robot {}",
            self.codebase_version,
            self.fps,
            or_dash(self.robot_type.as_deref())
        )?;
        episodes_line(f, self.episodes, self.frames, &self.episode_length)?;
        if let Some(lineage) = self.lineage.as_ref().filter(|l| l.len() > 1) {
            let kinds: Vec<String> = lineage
                .iter()
                .map(|(kind, counts)| {
                    let count = |key: &str| counts.get(key).copied().unwrap_or(0);
                    let mut text = format!("{} {kind}", count("episodes"));
                    if kind != "original" {
                        text.push_str(&format!(
                            " ({} validated, {} failed, {} not checked)",
                            count("validated"),
                            count("failed_validation"),
                            count("not_validated")
                        ));
                    }
                    text
                })
                .collect();
            writeln!(f, "  lineage: {}", kinds.join(", "))?;
        }
        let tasks: Vec<String> = self.tasks.iter().map(|t| format!("{t:?}")).collect();
        writeln!(f, "  tasks: {}", tasks.join(", "))?;
        columns_lines(f, "features", &self.features)?;
        for skipped in &self.skipped_features {
            writeln!(f, "  skipped: {skipped}")?;
        }
        if !self.videos.is_empty() {
            writeln!(f, "  videos:")?;
            for video in &self.videos {
                video.fmt(f)?;
            }
        }
        if let Some(c) = &self.chunks {
            let obs: Vec<String> = c
                .obs_features
                .iter()
                .map(|p| format!("{:?}", p.name))
                .collect();
            writeln!(
                f,
                "  chunks: {} rows; To={} Tp={} Ta={}; obs [{}x{}] from {}; action [{}x{}] {} to {} dims {} <- state dims {}; normalize obs {} action {}",
                c.rows, c.obs_horizon, c.pred_horizon, c.action_horizon, c.obs_horizon, c.obs_dim,
                obs.join(", "), c.pred_horizon, c.action_dim, serde_name(&c.action), c.relative_to,
                joined(&c.action_dims, ", "), joined(&c.state_dims, ", "),
                serde_name(&c.normalize.obs), serde_name(&c.normalize.action)
            )?;
            if let Some(stats) = &self.stats {
                let s = &stats.action;
                writeln!(
                    f,
                    "  action stats (encoded): min [{}] max [{}] mean [{}]",
                    short(&s.min),
                    short(&s.max),
                    short(&s.mean)
                )?;
            }
        }
        Ok(())
    }
}
