//! What `dpdata inspect` shows: a dataset's episodes, features, chunk spec and stats, or what ingest
//! would see of an input, as a typed report ([`report`]) that prints as text (`Display`) or JSON
//! (`Serialize`).

pub mod report;

use std::collections::BTreeMap;
use std::path::Path;

use crate::source::mcap;
use crate::source::zarr::ZarrSource;
use crate::{Error, Result, SourceKind};
use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use dpdata_schemas::FeatureShape;

pub use report::Inspected;
use report::{
    AttachmentRow, BagReport, ChannelRow, ChunksSummary, Column, DatasetReport, Lengths,
    McapFolderReport, McapReport, MetadataRow, Normalize, VideoEpisodeRow, VideoFileRow,
    VideoReport, ZarrReport,
};

/// Describes `path`: a dataset's episodes, features, chunk spec and stats, or what ingest would see
/// of an input (a zarr buffer, an MCAP file or a folder of them, a ROS bag).
pub fn inspect(path: &Path) -> Result<Inspected> {
    let logs = match path.is_dir() && SourceKind::detect(path).is_err() {
        true => crate::logs::files_in(path)?,
        false => None,
    };
    Ok(match logs {
        Some(files) => Inspected::McapFolder(describe_mcap_folder(path, &files)?),
        None => match SourceKind::detect(path)? {
            SourceKind::Lerobot => Inspected::Dataset(Box::new(describe_dataset(path)?)),
            SourceKind::Zarr => Inspected::Zarr(describe_zarr(path)?),
            SourceKind::Mcap => Inspected::Mcap(describe_mcap(path)?),
            kind @ (SourceKind::Bag | SourceKind::Rosbag2) => {
                Inspected::Bag(describe_bag(path, kind)?)
            }
        },
    })
}

fn describe_dataset(path: &Path) -> Result<DatasetReport> {
    let dataset = LeRobotDataset::open(path)?;
    let features = dataset
        .spec
        .features
        .iter()
        .map(|f| match &f.shape {
            FeatureShape::Vector { dim } => Column {
                name: f.name.clone(),
                dtype: "float32".into(),
                shape: vec![*dim as u64],
                names: f.names.clone(),
            },
            FeatureShape::Image {
                height,
                width,
                channels,
            } => Column {
                name: f.name.clone(),
                dtype: if dataset.videos.contains(&f.name) {
                    "video"
                } else {
                    "image"
                }
                .into(),
                shape: vec![u64::from(*height), u64::from(*width), u64::from(*channels)],
                names: None,
            },
        })
        .collect();
    let lengths: Vec<usize> = dataset.episodes.iter().map(|e| e.length).collect();
    let mut report = DatasetReport {
        ok: true,
        path: path.display().to_string(),
        kind: "lerobot",
        codebase_version: dataset.info.version.as_str(),
        fps: dataset.info.fps,
        robot_type: dataset.info.robot_type.clone(),
        episodes: dataset.episodes.len(),
        frames: dataset.total_frames(),
        episode_length: Lengths::of(&lengths),
        tasks: dataset.tasks.clone(),
        features,
        skipped_features: dataset.skipped.clone(),
        videos: describe_videos(&dataset)?,
        chunks: None,
        stats: None,
        lineage: None,
        report: None,
    };
    let chunks_path = path.join("dpdata/chunks.json");
    if chunks_path.is_file() {
        let chunks = ChunksFile::read(&chunks_path)?;
        let spec = chunks.spec;
        report.kind = "dpdata";
        report.chunks = Some(ChunksSummary {
            rows: chunks.rows,
            obs_horizon: spec.obs_horizon,
            pred_horizon: spec.pred_horizon,
            action_horizon: spec.action_horizon,
            obs_features: spec.obs_features,
            obs_dim: spec.obs_dim,
            image_features: spec.image_features,
            action_feature: spec.action_feature,
            action_dim: spec.codec.action_dim,
            action: spec.codec.representation,
            relative_to: spec.state_feature,
            action_dims: spec.codec.action_dims,
            state_dims: spec.codec.state_dims,
            normalize: Normalize {
                obs: chunks.normalizers.obs.mode,
                action: chunks.normalizers.action.mode,
            },
        });
        report.stats = Some(chunks.stats);
        if let Ok(manifest) = Manifest::of_dataset(path) {
            let mut lineage: BTreeMap<String, BTreeMap<&'static str, usize>> = BTreeMap::new();
            for episode in &manifest.episodes {
                let counts = lineage.entry(episode.lineage.kind.clone()).or_default();
                *counts.entry("episodes").or_default() += 1;
                let verdict = match episode.lineage.validated {
                    Some(true) => "validated",
                    Some(false) => "failed_validation",
                    None => "not_validated",
                };
                *counts.entry(verdict).or_default() += 1;
            }
            report.lineage = Some(lineage);
        }
        if let Ok(bytes) = std::fs::read(path.join("dpdata/report.json")) {
            report.report = Some(serde_json::from_slice(&bytes).unwrap_or_default());
        }
    }
    Ok(report)
}

