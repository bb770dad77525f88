//! `dpdata inspect`: a dataset's episodes, features, chunk spec and stats, or what ingest would see of
//! an input.

use std::collections::BTreeMap;
use std::path::Path;

use dpdata_ingest::message::Codec;
use dpdata_ingest::source::mcap;
use dpdata_ingest::source::zarr::ZarrSource;
use dpdata_ingest::SourceKind;
use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use dpdata_schemas::FeatureShape;
use serde_json::{json, Value};

/// Describes `path` and prints it.
pub fn run(path: &Path, json: bool) -> anyhow::Result<()> {
    let logs = match path.is_dir() && SourceKind::detect(path).is_err() {
        true => dpdata_ingest::logs::files_in(path)?,
        false => None,
    };
    let value = match logs {
        Some(files) => describe_mcap_folder(path, &files)?,
        None => match SourceKind::detect(path)? {
            SourceKind::Lerobot => describe_dataset(path)?,
            SourceKind::Zarr => describe_zarr(path)?,
            SourceKind::Mcap => describe_mcap(path)?,
            kind @ (SourceKind::Bag | SourceKind::Rosbag2) => describe_bag(path, kind)?,
        },
    };
    if json {
        println!("{value}");
    } else {
        print!("{}", render(&value));
    }
    Ok(())
}

fn lengths_summary(lengths: &[usize]) -> Value {
    let total: usize = lengths.iter().sum();
    json!({
        "min": lengths.iter().min(),
        "max": lengths.iter().max(),
        "mean": if lengths.is_empty() { 0.0 } else { total as f64 / lengths.len() as f64 },
    })
}

fn describe_dataset(path: &Path) -> anyhow::Result<Value> {
    let dataset = LeRobotDataset::open(path)?;
    let features: Vec<Value> = dataset
        .spec
        .features
        .iter()
        .map(|f| match &f.shape {
            FeatureShape::Vector { dim } => {
                json!({ "name": f.name, "dtype": "float32", "shape": [dim], "names": f.names })
            }
            FeatureShape::Image {
                height,
                width,
                channels,
            } => {
                json!({ "name": f.name, "dtype": "image", "shape": [height, width, channels] })
            }
        })
        .collect();
    let lengths: Vec<usize> = dataset.episodes.iter().map(|e| e.length).collect();
    let mut value = json!({
        "ok": true,
        "path": path.display().to_string(),
        "kind": "lerobot",
        "codebase_version": dataset.info.version.as_str(),
        "fps": dataset.info.fps,
        "robot_type": dataset.info.robot_type,
        "episodes": dataset.episodes.len(),
        "frames": dataset.total_frames(),
        "episode_length": lengths_summary(&lengths),
        "tasks": dataset.tasks,
        "features": features,
        "skipped_features": dataset.skipped,
    });
    let chunks_path = path.join("dpdata/chunks.json");
    if chunks_path.is_file() {
        let chunks = ChunksFile::read(&chunks_path)?;
        let spec = &chunks.spec;
        value["kind"] = "dpdata".into();
        value["chunks"] = json!({
            "rows": chunks.rows,
            "obs_horizon": spec.obs_horizon,
            "pred_horizon": spec.pred_horizon,
            "action_horizon": spec.action_horizon,
            "obs_features": spec.obs_features,
            "obs_dim": spec.obs_dim,
            "image_features": spec.image_features,
            "action_feature": spec.action_feature,
            "action_dim": spec.codec.action_dim,
            "action": spec.codec.representation,
            "relative_to": spec.state_feature,
            "action_dims": spec.codec.action_dims,
            "state_dims": spec.codec.state_dims,
            "normalize": { "obs": chunks.normalizers.obs.mode, "action": chunks.normalizers.action.mode },
        });
        value["stats"] = serde_json::to_value(&chunks.stats)?;
        if let Ok(manifest) = Manifest::of_dataset(path) {
            let mut lineage: BTreeMap<String, BTreeMap<&str, usize>> = BTreeMap::new();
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
            value["lineage"] = serde_json::to_value(lineage)?;
        }
        let report_path = path.join("dpdata/report.json");
        if let Ok(bytes) = std::fs::read(&report_path) {
            value["report"] = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
        }
    }
    Ok(value)
}

