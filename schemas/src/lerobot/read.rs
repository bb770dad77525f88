//! Reads LeRobot v2.0, v2.1 and v3.0 datasets (as LeRobot writes them) into whole episodes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray, RecordBatch};
use arrow::compute::concat_batches;
use serde_json::Value;

use super::info::{expand_template, CodebaseVersion, FeatureInfo, Info, DEFAULT_COLUMNS};
use crate::arrow_util::{
    column, read_parquet, read_parquet_columns, read_parquet_footer, read_parquet_rows,
    to_f32_values, to_f64_values, to_i64_values,
};
use crate::episode::{Column, DatasetSpec, Episode, EpisodeOrigin, FeatureShape, FeatureSpec};
use crate::{confine, Error, Result};
use dpdata_media::images::{decode, encode_png, is_jpeg, is_png};
use dpdata_media::video::{frames_at, VideoCursor, DEFAULT_TOLERANCE_S};
use parquet::arrow::arrow_reader::ArrowReaderMetadata;

/// One episode as the dataset's metadata lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntry {
    /// `episode_index`.
    pub index: usize,
    /// `length`.
    pub length: usize,
    /// `tasks`.
    pub tasks: Vec<String>,
    /// The data file holding its frames.
    pub data_file: PathBuf,
    /// Where each video feature's frames are, in [`LeRobotDataset::videos`] order.
    pub videos: Vec<VideoSegment>,
}

/// Where one episode's frames of a video feature are: a file and the time in it of the episode's
/// first frame (v3.0's `from_timestamp`; 0 in v2.x, one file per episode).
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSegment {
    /// The video file.
    pub file: PathBuf,
    /// Seconds into the file at which the episode starts.
    pub from_s: f64,
}

/// An opened LeRobot dataset.
#[derive(Debug, Clone)]
pub struct LeRobotDataset {
    /// The dataset root.
    pub root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// Task strings by `task_index`.
    pub tasks: Vec<String>,
    /// Episodes in index order.
    pub episodes: Vec<EpisodeEntry>,
    /// The features that are read (vectors and images), as a spec.
    pub spec: DatasetSpec,
    /// Features that are declared but not read, and why.
    pub skipped: Vec<String>,
    /// The features stored as video (read as images), in spec order.
    pub videos: Vec<String>,
    /// How far (seconds) a decoded video frame may lie from the time asked for.
    pub video_tolerance_s: f64,
    /// Episodes read only up to a frame, `episode_index` to the frames kept (their verified
    /// prefix: `dpdata check --repair --keep-prefix`); the others are read whole.
    pub prefixes: BTreeMap<usize, usize>,
}

fn is_default_column(name: &str) -> bool {
    DEFAULT_COLUMNS.iter().any(|(n, _)| *n == name)
}

fn feature_spec(f: &FeatureInfo) -> std::result::Result<FeatureSpec, String> {
    match f.dtype.as_str() {
        "string" | "language" => Err(format!(
            "{} feature `{}` skipped: not a number",
            f.dtype, f.name
        )),
        "image" | "video" => {
            let channel_first = f
                .names
                .as_ref()
                .and_then(|n| n.first())
                .is_some_and(|n| n.starts_with("channel"));
            let (h, w, c) = match (f.shape.as_slice(), channel_first) {
                ([c, h, w], true) => (*h, *w, *c),
                ([h, w, c], false) => (*h, *w, *c),
                _ => {
                    return Err(format!(
                        "{} feature `{}` has shape {:?}, not [H, W, C]",
                        f.dtype, f.name, f.shape
                    ))
                }
            };
            Ok(FeatureSpec::image(&f.name, h as u32, w as u32, c as u32))
        }
        _ => {
            let dim = f.shape.iter().product::<usize>().max(1);
            let names = f.names.clone().filter(|n| n.len() == dim);
            Ok(FeatureSpec::vector(&f.name, dim, names))
        }
    }
}