/// Each video feature's stream, files (probed) and episode ranges.
fn describe_videos(dataset: &LeRobotDataset) -> Result<Vec<VideoReport>> {
    let relative = |file: &Path| {
        file.strip_prefix(&dataset.root)
            .unwrap_or(file)
            .display()
            .to_string()
    };
    let mut reports = Vec::new();
    for (v, feature) in dataset.videos.iter().enumerate() {
        let mut files: Vec<&Path> = Vec::new();
        let mut episodes = Vec::new();
        for entry in &dataset.episodes {
            let Some(segment) = entry.videos.get(v) else {
                continue;
            };
            if !files.contains(&segment.file.as_path()) {
                files.push(&segment.file);
            }
            episodes.push(VideoEpisodeRow {
                episode: entry.index,
                file: relative(&segment.file),
                from_s: segment.from_s,
                to_s: segment.from_s + entry.length as f64 / f64::from(dataset.info.fps),
                exists: segment.file.is_file(),
            });
        }
        let probed: Vec<(&Path, dpdata_media::video::VideoInfo)> = files
            .iter()
            .filter(|f| f.is_file())
            .map(|f| Ok((*f, dpdata_media::video::probe(f)?)))
            .collect::<Result<_>>()?;
        let Some((_, first)) = probed.first() else {
            return Err(Error::input(
                &dataset.root,
                format!("none of the files of video feature `{feature}` exists"),
            ));
        };
        let (first_file, _) = probed[0];
        let (_, decoder) = dpdata_media::video::decoder_for(first_file, first.width, first.height)?;
        reports.push(VideoReport {
            feature: feature.clone(),
            decoder,
            codec: first.codec.clone(),
            pix_fmt: first.pix_fmt.clone(),
            width: first.width,
            height: first.height,
            fps: first.fps,
            files: probed
                .iter()
                .map(|(file, info)| VideoFileRow {
                    path: relative(file),
                    bytes: info.bytes,
                    duration_s: info.duration_s,
                })
                .collect(),
            episodes,
        });
    }
    Ok(reports)
}