fn describe_mcap(path: &Path) -> anyhow::Result<Value> {
    let (scan, topics) = mcap::summarize(path)?;
    let seconds = |ns: u64| ns as f64 * 1e-9;
    let first = topics.values().map(|t| t.first_ns).min();
    let last = topics.values().map(|t| t.last_ns).max();
    let channels: Vec<Value> = scan
        .channels
        .values()
        .map(|c| {
            let t = topics.get(&c.id).cloned().unwrap_or_default();
            let span = seconds(t.last_ns.saturating_sub(t.first_ns));
            let codec = Codec::of(c);
            json!({
                "topic": c.topic,
                "channel_id": c.id,
                "message_encoding": c.message_encoding,
                "schema": c.schema.as_ref().map(|s| s.name.clone()),
                "schema_encoding": c.schema.as_ref().map(|s| s.encoding.clone()),
                "messages": t.messages,
                "rate_hz": if t.messages > 1 && span > 0.0 { (t.messages - 1) as f64 / span } else { 0.0 },
                "decodable": codec.is_ok(),
                "not_decodable": codec.err(),
            })
        })
        .collect();
    Ok(json!({
        "ok": true,
        "path": path.display().to_string(),
        "kind": "mcap",
        "messages": topics.values().map(|t| t.messages).sum::<u64>(),
        "start_ns": first,
        "end_ns": last,
        "duration_s": match (first, last) { (Some(a), Some(b)) => seconds(b - a), _ => 0.0 },
        "channels": channels,
        "attachments": scan.attachments.iter().map(|a| json!({ "name": a.name, "media_type": a.media_type, "log_time_ns": a.log_time_ns, "size": a.size })).collect::<Vec<_>>(),
        "metadata": scan.metadata.iter().map(|(name, values)| json!({ "name": name, "metadata": values })).collect::<Vec<_>>(),
        "orphan_messages": scan.orphan_messages,
        "truncated": scan.truncated.is_some(),
        "truncation": scan.truncated,
    }))
}

/// A ROS bag read through rosbags: per topic the messages yielded, per channel its decoder.
fn describe_bag(path: &Path, kind: SourceKind) -> anyhow::Result<Value> {
    let mut topics: std::collections::BTreeMap<String, u64> = Default::default();
    let read = dpdata_ingest::logs::read_messages(path, kind, &mut |channel, _| {
        *topics.entry(channel.topic.clone()).or_default() += 1;
    })?;
    let channels: Vec<Value> = read
        .channels
        .values()
        .map(|c| {
            let codec = Codec::of(c);
            json!({
                "topic": c.topic,
                "message_encoding": c.message_encoding,
                "schema": c.schema.as_ref().map(|s| s.name.clone()),
                "messages": topics.get(&c.topic).copied().unwrap_or(0),
                "decodable": codec.is_ok(),
                "not_decodable": codec.err(),
            })
        })
        .collect();
    Ok(json!({
        "ok": true,
        "path": path.display().to_string(),
        "kind": kind.as_str(),
        "reader": read.reader,
        "messages": topics.values().sum::<u64>(),
        "topics": topics,
        "channels": channels,
        "warnings": read.warnings,
    }))
}

/// A folder of MCAP files (a split bag, or one file per episode): each file, and totals per topic.
fn describe_mcap_folder(path: &Path, files: &[std::path::PathBuf]) -> anyhow::Result<Value> {
    let described = files
        .iter()
        .map(|f| describe_mcap(f))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut topics: std::collections::BTreeMap<String, u64> = Default::default();
    for file in &described {
        for c in file["channels"].as_array().into_iter().flatten() {
            *topics.entry(text(&c["topic"])).or_default() += c["messages"].as_u64().unwrap_or(0);
        }
    }
    Ok(json!({
        "ok": true,
        "path": path.display().to_string(),
        "kind": "mcap_folder",
        "messages": topics.values().sum::<u64>(),
        "topics": topics,
        "truncated": described.iter().any(|f| f["truncated"] == true),
        "files": described,
    }))
}