impl LeRobotDataset {
    /// Opens the dataset at `root`: info, tasks and episode list (frames are read later).
    pub fn open(root: &Path) -> Result<LeRobotDataset> {
        let info = Info::read(root)?;
        let mut features = Vec::new();
        let mut skipped = Vec::new();
        for f in info.features.iter().filter(|f| !is_default_column(&f.name)) {
            match feature_spec(f) {
                Ok(spec) => features.push(spec),
                Err(why) => skipped.push(why),
            }
        }
        let videos: Vec<String> = info
            .features
            .iter()
            .filter(|f| f.dtype == "video" && features.iter().any(|s| s.name == f.name))
            .map(|f| f.name.clone())
            .collect();
        let spec = DatasetSpec {
            fps: info.fps,
            robot_type: info.robot_type.clone(),
            features,
        };
        let (tasks, episodes) = match info.version {
            CodebaseVersion::V20 | CodebaseVersion::V21 => (
                read_tasks_jsonl(root)?,
                read_episodes_jsonl(root, &info, &videos)?,
            ),
            CodebaseVersion::V30 => (
                read_tasks_parquet(root)?,
                read_episodes_parquet(root, &info, &videos)?,
            ),
        };
        Ok(LeRobotDataset {
            root: root.to_path_buf(),
            info,
            tasks,
            episodes,
            spec,
            skipped,
            videos,
            video_tolerance_s: DEFAULT_TOLERANCE_S,
            prefixes: BTreeMap::new(),
        })
    }

    /// The frames of `entry` that are read: its verified prefix when it has one
    /// ([`LeRobotDataset::prefixes`]), else its length.
    pub fn read_length(&self, entry: &EpisodeEntry) -> usize {
        self.prefixes
            .get(&entry.index)
            .map_or(entry.length, |&kept| kept.min(entry.length))
    }

    /// The dataset reading only the features named in `names` (in spec order): a video feature
    /// left out is not decoded.
    pub fn with_features(&self, names: &[String]) -> LeRobotDataset {
        let keep = |name: &String| names.contains(name);
        let positions: Vec<usize> = self
            .videos
            .iter()
            .enumerate()
            .filter(|(_, v)| keep(v))
            .map(|(i, _)| i)
            .collect();
        let mut dataset = self.clone();
        dataset.spec.features.retain(|f| keep(&f.name));
        dataset.videos.retain(keep);
        for entry in &mut dataset.episodes {
            entry.videos = positions
                .iter()
                .filter_map(|&i| entry.videos.get(i).cloned())
                .collect();
        }
        dataset
    }

    /// Total frames over the listed episodes.
    pub fn total_frames(&self) -> usize {
        self.episodes.iter().map(|e| e.length).sum()
    }

    /// Reads every episode in order and hands each to `sink`. One data file is in memory at a time.
    pub fn read_episodes<E: From<Error>>(
        &self,
        input: usize,
        sink: impl FnMut(Episode) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        self.read_episode_range(0..self.episodes.len(), input, sink)
    }

    /// Reads the episodes at positions `range` of [`LeRobotDataset::episodes`] in order and hands
    /// each to `sink` (their origins count frames from the dataset's first). One data file is in
    /// memory at a time.
    pub fn read_episode_range<E: From<Error>>(
        &self,
        range: std::ops::Range<usize>,
        input: usize,
        sink: impl FnMut(Episode) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        self.reader().read_range(range, input, sink)
    }

