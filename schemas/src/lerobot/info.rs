//! `meta/info.json`: what a LeRobot dataset declares about itself, read leniently and written as
//! lerobot >= 0.6 writes it.

use std::path::Path;

use serde_json::{json, Map, Value};

use crate::episode::{DatasetSpec, FeatureShape};
use crate::{Error, Result};

/// The per-frame columns every LeRobot dataset has, in LeRobot's order, with their dtypes.
pub const DEFAULT_COLUMNS: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];

/// v3.0 path templates.
pub const DATA_PATH_V3: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// v3.0 episode metadata path template.
pub const EPISODES_PATH_V3: &str =
    "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

/// Files per chunk folder, as LeRobot's `chunks_size`.
pub const CHUNKS_SIZE: usize = 1000;
/// Soft cap of a data parquet file, as LeRobot's `data_files_size_in_mb`.
pub const DATA_FILES_SIZE_IN_MB: u64 = 100;
/// Episodes per parquet file (data, `meta/episodes` and the chunk table), besides the size cap. A
/// parquet writer keeps every row group's metadata until the footer, and a reader parses the whole
/// footer before the first row: at one row group per episode, 12,800 short episodes made a 16 MB
/// footer and held about 100 MB in the writer. LeRobot rolls by size alone; a file of at most 1,000
/// episodes reads the same in LeRobot, whose episode rows say which file holds each episode.
pub const EPISODES_PER_FILE: usize = 1000;

/// The file after `(chunk_index, file_index)`: the next index, or the first of the next chunk folder
/// when this one holds [`CHUNKS_SIZE`] files (LeRobot's `update_chunk_file_indices`).
pub fn next_file_location((chunk_index, file_index): (usize, usize)) -> (usize, usize) {
    if file_index + 1 == CHUNKS_SIZE {
        (chunk_index + 1, 0)
    } else {
        (chunk_index, file_index + 1)
    }
}

/// A dataset version this crate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CodebaseVersion {
    /// Per-episode parquet, `episodes.jsonl`, `stats.json`.
    V20,
    /// As v2.0 with `episodes_stats.jsonl` instead of `stats.json`.
    V21,
    /// Many episodes per file, parquet metadata.
    V30,
}

impl CodebaseVersion {
    /// The `codebase_version` string.
    pub fn as_str(self) -> &'static str {
        match self {
            CodebaseVersion::V20 => "v2.0",
            CodebaseVersion::V21 => "v2.1",
            CodebaseVersion::V30 => "v3.0",
        }
    }
}

/// One feature as `info.json` declares it.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureInfo {
    /// The key.
    pub name: String,
    /// `float32`, `int64`, `image`, `video`, `string`, ...
    pub dtype: String,
    /// The shape.
    pub shape: Vec<usize>,
    /// Per-dim names flattened from any of the shapes found in the wild (null, list, dict, list of lists).
    pub names: Option<Vec<String>>,
}

/// The parts of `info.json` a reader needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    /// Version.
    pub version: CodebaseVersion,
    /// Frames per second.
    pub fps: u32,
    /// `robot_type`.
    pub robot_type: Option<String>,
    /// Features in file order.
    pub features: Vec<FeatureInfo>,
    /// Data path template.
    pub data_path: String,
    /// Video path template (`video_path`), when the dataset has video features.
    pub video_path: Option<String>,
    /// `chunks_size`.
    pub chunks_size: usize,
    /// `total_episodes`.
    pub total_episodes: usize,
    /// `total_frames`.
    pub total_frames: usize,
}

/// Flattens `names` in any of its shapes; `None` when absent or not strings.
pub fn flatten_names(names: &Value) -> Option<Vec<String>> {
    fn collect(value: &Value, out: &mut Vec<String>) -> bool {
        match value {
            Value::String(s) => {
                out.push(s.clone());
                true
            }
            Value::Array(items) => items.iter().all(|v| collect(v, out)),
            Value::Object(map) => map.values().all(|v| collect(v, out)),
            _ => false,
        }
    }
    let mut out = Vec::new();
    (!names.is_null() && collect(names, &mut out) && !out.is_empty()).then_some(out)
}