fn describe_zarr(path: &Path) -> anyhow::Result<Value> {
    let source = ZarrSource::open(path)?;
    let lengths: Vec<usize> = source
        .episode_ranges()
        .iter()
        .map(|(s, e)| (e - s) as usize)
        .collect();
    let arrays: Vec<Value> = source
        .arrays
        .iter()
        .map(|a| json!({ "name": a.name, "shape": a.shape, "dtype": a.dtype }))
        .collect();
    Ok(json!({
        "ok": true,
        "path": path.display().to_string(),
        "kind": "zarr",
        "episodes": lengths.len(),
        "frames": lengths.iter().sum::<usize>(),
        "episode_length": lengths_summary(&lengths),
        "arrays": arrays,
    }))
}

/// A JSON value as text: strings without quotes.
/// Appends one line of text.
fn line(out: &mut String, text: String) {
    out.push_str(&text);
    out.push('\n');
}

/// One channel of a log: topic, encoding, type, count (and rate when known), why it cannot be decoded.
fn channel_lines(out: &mut String, c: &Value) {
    let rate = c["rate_hz"]
        .as_f64()
        .map_or(String::new(), |hz| format!(" {hz:>8.2} Hz"));
    line(
        out,
        format!(
            "    {:<32} {:<6} {:<36} {:>7} msgs{rate}",
            text(&c["topic"]),
            text(&c["message_encoding"]),
            text(&c["schema"]),
            c["messages"],
        ),
    );
    if let Some(why) = c["not_decodable"].as_str() {
        line(out, format!("      not decodable: {why}"));
    }
}

fn text(value: &Value) -> String {
    match value {
        Value::Null => "-".into(),
        other => other
            .as_str()
            .map_or_else(|| other.to_string(), str::to_string),
    }
}