    /// A reader of runs of episodes that keeps the last data file's footer, and each video
    /// feature's decoder, between runs.
    pub fn reader(&self) -> EpisodeReader<'_> {
        EpisodeReader {
            dataset: self,
            footer: None,
            cursors: (0..self.videos.len()).map(|_| None).collect(),
        }
    }

    /// The rows of `episodes[position]`'s data file that hold it and the episodes after it up to
    /// `end` in the same file, when that is not the whole file: a file holds its episodes in index
    /// order (LeRobot appends them so; a file that does not fails the row count check after).
    fn file_rows(&self, position: usize, end: usize) -> Option<std::ops::Range<usize>> {
        let file = &self.episodes[position].data_file;
        let in_file = |e: &&EpisodeEntry| e.data_file == *file;
        let before: usize = self.episodes[..position]
            .iter()
            .filter(in_file)
            .map(|e| e.length)
            .sum();
        let wanted: usize = self.episodes[position..end]
            .iter()
            .filter(in_file)
            .map(|e| e.length)
            .sum();
        let after = self.episodes[end..].iter().any(|e| in_file(&e));
        (before > 0 || after).then_some(before..before + wanted)
    }

    fn episode_from_rows(
        &self,
        entry: &EpisodeEntry,
        table: &RecordBatch,
        path: &Path,
        origin: EpisodeOrigin,
        cursors: &mut [Option<VideoCursor>],
    ) -> Result<Episode> {
        let n = table.num_rows();
        let mut columns = Vec::with_capacity(self.spec.features.len());
        for feature in &self.spec.features {
            if let Some(video) = self.videos.iter().position(|v| *v == feature.name) {
                let cursor = cursors.get_mut(video).ok_or_else(|| {
                    Error::format(path, format!("no decoder for `{}`", feature.name))
                })?;
                columns.push(Column::Image(
                    self.video_frames(entry, video, feature, table, path, cursor)?,
                ));
                continue;
            }
            let array = column(table, &feature.name, path)?;
            columns.push(match feature.shape {
                FeatureShape::Vector { dim } => {
                    let values = to_f32_values(array.as_ref(), &feature.name, path)?;
                    if Some(values.len()) != n.checked_mul(dim) {
                        return Err(Error::format(
                            path,
                            format!(
                                "column `{}` holds {} values for {n} rows of shape [{dim}]",
                                feature.name,
                                values.len()
                            ),
                        ));
                    }
                    Column::Vector(values)
                }
                FeatureShape::Image { .. } => {
                    Column::Image(self.images(array.as_ref(), &feature.name, path)?)
                }
            });
        }
        let first_task = match table.column_by_name("task_index") {
            Some(tasks) => to_i64_values(tasks.as_ref(), "task_index", path)?
                .first()
                .copied(),
            None => None,
        };
        let task = first_task
            .map(|index| {
                usize::try_from(index)
                    .ok()
                    .and_then(|i| self.tasks.get(i))
                    .cloned()
                    .ok_or_else(|| {
                        Error::format(
                            path,
                            format!(
                                "episode {}: task_index {index} is outside the {} tasks the \
                                 dataset's meta/tasks lists",
                                entry.index,
                                self.tasks.len()
                            ),
                        )
                    })
            })
            .transpose()?;
        let task = task
            .or_else(|| entry.tasks.first().cloned())
            .unwrap_or_default();
        Ok(Episode {
            task,
            length: n,
            columns,
            origin,
        })
    }

    /// An episode's frames of the video feature `video` (its place in `videos`), decoded at each
    /// row's `timestamp` after the segment's start, as PNG.
    fn video_frames(
        &self,
        entry: &EpisodeEntry,
        video: usize,
        feature: &FeatureSpec,
        table: &RecordBatch,
        path: &Path,
        cursor: &mut Option<VideoCursor>,
    ) -> Result<Vec<Vec<u8>>> {
        let FeatureShape::Image {
            height,
            width,
            channels,
        } = feature.shape
        else {
            return Err(Error::format(
                path,
                format!("`{}` is not an image", feature.name),
            ));
        };
        if channels != 3 {
            return Err(Error::format(
                path,
                format!(
                    "video feature `{}` has {channels} channels; dpdata decodes RGB video (3)",
                    feature.name
                ),
            ));
        }
        let segment = entry.videos.get(video).ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "episode {} lists no file for `{}`",
                    entry.index, feature.name
                ),
            )
        })?;
        let timestamps = to_f32_values(
            column(table, "timestamp", path)?.as_ref(),
            "timestamp",
            path,
        )?;
        let times: Vec<f64> = timestamps
            .iter()
            .map(|t| segment.from_s + f64::from(*t))
            .collect();
        let context = format!("episode {} of `{}`", entry.index, feature.name);
        frames_at(
            cursor,
            &segment.file,
            &times,
            (width, height),
            self.video_tolerance_s,
            &context,
        )?
        .iter()
        .map(|pixels| Ok(encode_png(pixels, width, height, 3)?))
        .collect()
    }

    fn images(&self, array: &dyn Array, name: &str, path: &Path) -> Result<Vec<Vec<u8>>> {
        let structs = array.as_struct_opt().ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "image column `{name}` has type {}, not struct<bytes, path>",
                    array.data_type()
                ),
            )
        })?;
        let bytes = structs
            .column_by_name("bytes")
            .and_then(|b| b.as_binary_opt::<i32>().cloned());
        let paths = structs
            .column_by_name("path")
            .and_then(|p| p.as_string_opt::<i32>().cloned());
        (0..structs.len())
            .map(|row| {
                let data = match (&bytes, &paths) {
                    (Some(b), _) if b.is_valid(row) => b.value(row).to_vec(),
                    (_, Some(p)) if p.is_valid(row) => {
                        let file =
                            confine::join(&self.root, p.value(row), &format!("{name}.path"))?;
                        std::fs::read(&file).map_err(|e| Error::io(&file, e))?
                    }
                    _ => {
                        return Err(Error::format(
                            path,
                            format!("image column `{name}` row {row} has neither bytes nor path"),
                        ))
                    }
                };
                // PNG and JPEG cells are handed on as they are (a feature's frame format decides
                // what is stored); any other encoding is decoded and handed on as PNG.
                if is_png(&data) || is_jpeg(&data) {
                    Ok(data)
                } else {
                    let frame = decode(&data, &format!("{}: `{name}` row {row}", path.display()))?;
                    Ok(encode_png(
                        &frame.pixels,
                        frame.width,
                        frame.height,
                        frame.channels,
                    )?)
                }
            })
            .collect()
    }
}