/// The most numbers one feature may declare per frame (2^32; a 4K RGB frame has 25 million): a larger
/// shape comes from a damaged or hostile info.json, and every size computed from it fits a `u32` per
/// dim and a `usize` per episode.
pub const MAX_FRAME_ELEMENTS: u64 = 1 << 32;

impl Info {
    /// Reads `meta/info.json` under `root`.
    pub fn read(root: &Path) -> Result<Info> {
        let path = crate::confine::join(root, "meta/info.json", "meta/info.json")?;
        if !path.is_file() {
            return Err(Error::format(
                &path,
                "not found: a LeRobot dataset has meta/info.json (is this the dataset root?)",
            ));
        }
        let text = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let value: Value = serde_json::from_slice(&text).map_err(|e| Error::json(&path, e))?;
        Info::from_json(&value).map_err(|message| Error::format(&path, message))
    }

    fn from_json(value: &Value) -> std::result::Result<Info, String> {
        let version = match value.get("codebase_version").and_then(Value::as_str) {
            Some("v2.0") => CodebaseVersion::V20,
            Some("v2.1") => CodebaseVersion::V21,
            Some("v3.0") => CodebaseVersion::V30,
            Some(other) => {
                return Err(format!(
                    "codebase_version `{other}` is not supported (v2.0, v2.1, v3.0 are)"
                ))
            }
            None => return Err("missing `codebase_version`".into()),
        };
        let fps = value
            .get("fps")
            .and_then(Value::as_f64)
            .filter(|f| f.round() >= 1.0)
            .ok_or("missing `fps`, or one under 0.5 frames per second")?;
        let features_json = value
            .get("features")
            .and_then(Value::as_object)
            .ok_or("missing `features`")?;
        let mut features = Vec::new();
        for (name, f) in features_json {
            let dtype = f
                .get("dtype")
                .and_then(Value::as_str)
                .ok_or(format!("feature `{name}` has no dtype"))?;
            let shape = f
                .get("shape")
                .and_then(Value::as_array)
                .ok_or(format!("feature `{name}` has no shape"))?
                .iter()
                .map(|d| d.as_u64().map(|d| d as usize))
                .collect::<Option<Vec<_>>>()
                .ok_or(format!(
                    "feature `{name}` has a shape that is not a list of integers"
                ))?;
            if shape
                .iter()
                .try_fold(1u64, |n, &d| n.checked_mul(d as u64))
                .is_none_or(|n| n > MAX_FRAME_ELEMENTS)
            {
                return Err(format!(
                    "feature `{name}` has shape {shape:?}: more than {MAX_FRAME_ELEMENTS} numbers in one frame"
                ));
            }
            let names = f.get("names").and_then(flatten_names);
            features.push(FeatureInfo {
                name: name.clone(),
                dtype: dtype.into(),
                shape,
                names,
            });
        }
        let as_usize = |key: &str| value.get(key).and_then(Value::as_u64).map(|v| v as usize);
        Ok(Info {
            version,
            fps: fps.round() as u32,
            robot_type: value
                .get("robot_type")
                .and_then(Value::as_str)
                .map(str::to_string),
            features,
            data_path: value
                .get("data_path")
                .and_then(Value::as_str)
                .ok_or("missing `data_path`")?
                .to_string(),
            video_path: value
                .get("video_path")
                .and_then(Value::as_str)
                .map(str::to_string),
            chunks_size: as_usize("chunks_size").unwrap_or(CHUNKS_SIZE),
            total_episodes: as_usize("total_episodes").unwrap_or(0),
            total_frames: as_usize("total_frames").unwrap_or(0),
        })
    }
}

/// The `features` object for `spec`, default columns last, as LeRobot writes it.
pub fn features_json(spec: &DatasetSpec) -> Value {
    let mut features = Map::new();
    for f in &spec.features {
        let entry = match &f.shape {
            FeatureShape::Vector { dim } => {
                json!({ "dtype": "float32", "shape": [dim], "names": f.names })
            }
            FeatureShape::Image {
                height,
                width,
                channels,
            } => {
                json!({ "dtype": "image", "shape": [height, width, channels], "names": ["height", "width", "channels"] })
            }
        };
        features.insert(f.name.clone(), entry);
    }
    for (name, dtype) in DEFAULT_COLUMNS {
        features.insert(
            name.into(),
            json!({ "dtype": dtype, "shape": [1], "names": null }),
        );
    }
    Value::Object(features)
}