fn list(values: &Value) -> String {
    values
        .as_array()
        .map(|a| {
            a.iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default()
}

fn render(value: &Value) -> String {
    let mut out = String::new();
    line(
        &mut out,
        format!(
            "{} ({})",
            value["path"].as_str().unwrap_or_default(),
            value["kind"].as_str().unwrap_or_default()
        ),
    );
    if value["kind"] == "mcap_folder" {
        for file in value["files"].as_array().into_iter().flatten() {
            out.push_str(&render(file));
        }
        line(
            &mut out,
            format!(
                "total: {} messages in {} files",
                value["messages"],
                value["files"].as_array().map_or(0, Vec::len)
            ),
        );
        for (topic, count) in value["topics"].as_object().into_iter().flatten() {
            line(&mut out, format!("    {topic:<32} {count:>7} msgs"));
        }
        return out;
    }
    if value["kind"] == "bag" || value["kind"] == "rosbag2" {
        line(
            &mut out,
            format!(
                "  {} messages, read by {}",
                value["messages"],
                text(&value["reader"])
            ),
        );
        for c in value["channels"].as_array().into_iter().flatten() {
            channel_lines(&mut out, c);
        }
        for w in value["warnings"].as_array().into_iter().flatten() {
            line(&mut out, format!("  {}", text(w)));
        }
        return out;
    }
    if value["kind"] == "mcap" {
        line(
            &mut out,
            format!(
                "  {} messages over {:.3} s",
                value["messages"],
                value["duration_s"].as_f64().unwrap_or(0.0)
            ),
        );
        for c in value["channels"].as_array().into_iter().flatten() {
            channel_lines(&mut out, c);
        }
        for a in value["attachments"].as_array().into_iter().flatten() {
            line(
                &mut out,
                format!(
                    "  attachment {} ({}, {} bytes)",
                    text(&a["name"]),
                    text(&a["media_type"]),
                    a["size"]
                ),
            );
        }
        for m in value["metadata"].as_array().into_iter().flatten() {
            let keys: Vec<&String> = m["metadata"]
                .as_object()
                .map(|o| o.keys().collect())
                .unwrap_or_default();
            line(
                &mut out,
                format!("  metadata {}: keys {keys:?}", text(&m["name"])),
            );
        }
        if let Some(why) = value["truncation"].as_str() {
            line(&mut out, format!("  truncated: {why}"));
        }
        return out;
    }
    if let Some(version) = value["codebase_version"].as_str() {
        line(
            &mut out,
            format!(
                "  LeRobot {version}, {} fps, robot {}",
                value["fps"],
                text(&value["robot_type"])
            ),
        );
    }
    let l = &value["episode_length"];
    line(
        &mut out,
        format!(
            "  {} episodes, {} frames (episode length min {} / mean {:.1} / max {})",
            value["episodes"],
            value["frames"],
            l["min"],
            l["mean"].as_f64().unwrap_or(0.0),
            l["max"]
        ),
    );
    if let Some(lineage) = value["lineage"].as_object().filter(|l| l.len() > 1) {
        let kinds: Vec<String> = lineage
            .iter()
            .map(|(kind, counts)| {
                let not_checked = counts["not_validated"].as_u64().unwrap_or(0);
                let failed = counts["failed_validation"].as_u64().unwrap_or(0);
                let mut text = format!("{} {kind}", counts["episodes"]);
                if kind != "original" {
                    text.push_str(&format!(
                        " ({} validated, {failed} failed, {not_checked} not checked)",
                        counts["validated"].as_u64().unwrap_or(0)
                    ));
                }
                text
            })
            .collect();
        line(&mut out, format!("  lineage: {}", kinds.join(", ")));
    }
    if let Some(tasks) = value["tasks"].as_array() {
        line(
            &mut out,
            format!("  tasks: {}", list(&Value::Array(tasks.clone()))),
        );
    }
    for key in ["features", "arrays"] {
        if let Some(items) = value[key].as_array() {
            line(&mut out, format!("  {key}:"));
            for f in items {
                line(
                    &mut out,
                    format!(
                        "    {:<28} {:<8} [{}]",
                        f["name"].as_str().unwrap_or_default(),
                        f["dtype"].as_str().unwrap_or_default(),
                        list(&f["shape"])
                    ),
                );
            }
        }
    }
    for skipped in value["skipped_features"].as_array().into_iter().flatten() {
        line(
            &mut out,
            format!("  skipped: {}", skipped.as_str().unwrap_or_default()),
        );
    }
    let c = &value["chunks"];
    if c.is_object() {
        line(
            &mut out,
            format!(
                "  chunks: {} rows; To={} Tp={} Ta={}; obs [{}x{}] from {}; action [{}x{}] {} to {} dims {} <- state dims {}; normalize obs {} action {}",
                c["rows"], c["obs_horizon"], c["pred_horizon"], c["action_horizon"], c["obs_horizon"], c["obs_dim"],
                list(&Value::Array(c["obs_features"].as_array().cloned().unwrap_or_default().iter().map(|p| p["name"].clone()).collect())),
                c["pred_horizon"], c["action_dim"], text(&c["action"]), text(&c["relative_to"]), list(&c["action_dims"]), list(&c["state_dims"]),
                text(&c["normalize"]["obs"]), text(&c["normalize"]["action"])
            ),
        );
        let s = &value["stats"]["action"];
        line(
            &mut out,
            format!(
                "  action stats (encoded): min [{}] max [{}] mean [{}]",
                short(&s["min"]),
                short(&s["max"]),
                short(&s["mean"])
            ),
        );
    }
    out
}

fn short(values: &Value) -> String {
    values
        .as_array()
        .map(|a| {
            a.iter()
                .map(|v| format!("{:.4}", v.as_f64().unwrap_or(f64::NAN)))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default()
}