fn read_jsonl(path: &Path) -> Result<Vec<Value>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).map_err(|e| Error::json(path, e)))
        .collect()
}

/// Puts `task` at `index` of a table of `count` tasks; an index outside the table is an error (LeRobot
/// numbers its tasks 0..count), so no index read from a file sizes a vector.
fn place_task(
    tasks: &mut Vec<String>,
    index: i64,
    count: usize,
    task: String,
    path: &Path,
) -> Result<()> {
    let slot = usize::try_from(index)
        .ok()
        .filter(|&i| i < count)
        .ok_or_else(|| {
            Error::format(
                path,
                format!("task_index {index} is outside 0..{count} (the file lists {count} tasks)"),
            )
        })?;
    if tasks.len() <= slot {
        tasks.resize(slot + 1, String::new());
    }
    tasks[slot] = task;
    Ok(())
}

fn read_tasks_jsonl(root: &Path) -> Result<Vec<String>> {
    let path = confine::join(root, "meta/tasks.jsonl", "meta/tasks.jsonl")?;
    let mut tasks = Vec::new();
    let lines = read_jsonl(&path)?;
    for line in &lines {
        let index = line
            .get("task_index")
            .and_then(Value::as_i64)
            .ok_or_else(|| Error::format(&path, "a line has no task_index"))?;
        let task = line
            .get("task")
            .and_then(Value::as_str)
            .unwrap_or_default()
            .to_string();
        place_task(&mut tasks, index, lines.len(), task, &path)?;
    }
    Ok(tasks)
}

fn string_list(value: Option<&Value>) -> Vec<String> {
    value
        .and_then(Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

/// `video_path`, when the dataset has video features (which need it).
fn video_template<'a>(root: &Path, info: &'a Info, videos: &[String]) -> Result<Option<&'a str>> {
    match (videos.first(), info.video_path.as_deref()) {
        (None, _) => Ok(None),
        (Some(_), Some(template)) => Ok(Some(template)),
        (Some(name), None) => Err(Error::format(
            root.join("meta/info.json"),
            format!("video feature `{name}` but no `video_path`"),
        )),
    }
}

/// The v2.x file of each video feature of episode `index` (one file per episode, from 0 s).
fn v2_video_segments(
    root: &Path,
    info: &Info,
    videos: &[String],
    index: usize,
    chunk: usize,
) -> Result<Vec<VideoSegment>> {
    let Some(template) = video_template(root, info, videos)? else {
        return Ok(Vec::new());
    };
    let file = expand_template(
        template,
        &[
            ("episode_chunk", chunk),
            ("episode_index", index),
            ("chunk_index", chunk),
        ],
    );
    videos
        .iter()
        .map(|name| {
            Ok(VideoSegment {
                file: confine::join(root, &file.replace("{video_key}", name), "video_path")?,
                from_s: 0.0,
            })
        })
        .collect()
}

fn read_episodes_jsonl(root: &Path, info: &Info, videos: &[String]) -> Result<Vec<EpisodeEntry>> {
    let path = confine::join(root, "meta/episodes.jsonl", "meta/episodes.jsonl")?;
    let mut episodes = Vec::new();
    for line in read_jsonl(&path)? {
        let get = |key: &str| {
            line.get(key)
                .and_then(Value::as_u64)
                .ok_or_else(|| Error::format(&path, format!("a line has no `{key}`")))
        };
        let index = get("episode_index")? as usize;
        let length = get("length")? as usize;
        let chunk = index / info.chunks_size.max(1);
        let file = expand_template(
            &info.data_path,
            &[
                ("episode_chunk", chunk),
                ("episode_index", index),
                ("chunk_index", chunk),
            ],
        );
        episodes.push(EpisodeEntry {
            index,
            length,
            tasks: string_list(line.get("tasks")),
            data_file: confine::join(root, &file, "data_path")?,
            videos: v2_video_segments(root, info, videos, index, chunk)?,
        });
    }
    episodes.sort_by_key(|e| e.index);
    Ok(episodes)
}