/// Totals for `info.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Totals {
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Distinct tasks.
    pub tasks: usize,
}

/// The v3.0 `info.json` in lerobot >= 0.6 key order.
pub fn info_json_v3(spec: &DatasetSpec, totals: Totals) -> Value {
    let mut info = Map::new();
    info.insert("codebase_version".into(), json!("v3.0"));
    info.insert("fps".into(), json!(spec.fps));
    info.insert("features".into(), features_json(spec));
    info.insert("total_episodes".into(), json!(totals.episodes));
    info.insert("total_frames".into(), json!(totals.frames));
    info.insert("total_tasks".into(), json!(totals.tasks));
    info.insert("chunks_size".into(), json!(CHUNKS_SIZE));
    info.insert("data_files_size_in_mb".into(), json!(DATA_FILES_SIZE_IN_MB));
    info.insert("video_files_size_in_mb".into(), json!(200));
    info.insert("data_path".into(), json!(DATA_PATH_V3));
    info.insert("video_path".into(), Value::Null);
    info.insert("robot_type".into(), json!(spec.robot_type));
    info.insert(
        "splits".into(),
        json!({ "train": format!("0:{}", totals.episodes) }),
    );
    Value::Object(info)
}

/// Writes JSON with 4-space indentation, as LeRobot's `write_json`, streamed to the file (a report
/// of thousands of inputs is never held as text).
pub fn write_json_pretty<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    use std::io::Write;
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = std::io::BufWriter::new(file);
    let formatter = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut serializer = serde_json::Serializer::with_formatter(&mut out, formatter);
    value
        .serialize(&mut serializer)
        .map_err(|e| Error::json(path, e))?;
    out.write_all(b"\n")
        .and_then(|()| out.into_inner().map_err(|e| e.into_error()).map(drop))
        .map_err(|e| Error::io(path, e))
}

/// The widest zero padding a template field gets: a `usize` has at most 20 digits, so a wider
/// field in a stranger's `info.json` cannot size a string.
const MAX_TEMPLATE_WIDTH: usize = 20;

/// Expands a path template (`{chunk_index:03d}`, `{episode_index:06d}`, `{video_key}`...) with integer keys.
pub fn expand_template(template: &str, values: &[(&str, usize)]) -> String {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else {
            out.push_str(&rest[open..]);
            return out;
        };
        let field = &rest[open + 1..open + close];
        let (key, width) = match field.split_once(':') {
            Some((key, spec)) => (
                key,
                spec.trim_start_matches('0')
                    .trim_end_matches('d')
                    .parse::<usize>()
                    .unwrap_or(0)
                    .min(MAX_TEMPLATE_WIDTH),
            ),
            None => (field, 0),
        };
        match values.iter().find(|(k, _)| *k == key) {
            Some((_, v)) => out.push_str(&format!("{v:0width$}")),
            None => out.push_str(&rest[open..=open + close]),
        }
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_in_every_shape_flatten() {
        assert_eq!(flatten_names(&json!(null)), None);
        assert_eq!(
            flatten_names(&json!(["a", "b"])),
            Some(vec!["a".into(), "b".into()])
        );
        assert_eq!(
            flatten_names(&json!({"motors": ["a", "b"]})),
            Some(vec!["a".into(), "b".into()])
        );
        assert_eq!(
            flatten_names(&json!([["a", "b"]])),
            Some(vec!["a".into(), "b".into()])
        );
    }

    #[test]
    fn templates_expand_both_placeholder_sets() {
        assert_eq!(
            expand_template(DATA_PATH_V3, &[("chunk_index", 0), ("file_index", 12)]),
            "data/chunk-000/file-012.parquet"
        );
        let v2 = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
        assert_eq!(
            expand_template(v2, &[("episode_chunk", 1), ("episode_index", 1234)]),
            "data/chunk-001/episode_001234.parquet"
        );
    }

    #[test]
    fn a_template_width_is_bounded() {
        let path = expand_template("e-{episode_index:01000000000d}", &[("episode_index", 7)]);
        assert_eq!(path, format!("e-{}7", "0".repeat(MAX_TEMPLATE_WIDTH - 1)));
    }
}