fn describe_mcap(path: &Path) -> Result<McapReport> {
    let (scan, topics) = mcap::summarize(path)?;
    let seconds = |ns: u64| ns as f64 * 1e-9;
    let first = topics.values().map(|t| t.first_ns).min();
    let last = topics.values().map(|t| t.last_ns).max();
    let channels = scan
        .channels
        .values()
        .map(|c| {
            let t = topics.get(&c.id).cloned().unwrap_or_default();
            let span = seconds(t.last_ns.saturating_sub(t.first_ns));
            let codec = c.codec();
            ChannelRow {
                topic: c.topic.clone(),
                channel_id: Some(c.id),
                message_encoding: c.message_encoding.clone(),
                schema: c.schema.as_ref().map(|s| s.name.clone()),
                schema_encoding: Some(c.schema.as_ref().map(|s| s.encoding.clone())),
                messages: t.messages,
                rate_hz: Some(if t.messages > 1 && span > 0.0 {
                    (t.messages - 1) as f64 / span
                } else {
                    0.0
                }),
                decodable: codec.is_ok(),
                not_decodable: codec.err().map(|e| e.to_string()),
            }
        })
        .collect();
    Ok(McapReport {
        ok: true,
        path: path.display().to_string(),
        kind: "mcap",
        messages: topics.values().map(|t| t.messages).sum(),
        start_ns: first,
        end_ns: last,
        duration_s: match (first, last) {
            (Some(a), Some(b)) => seconds(b - a),
            _ => 0.0,
        },
        channels,
        attachments: scan
            .attachments
            .iter()
            .map(|a| AttachmentRow {
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                log_time_ns: a.log_time_ns,
                size: a.size,
            })
            .collect(),
        metadata: scan
            .metadata
            .iter()
            .map(|(name, values)| MetadataRow {
                name: name.clone(),
                metadata: values.clone(),
            })
            .collect(),
        orphan_messages: scan.orphan_messages,
        truncated: scan.truncated.is_some(),
        truncation: scan.truncated,
    })
}

/// A ROS bag read through rosbags: per topic the messages yielded, per channel its decoder.
fn describe_bag(path: &Path, kind: SourceKind) -> Result<BagReport> {
    let mut topics: BTreeMap<String, u64> = BTreeMap::new();
    let read = crate::logs::read_messages(path, kind, &mut |channel, _| {
        *topics.entry(channel.topic.clone()).or_default() += 1;
    })?;
    let channels = read
        .channels
        .values()
        .map(|c| {
            let codec = c.codec();
            ChannelRow {
                topic: c.topic.clone(),
                channel_id: None,
                message_encoding: c.message_encoding.clone(),
                schema: c.schema.as_ref().map(|s| s.name.clone()),
                schema_encoding: None,
                messages: topics.get(&c.topic).copied().unwrap_or(0),
                rate_hz: None,
                decodable: codec.is_ok(),
                not_decodable: codec.err().map(|e| e.to_string()),
            }
        })
        .collect();
    Ok(BagReport {
        ok: true,
        path: path.display().to_string(),
        kind: kind.as_str(),
        reader: read.reader,
        messages: topics.values().sum(),
        topics,
        channels,
        warnings: read.warnings,
    })
}

/// A folder of MCAP files (a split bag, or one file per episode): each file, and totals per topic.
fn describe_mcap_folder(path: &Path, files: &[std::path::PathBuf]) -> Result<McapFolderReport> {
    let described = files
        .iter()
        .map(|f| describe_mcap(f))
        .collect::<Result<Vec<_>>>()?;
    let mut topics: BTreeMap<String, u64> = BTreeMap::new();
    for c in described.iter().flat_map(|file| &file.channels) {
        *topics.entry(c.topic.clone()).or_default() += c.messages;
    }
    Ok(McapFolderReport {
        ok: true,
        path: path.display().to_string(),
        kind: "mcap_folder",
        messages: topics.values().sum(),
        topics,
        truncated: described.iter().any(|f| f.truncated),
        files: described,
    })
}

fn describe_zarr(path: &Path) -> Result<ZarrReport> {
    let source = ZarrSource::open(path)?;
    let lengths: Vec<usize> = source
        .episode_ranges()
        .iter()
        .map(|(s, e)| (e - s) as usize)
        .collect();
    Ok(ZarrReport {
        ok: true,
        path: path.display().to_string(),
        kind: "zarr",
        episodes: lengths.len(),
        frames: lengths.iter().sum(),
        episode_length: Lengths::of(&lengths),
        arrays: source
            .arrays
            .iter()
            .map(|a| Column {
                name: a.name.clone(),
                dtype: a.dtype.clone(),
                shape: a.shape.clone(),
                names: None,
            })
            .collect(),
    })
}