/// The parquet files under `dir` of the dataset at `root`, each confined to it; symlinked folders
/// are not entered, so a link loop cannot hang the walk.
fn parquet_files_under(root: &Path, dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let entry = entry.map_err(|e| Error::io(&d, e))?;
            let p = entry.path();
            let kind = entry.file_type().map_err(|e| Error::io(&p, e))?;
            if kind.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "parquet") {
                confine::check_file(root, &p, "meta/episodes")?;
                files.push(p);
            }
        }
    }
    files.sort();
    Ok(files)
}

fn read_tasks_parquet(root: &Path) -> Result<Vec<String>> {
    let path = confine::join(root, "meta/tasks.parquet", "meta/tasks.parquet")?;
    let (_, batches) = read_parquet(&path)?;
    let count = batches.iter().map(|b| b.num_rows()).sum();
    let mut tasks = Vec::new();
    for batch in &batches {
        let indices = to_i64_values(column(batch, "task_index", &path)?, "task_index", &path)?;
        let names = batch
            .column_by_name("task")
            .or_else(|| batch.column_by_name("__index_level_0__"))
            .ok_or_else(|| {
                Error::format(&path, "no task column (`task` or `__index_level_0__`)")
            })?;
        let names = arrow::compute::cast(names, &arrow::datatypes::DataType::Utf8)
            .map_err(|e| Error::arrow(&path, e))?;
        let names = names.as_string::<i32>();
        for (row, index) in indices.iter().enumerate() {
            place_task(
                &mut tasks,
                *index,
                count,
                names.value(row).to_string(),
                &path,
            )?;
        }
    }
    Ok(tasks)
}

fn read_episodes_parquet(root: &Path, info: &Info, videos: &[String]) -> Result<Vec<EpisodeEntry>> {
    let dir = confine::join(root, "meta/episodes", "meta/episodes")?;
    let files = parquet_files_under(root, &dir)?;
    if files.is_empty() {
        return Err(Error::format(
            &dir,
            "no episode metadata parquet files (meta/episodes/chunk-*/file-*.parquet)",
        ));
    }
    let video_columns = |name: &str| {
        ["chunk_index", "file_index", "from_timestamp"].map(|key| format!("videos/{name}/{key}"))
    };
    let mut needed: Vec<String> = [
        "episode_index",
        "length",
        "data/chunk_index",
        "data/file_index",
        "tasks",
    ]
    .map(str::to_string)
    .to_vec();
    needed.extend(videos.iter().flat_map(|v| video_columns(v)));
    let needed: Vec<&str> = needed.iter().map(String::as_str).collect();
    let video_template = video_template(root, info, videos)?;
    let mut episodes = Vec::new();
    for path in files {
        for batch in &read_parquet_columns(&path, &needed)? {
            let ints = |name: &str| -> Result<Vec<i64>> {
                to_i64_values(column(batch, name, &path)?, name, &path)
            };
            let (index, length, chunk, file) = (
                ints("episode_index")?,
                ints("length")?,
                ints("data/chunk_index")?,
                ints("data/file_index")?,
            );
            let tasks = batch
                .column_by_name("tasks")
                .and_then(|t| t.as_list_opt::<i32>().cloned());
            // Per video feature: chunk, file and start time of every row.
            let mut segments = Vec::new();
            for name in videos {
                let [chunk, file, from] = video_columns(name);
                segments.push((
                    name,
                    ints(&chunk)?,
                    ints(&file)?,
                    to_f64_values(column(batch, &from, &path)?, &from, &path)?,
                ));
            }
            for row in 0..batch.num_rows() {
                let task_list = tasks
                    .as_ref()
                    .map(|t| {
                        let values = t.value(row);
                        values
                            .as_string_opt::<i32>()
                            .map(|s| s.iter().flatten().map(str::to_string).collect())
                            .unwrap_or_default()
                    })
                    .unwrap_or_default();
                let data = expand_template(
                    &info.data_path,
                    &[
                        ("chunk_index", chunk[row] as usize),
                        ("file_index", file[row] as usize),
                    ],
                );
                let videos = segments
                    .iter()
                    .map(|(name, chunk, file, from)| {
                        let file = expand_template(
                            video_template.unwrap_or_default(),
                            &[
                                ("chunk_index", chunk[row] as usize),
                                ("file_index", file[row] as usize),
                            ],
                        );
                        Ok(VideoSegment {
                            file: confine::join(
                                root,
                                &file.replace("{video_key}", name),
                                "video_path",
                            )?,
                            from_s: from[row],
                        })
                    })
                    .collect::<Result<_>>()?;
                episodes.push(EpisodeEntry {
                    index: index[row] as usize,
                    length: length[row] as usize,
                    tasks: task_list,
                    data_file: confine::join(root, &data, "data_path")?,
                    videos,
                });
            }
        }
    }
    episodes.sort_by_key(|e| e.index);
    Ok(episodes)
}

/// Reads runs of a dataset's episodes ([`EpisodeReader::read_range`]), keeping the last data file's
/// parsed footer between runs: a merge reads many short runs from the same few files.
pub struct EpisodeReader<'a> {
    dataset: &'a LeRobotDataset,
    footer: Option<(PathBuf, ArrowReaderMetadata)>,
    /// Per video feature, the decoder the last episode left (the next one of its file goes on).
    cursors: Vec<Option<VideoCursor>>,
}

impl EpisodeReader<'_> {
    /// Reads the episodes at positions `range` of the dataset's episodes in order and hands each to
    /// `sink` (see [`LeRobotDataset::read_episode_range`]).
    pub fn read_range<E: From<Error>>(
        &mut self,
        range: std::ops::Range<usize>,
        input: usize,
        mut sink: impl FnMut(Episode) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        let dataset = self.dataset;
        let mut current: Option<(PathBuf, RecordBatch, Vec<i64>)> = None;
        let start = range.start.min(dataset.episodes.len());
        let end = range.end.min(dataset.episodes.len());
        let mut from: usize = dataset.episodes[..start].iter().map(|e| e.length).sum();
        for (position, entry) in dataset.episodes.iter().enumerate().take(end).skip(start) {
            if current
                .as_ref()
                .is_none_or(|(path, _, _)| *path != entry.data_file)
            {
                let (schema, batches) = match dataset.file_rows(position, end) {
                    None => read_parquet(&entry.data_file)?,
                    Some(rows) => {
                        if self
                            .footer
                            .as_ref()
                            .is_none_or(|(p, _)| *p != entry.data_file)
                        {
                            let footer = read_parquet_footer(&entry.data_file)?;
                            self.footer = Some((entry.data_file.clone(), footer));
                        }
                        let footer = self.footer.as_ref().map(|(_, f)| f);
                        read_parquet_rows(&entry.data_file, footer, Some(rows))?
                    }
                };
                let table = concat_batches(&schema, &batches)
                    .map_err(|e| Error::arrow(&entry.data_file, e))?;
                let episode_column = to_i64_values(
                    column(&table, "episode_index", &entry.data_file)?,
                    "episode_index",
                    &entry.data_file,
                )?;
                current = Some((entry.data_file.clone(), table, episode_column));
            }
            let Some((path, table, episode_column)) = current.as_ref() else {
                continue;
            };
            let rows: Vec<usize> = episode_column
                .iter()
                .enumerate()
                .filter(|(_, e)| **e == entry.index as i64)
                .map(|(i, _)| i)
                .collect();
            // An episode cut to its verified prefix needs that many rows, any other its length.
            let wanted = dataset.read_length(entry);
            let cut = dataset.prefixes.contains_key(&entry.index);
            if rows.len() != entry.length && !(cut && rows.len() >= wanted) {
                return Err(Error::format(
                    path,
                    format!(
                        "episode {} has {} rows but the metadata says length {}",
                        entry.index,
                        rows.len(),
                        entry.length
                    ),
                )
                .into());
            }
            let rows = &rows[..wanted];
            let contiguous = rows.windows(2).all(|w| w[1] == w[0] + 1);
            let rows_table = match (rows.first(), contiguous) {
                (Some(first), true) => table.slice(*first, rows.len()),
                _ => {
                    let indices =
                        arrow::array::UInt32Array::from_iter_values(rows.iter().map(|r| *r as u32));
                    arrow::compute::take_record_batch(table, &indices)
                        .map_err(|e| Error::arrow(path, e))?
                }
            };
            let episode = dataset.episode_from_rows(
                entry,
                &rows_table,
                path,
                EpisodeOrigin {
                    input,
                    source_episode: entry.index,
                    from_frame: from,
                    to_frame: from + wanted,
                },
                &mut self.cursors,
            )?;
            from += entry.length;
            sink(episode)?;
        }
        Ok(())
    }
}
