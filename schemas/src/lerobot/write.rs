//! Writes a LeRobot v3.0 dataset: data parquet (one row group per episode, or per 16 MB of its
//! camera frames; files rolled at 100 MB),
//! `meta/tasks.parquet`, `meta/episodes/...`, `meta/stats.json`, `meta/info.json`.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryBuilder, Float32Array, Float64Array, Float64Builder, Int64Array, Int64Builder,
    ListBuilder, RecordBatch, StringArray, StringBuilder, StructArray,
};
use arrow::datatypes::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use rayon::prelude::*;
use serde_json::{json, Map, Value};

use super::hf::huggingface_metadata;
use super::info::{
    expand_template, info_json_v3, next_file_location, write_json_pretty, Totals,
    DATA_FILES_SIZE_IN_MB, DATA_PATH_V3, DEFAULT_COLUMNS, EPISODES_PATH_V3, EPISODES_PER_FILE,
};
use super::video_files::{VideoFiles, VideoPlace, VIDEO_PATH_V3};
use crate::arrow_util::{
    fixed_list_f32, fixed_list_type, write_row_groups, writer_properties, Dictionary,
    RowGroupWriter,
};
use crate::episode::{Column, DatasetSpec, Episode, EpisodeOrigin, FeatureShape};
use crate::frames::{FrameRef, Frames, SpilledFrames};
use crate::image_stats::channel_stats;
use crate::stats::{VectorStats, QUANTILES, SUMMARY_KEYS};
use crate::{Error, Result};
use dpdata_media::video::VideoSettings;

/// Statistics of one feature (or default column) over some frames.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// The feature.
    pub name: String,
    /// Per-dim (per-channel for images) stats.
    pub stats: VectorStats,
    /// Whether the feature is an image (stats nest as (C, 1, 1)).
    pub image: bool,
    /// The `count` LeRobot reports: frames, or sampled frames for images.
    pub count: u64,
}

impl FeatureStats {
    fn merge(&mut self, other: &FeatureStats) {
        self.stats.merge(&other.stats);
        self.count += other.count;
    }

    /// The stats as LeRobot's JSON: `min, max, mean, std, count, q01..q99`.
    pub fn to_json(&self) -> Value {
        let summary = self.stats.summary();
        let shape = |values: &[f64]| -> Value {
            if self.image {
                Value::Array(values.iter().map(|v| json!([[v]])).collect())
            } else {
                json!(values)
            }
        };
        let mut out = Map::new();
        for key in ["min", "max", "mean", "std"] {
            out.insert(key.into(), shape(summary.get(key).unwrap_or_default()));
        }
        out.insert("count".into(), json!([self.count]));
        for (key, _) in QUANTILES {
            out.insert(key.into(), shape(summary.get(key).unwrap_or_default()));
        }
        Value::Object(out)
    }
}

/// What was written about one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// Index in the dataset.
    pub episode_index: usize,
    /// Its task.
    pub task: String,
    /// Frames.
    pub length: usize,
    /// Data file location.
    pub chunk_index: usize,
    /// Data file location.
    pub file_index: usize,
    /// Global index of the first frame.
    pub from_index: usize,
    /// Global index after the last frame.
    pub to_index: usize,
    /// Where it came from.
    pub origin: EpisodeOrigin,
    /// Where its camera frames went, per camera, when they are stored as video.
    pub videos: Vec<VideoPlace>,
}

/// Episodes per row group of `meta/episodes`.
const EPISODES_PER_META_GROUP: usize = 10;

/// Camera bytes after which an episode's rows go on in a new row group of the data parquet, so a
/// long camera episode is built, written and read back a slice at a time.
const ROW_GROUP_IMAGE_BYTES: usize = 16 << 20;

/// `meta/episodes`, written a row group at a time as episodes arrive, so no episode's statistics
/// are held past its group.
struct EpisodesFile {
    writer: RowGroupWriter,
    schema: Arc<Schema>,
    location: (usize, usize),
    episodes: usize,
}

struct OpenFile {
    writer: ArrowWriter<File>,
    path: PathBuf,
    episodes: usize,
}

/// Streams episodes into a LeRobot v3.0 dataset folder.
pub struct LeRobotWriter {
    root: PathBuf,
    spec: DatasetSpec,
    schema: Arc<Schema>,
    open: Option<OpenFile>,
    location: (usize, usize),
    tasks: BTreeMap<String, usize>,
    episodes: Vec<EpisodeMeta>,
    total_frames: usize,
    /// The statistics of the last episodes written, not yet in `meta/episodes`.
    pending: Vec<Vec<FeatureStats>>,
    episodes_file: Option<EpisodesFile>,
    /// Where the next `meta/episodes` file goes.
    episodes_location: (usize, usize),
    /// Every written episode's statistics merged, in episode order.
    global: Option<Vec<FeatureStats>>,
    /// The cameras' video files, when they are stored as video.
    video: Option<VideoFiles>,
}

/// The data parquet's schema: every feature, or the vectors only when the cameras are video.
fn data_schema(spec: &DatasetSpec, cameras_as_video: bool) -> Arc<Schema> {
    let mut spec = spec.clone();
    if cameras_as_video {
        spec.features
            .retain(|f| matches!(f.shape, FeatureShape::Vector { .. }));
    }
    parquet_schema(&spec)
}

fn parquet_schema(spec: &DatasetSpec) -> Arc<Schema> {
    let mut fields: Vec<Field> = spec
        .features
        .iter()
        .map(|f| match f.shape {
            FeatureShape::Vector { dim: 1 } => Field::new(&f.name, DataType::Float32, true),
            FeatureShape::Vector { dim } => {
                Field::new(&f.name, fixed_list_type(DataType::Float32, dim), true)
            }
            FeatureShape::Image { .. } => {
                Field::new(&f.name, DataType::Struct(image_fields()), true)
            }
        })
        .collect();
    for (name, dtype) in DEFAULT_COLUMNS {
        let data_type = if dtype == "float32" {
            DataType::Float32
        } else {
            DataType::Int64
        };
        fields.push(Field::new(name, data_type, true));
    }
    let metadata = [("huggingface".to_string(), huggingface_metadata(spec))]
        .into_iter()
        .collect();
    Arc::new(Schema::new_with_metadata(fields, metadata))
}

fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

impl LeRobotWriter {
    /// Starts a dataset in the (empty) folder `root`.
    pub fn create(root: &Path, spec: DatasetSpec) -> Result<LeRobotWriter> {
        if spec.fps == 0 {
            return Err(Error::invalid("dataset", "fps must be positive"));
        }
        Ok(LeRobotWriter {
            root: root.to_path_buf(),
            schema: data_schema(&spec, false),
            spec,
            open: None,
            location: (0, 0),
            tasks: BTreeMap::new(),
            episodes: Vec::new(),
            total_frames: 0,
            pending: Vec::new(),
            episodes_file: None,
            episodes_location: (0, 0),
            global: None,
            video: None,
        })
    }

    /// Stores the camera features as video with `settings` (before any episode is written).
    pub fn store_cameras_as_video(&mut self, settings: VideoSettings) -> Result<()> {
        if !self.episodes.is_empty() {
            return Err(Error::invalid(
                "dataset",
                "the camera storage is chosen before the first episode",
            ));
        }
        self.schema = data_schema(&self.spec, true);
        self.video = Some(VideoFiles::new(&self.root, &self.spec, settings));
        Ok(())
    }

    /// The spec being written.
    pub fn spec(&self) -> &DatasetSpec {
        &self.spec
    }

    /// Episodes written so far.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// Appends episodes in order; tables and stats are built in parallel, rows written in order.
    pub fn write_episodes(&mut self, episodes: Vec<Episode>) -> Result<()> {
        let prepared = PreparedEpisode::all(&self.spec, episodes)?;
        self.write_prepared(prepared)
    }

    /// Appends episodes whose statistics are already computed, in order.
    pub fn write_prepared(&mut self, episodes: Vec<PreparedEpisode>) -> Result<()> {
        for prepared in episodes {
            let videos = match &mut self.video {
                Some(video) => video.append(&|feature| prepared.frames(feature))?,
                None => Vec::new(),
            };
            let episode_index = self.episodes.len();
            let next_task = self.tasks.len();
            let task_index = *self
                .tasks
                .entry(prepared.episode.task.clone())
                .or_insert(next_task);
            let from = self.total_frames;
            let place = (episode_index, task_index, from);
            let cameras_as_video = self.video.is_some();
            let (chunk_index, file_index) = self.location;
            for rows in row_groups(&self.spec, &prepared, cameras_as_video) {
                let batch = build_rows(
                    &self.spec,
                    &self.schema,
                    &prepared,
                    rows,
                    place,
                    cameras_as_video,
                )?;
                let open = self.open_file()?;
                open.writer
                    .write(&batch)
                    .map_err(|e| Error::parquet(&open.path, e))?;
                open.writer
                    .flush()
                    .map_err(|e| Error::parquet(&open.path, e))?;
            }
            let PreparedEpisode {
                episode, mut stats, ..
            } = prepared;
            stats.extend(default_stats(self.spec.fps, episode.length, place));
            let open = self.open_file()?;
            open.episodes += 1;
            let full = open.writer.bytes_written() as u64 >= DATA_FILES_SIZE_IN_MB * 1024 * 1024
                || open.episodes == EPISODES_PER_FILE;
            self.total_frames += episode.length;
            let meta = EpisodeMeta {
                episode_index,
                task: episode.task,
                length: episode.length,
                chunk_index,
                file_index,
                from_index: from,
                to_index: from + episode.length,
                origin: episode.origin,
                videos,
            };
            match &mut self.global {
                None => self.global = Some(stats.clone()),
                Some(all) => all.iter_mut().zip(&stats).for_each(|(a, b)| a.merge(b)),
            }
            self.episodes.push(meta);
            self.pending.push(stats);
            if self.pending.len() == EPISODES_PER_META_GROUP {
                self.write_pending_meta()?;
            }
            if full {
                self.close_file()?;
                self.location = next_file_location(self.location);
            }
        }
        Ok(())
    }

    fn open_file(&mut self) -> Result<&mut OpenFile> {
        if self.open.is_none() {
            let (chunk_index, file_index) = self.location;
            let path = self.root.join(expand_template(
                DATA_PATH_V3,
                &[("chunk_index", chunk_index), ("file_index", file_index)],
            ));
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
            }
            let file = File::create(&path).map_err(|e| Error::io(&path, e))?;
            let writer = ArrowWriter::try_new(
                file,
                self.schema.clone(),
                Some(writer_properties(Dictionary::On)),
            )
            .map_err(|e| Error::parquet(&path, e))?;
            self.open = Some(OpenFile {
                writer,
                path,
                episodes: 0,
            });
        }
        self.open
            .as_mut()
            .ok_or_else(|| Error::invalid("dataset", "no open data file"))
    }

    fn close_file(&mut self) -> Result<()> {
        if let Some(open) = self.open.take() {
            open.writer
                .close()
                .map_err(|e| Error::parquet(&open.path, e))?;
        }
        Ok(())
    }
}

/// An episode checked against the spec with its feature statistics computed: the costly part of
/// writing it (images are decoded for their stats), independent of where in the dataset it lands, so
/// it can run on any thread.
#[derive(Debug, Clone)]
pub struct PreparedEpisode {
    episode: Episode,
    stats: Vec<FeatureStats>,
    spilled: Option<SpilledColumns>,
}

/// Image columns of one episode whose frames are in a spill file.
#[derive(Debug, Clone)]
pub struct SpilledColumns {
    /// The spill file.
    pub store: Arc<SpilledFrames>,
    /// Per spilled feature (its index in the spec), the place of each of its frames.
    pub columns: Vec<(usize, Vec<FrameRef>)>,
}

impl PreparedEpisode {
    /// Validates `episode` against `spec` (errors say `context`) and computes its statistics.
    pub fn new(spec: &DatasetSpec, episode: Episode, context: &str) -> Result<PreparedEpisode> {
        episode.validate(spec, context)?;
        Self::with_stats(spec, episode, None, context)
    }

    /// [`PreparedEpisode::new`] for an episode whose image columns in `spilled` are empty
    /// placeholders, their frames in a spill file.
    pub fn spilled(
        spec: &DatasetSpec,
        episode: Episode,
        spilled: SpilledColumns,
        context: &str,
    ) -> Result<PreparedEpisode> {
        let apart: Vec<usize> = spilled.columns.iter().map(|(f, _)| *f).collect();
        for (feature, places) in &spilled.columns {
            let image = spec
                .features
                .get(*feature)
                .filter(|f| matches!(f.shape, FeatureShape::Image { .. }));
            match image {
                Some(_) if places.len() == episode.length => {}
                Some(f) => {
                    return Err(Error::invalid(
                        format!("{context}, feature `{}`", f.name),
                        format!("{} frames for {} rows", places.len(), episode.length),
                    ))
                }
                None => {
                    return Err(Error::invalid(
                        context,
                        format!("spilled frames for feature {feature}, not an image feature"),
                    ))
                }
            }
        }
        episode.validate_apart(spec, context, &apart)?;
        Self::with_stats(spec, episode, Some(spilled), context)
    }

    fn with_stats(
        spec: &DatasetSpec,
        episode: Episode,
        spilled: Option<SpilledColumns>,
        context: &str,
    ) -> Result<PreparedEpisode> {
        let mut prepared = PreparedEpisode {
            episode,
            stats: Vec::new(),
            spilled,
        };
        let mut stats = Vec::new();
        for (index, feature) in spec.features.iter().enumerate() {
            let column = &prepared.episode.columns[index];
            let (s, image, count) = match (&feature.shape, column, prepared.frames(index)) {
                (FeatureShape::Vector { dim }, Column::Vector(values), _) => {
                    let mut s = VectorStats::new(*dim);
                    s.push_rows(values);
                    (s, false, prepared.episode.length as u64)
                }
                (FeatureShape::Image { channels, .. }, Column::Image(_), Some(frames)) => {
                    let (s, count) = channel_stats(
                        frames,
                        *channels,
                        &format!("{context}, feature `{}`", feature.name),
                    )?;
                    (s, true, count)
                }
                _ => {
                    return Err(Error::invalid(
                        context,
                        format!("feature `{}` has the wrong column kind", feature.name),
                    ))
                }
            };
            stats.push(FeatureStats {
                name: feature.name.clone(),
                stats: s,
                image,
                count,
            });
        }
        prepared.stats = stats;
        Ok(prepared)
    }

    /// Prepares `episodes` in parallel, keeping their order.
    pub fn all(spec: &DatasetSpec, episodes: Vec<Episode>) -> Result<Vec<PreparedEpisode>> {
        episodes
            .into_par_iter()
            .map(|episode| {
                let origin = &episode.origin;
                let context = format!(
                    "input {} source episode {}",
                    origin.input, origin.source_episode
                );
                PreparedEpisode::new(spec, episode, &context)
            })
            .collect()
    }

    /// The episode (a spilled image column is an empty placeholder: see [`PreparedEpisode::frames`]).
    pub fn episode(&self) -> &Episode {
        &self.episode
    }

    /// The frames of image feature `index`, held or spilled.
    pub fn frames(&self, index: usize) -> Option<Frames<'_>> {
        let spilled = self.spilled.as_ref().and_then(|s| {
            s.columns
                .iter()
                .find(|(f, _)| *f == index)
                .map(|(_, places)| Frames::Spilled(&s.store, places))
        });
        match (spilled, self.episode.columns.get(index)) {
            (Some(frames), _) => Some(frames),
            (None, Some(Column::Image(frames))) => Some(Frames::Held(frames)),
            _ => None,
        }
    }
}

/// The row ranges of `prepared`'s data parquet row groups: the whole episode, or a new group after
/// each [`ROW_GROUP_IMAGE_BYTES`] of camera frames in the parquet.
fn row_groups(
    spec: &DatasetSpec,
    prepared: &PreparedEpisode,
    cameras_as_video: bool,
) -> Vec<std::ops::Range<usize>> {
    let n = prepared.episode.length;
    let cameras: Vec<Frames> = if cameras_as_video {
        Vec::new()
    } else {
        (0..spec.features.len())
            .filter(|&f| matches!(spec.features[f].shape, FeatureShape::Image { .. }))
            .filter_map(|f| prepared.frames(f))
            .collect()
    };
    let mut groups = Vec::new();
    let (mut start, mut bytes) = (0, 0);
    for row in 0..n {
        bytes += cameras.iter().map(|c| c.byte_len(row)).sum::<usize>();
        if bytes >= ROW_GROUP_IMAGE_BYTES {
            groups.push(start..row + 1);
            (start, bytes) = (row + 1, 0);
        }
    }
    if start < n || groups.is_empty() {
        groups.push(start..n);
    }
    groups
}

/// The record batch of one episode's `rows` at its place in the dataset (index, task index, first
/// frame). With `cameras_as_video` the image columns are left out.
fn build_rows(
    spec: &DatasetSpec,
    schema: &Arc<Schema>,
    prepared: &PreparedEpisode,
    rows: std::ops::Range<usize>,
    (episode_index, task_index, from): (usize, usize, usize),
    cameras_as_video: bool,
) -> Result<RecordBatch> {
    let episode = &prepared.episode;
    let n = rows.len();
    let context = format!("episode {episode_index}");
    let mut columns: Vec<ArrayRef> = Vec::new();
    for (index, (feature, column)) in spec.features.iter().zip(&episode.columns).enumerate() {
        match (&feature.shape, column, prepared.frames(index)) {
            (FeatureShape::Vector { dim }, Column::Vector(values), _) => {
                let values = values[rows.start * dim..rows.end * dim].to_vec();
                columns.push(if *dim == 1 {
                    Arc::new(Float32Array::from(values))
                } else {
                    fixed_list_f32(values, *dim)?
                });
            }
            (FeatureShape::Image { .. }, Column::Image(_), _) if cameras_as_video => {}
            (FeatureShape::Image { .. }, Column::Image(_), Some(frames)) => {
                let size = rows.clone().map(|i| frames.byte_len(i)).sum();
                let mut bytes = BinaryBuilder::with_capacity(n, size);
                let mut scratch = Vec::new();
                for i in rows.clone() {
                    frames.with(i, &mut scratch, |frame| {
                        bytes.append_value(frame);
                        Ok(())
                    })?;
                }
                let paths = StringArray::from_iter_values(
                    rows.clone().map(|i| format!("frame-{i:06}.png")),
                );
                let array = StructArray::try_new(
                    image_fields(),
                    vec![Arc::new(bytes.finish()), Arc::new(paths)],
                    None,
                )
                .map_err(|e| Error::invalid(&context, e.to_string()))?;
                columns.push(Arc::new(array));
            }
            _ => {
                return Err(Error::invalid(
                    &context,
                    format!("feature `{}` has the wrong column kind", feature.name),
                ))
            }
        }
    }
    let (start, end) = (rows.start as i64, rows.end as i64);
    columns.push(Arc::new(Float32Array::from_iter_values(
        rows.clone().map(|i| timestamp(i, spec.fps)),
    )));
    columns.push(Arc::new(Int64Array::from_iter_values(start..end)));
    columns.push(Arc::new(Int64Array::from(vec![episode_index as i64; n])));
    columns.push(Arc::new(Int64Array::from_iter_values(
        from as i64 + start..from as i64 + end,
    )));
    columns.push(Arc::new(Int64Array::from(vec![task_index as i64; n])));
    RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::invalid(&context, e.to_string()))
}

/// The `timestamp` of frame `i` of an episode, as the data parquet stores it.
fn timestamp(i: usize, fps: u32) -> f32 {
    i as f32 / fps as f32
}

/// The stats of the default columns of an episode of `n` frames at its place in the dataset
/// (index, task index, first frame).
fn default_stats(
    fps: u32,
    n: usize,
    (episode_index, task_index, from): (usize, usize, usize),
) -> Vec<FeatureStats> {
    let defaults: [Vec<f64>; 5] = [
        (0..n).map(|i| f64::from(timestamp(i, fps))).collect(),
        (0..n).map(|i| i as f64).collect(),
        vec![episode_index as f64; n],
        (from..from + n).map(|i| i as f64).collect(),
        vec![task_index as f64; n],
    ];
    DEFAULT_COLUMNS
        .iter()
        .zip(defaults)
        .map(|((name, _), values)| {
            let mut s = VectorStats::new(1);
            values.iter().for_each(|v| s.dims[0].push(*v));
            FeatureStats {
                name: (*name).into(),
                stats: s,
                image: false,
                count: n as u64,
            }
        })
        .collect()
}

impl LeRobotWriter {
    /// Closes the data files and writes the metadata files. Returns the episodes written.
    pub fn finish(mut self) -> Result<Vec<EpisodeMeta>> {
        self.close_file()?;
        let meta = self.root.join("meta");
        std::fs::create_dir_all(&meta).map_err(|e| Error::io(&meta, e))?;
        self.write_tasks(&meta.join("tasks.parquet"))?;
        if self.episodes.is_empty() {
            return Err(Error::invalid("dataset", "no episodes to write"));
        }
        self.write_pending_meta()?;
        if let Some(file) = self.episodes_file.take() {
            file.writer.close()?;
        }
        let stats: Map<String, Value> = self
            .global
            .take()
            .unwrap_or_default()
            .iter()
            .map(|f| (f.name.clone(), f.to_json()))
            .collect();
        write_json_pretty(&meta.join("stats.json"), &Value::Object(stats))?;
        let totals = Totals {
            episodes: self.episodes.len(),
            frames: self.total_frames,
            tasks: self.tasks.len(),
        };
        let mut info = info_json_v3(&self.spec, totals);
        if let Some(video) = self.video.take() {
            let infos = video.finish()?;
            if let Some(features) = info.get_mut("features").and_then(Value::as_object_mut) {
                for (name, stream) in infos {
                    if let Some(feature) = features.get_mut(&name).and_then(Value::as_object_mut) {
                        feature.insert("dtype".into(), json!("video"));
                        feature.insert("info".into(), stream);
                    }
                }
            }
            info["video_path"] = json!(VIDEO_PATH_V3);
        }
        write_json_pretty(&meta.join("info.json"), &info)?;
        Ok(self.episodes)
    }

    fn write_tasks(&self, path: &Path) -> Result<()> {
        let mut by_index: Vec<(&String, &usize)> = self.tasks.iter().collect();
        by_index.sort_by_key(|(_, i)| **i);
        let pandas = json!({
            "index_columns": ["task"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "creator": {"library": "dpdata", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.3"
        });
        let schema = Arc::new(Schema::new_with_metadata(
            vec![
                Field::new("task_index", DataType::Int64, true),
                Field::new("task", DataType::Utf8, true),
            ],
            [("pandas".to_string(), pandas.to_string())]
                .into_iter()
                .collect(),
        ));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from_iter_values(
                    by_index.iter().map(|(_, i)| **i as i64),
                )),
                Arc::new(StringArray::from_iter_values(
                    by_index.iter().map(|(t, _)| t.as_str()),
                )),
            ],
        )
        .map_err(|e| Error::arrow(path, e))?;
        write_row_groups(Dictionary::On, path, schema, [batch])
    }

    /// Writes the episodes not yet in `meta/episodes` as one row group (the file is created with the
    /// first, whose statistics give the columns).
    fn write_pending_meta(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        if self.episodes_file.is_none() {
            self.episodes_file = Some(self.create_episodes_file()?);
        }
        let Some(file) = &mut self.episodes_file else {
            unreachable!("created above")
        };
        let metas = &self.episodes[self.episodes.len() - self.pending.len()..];
        let batch = episodes_batch(file.schema.clone(), file.location, metas, &self.pending)
            .map_err(|e| Error::arrow(file.writer.path(), e))?;
        file.writer.write(&batch)?;
        file.episodes += self.pending.len();
        self.pending.clear();
        if file.episodes >= EPISODES_PER_FILE {
            if let Some(full) = self.episodes_file.take() {
                full.writer.close()?;
            }
            self.episodes_location = next_file_location(self.episodes_location);
        }
        Ok(())
    }

    /// The next `meta/episodes` file, its columns from the first pending episode.
    fn create_episodes_file(&self) -> Result<EpisodesFile> {
        let (chunk_index, file_index) = self.episodes_location;
        let path = self.root.join(expand_template(
            EPISODES_PATH_V3,
            &[("chunk_index", chunk_index), ("file_index", file_index)],
        ));
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        let Some(first) = self.pending.first() else {
            return Err(Error::invalid("dataset", "no episodes to write"));
        };
        let mut fields = vec![
            Field::new("episode_index", DataType::Int64, true),
            Field::new(
                "tasks",
                DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))),
                true,
            ),
            Field::new("length", DataType::Int64, true),
            Field::new("data/chunk_index", DataType::Int64, true),
            Field::new("data/file_index", DataType::Int64, true),
            Field::new("dataset_from_index", DataType::Int64, true),
            Field::new("dataset_to_index", DataType::Int64, true),
        ];
        for name in self.video.iter().flat_map(VideoFiles::names) {
            for (key, data_type) in VIDEO_COLUMNS {
                fields.push(Field::new(format!("videos/{name}/{key}"), data_type, true));
            }
        }
        let list_of = |t: DataType| DataType::List(Arc::new(Field::new("item", t, true)));
        for f in first {
            for key in stat_keys() {
                let data_type = match (key, f.image) {
                    ("count", _) => list_of(DataType::Int64),
                    (_, true) => list_of(list_of(list_of(DataType::Float64))),
                    (_, false) => list_of(DataType::Float64),
                };
                fields.push(Field::new(
                    format!("stats/{}/{key}", f.name),
                    data_type,
                    true,
                ));
            }
        }
        fields.push(Field::new(
            "meta/episodes/chunk_index",
            DataType::Int64,
            true,
        ));
        fields.push(Field::new(
            "meta/episodes/file_index",
            DataType::Int64,
            true,
        ));
        let schema = Arc::new(Schema::new(fields));
        let writer = RowGroupWriter::create(Dictionary::On, &path, schema.clone())?;
        Ok(EpisodesFile {
            writer,
            schema,
            location: self.episodes_location,
            episodes: 0,
        })
    }
}

/// A camera's columns in `meta/episodes` when it is stored as video, as LeRobot names them.
const VIDEO_COLUMNS: [(&str, DataType); 4] = [
    ("chunk_index", DataType::Int64),
    ("file_index", DataType::Int64),
    ("from_timestamp", DataType::Float64),
    ("to_timestamp", DataType::Float64),
];

/// `min, max, mean, std, count, q01..q99`.
fn stat_keys() -> impl Iterator<Item = &'static str> {
    SUMMARY_KEYS[..4]
        .iter()
        .copied()
        .chain(["count"])
        .chain(SUMMARY_KEYS[4..].iter().copied())
}

/// One `meta/episodes` row group: the episodes of `group`, in the file at `location`.
fn episodes_batch(
    schema: Arc<Schema>,
    (chunk_index, file_index): (usize, usize),
    group: &[EpisodeMeta],
    stats: &[Vec<FeatureStats>],
) -> std::result::Result<RecordBatch, arrow::error::ArrowError> {
    let ints = |f: &dyn Fn(&EpisodeMeta) -> usize| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            group.iter().map(|e| f(e) as i64),
        ))
    };
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for e in group {
        tasks.values().append_value(&e.task);
        tasks.append(true);
    }
    let mut columns: Vec<ArrayRef> = vec![
        ints(&|e| e.episode_index),
        Arc::new(tasks.finish()),
        ints(&|e| e.length),
        ints(&|e| e.chunk_index),
        ints(&|e| e.file_index),
        ints(&|e| e.from_index),
        ints(&|e| e.to_index),
    ];
    let cameras = group.first().map_or(0, |e| e.videos.len());
    for camera in 0..cameras {
        let place = |e: &EpisodeMeta| e.videos.get(camera).cloned();
        columns.push(ints(&|e| place(e).map_or(0, |p| p.chunk_index)));
        columns.push(ints(&|e| place(e).map_or(0, |p| p.file_index)));
        let times = |f: &dyn Fn(&VideoPlace) -> f64| -> ArrayRef {
            Arc::new(Float64Array::from_iter_values(
                group.iter().map(|e| place(e).map_or(0.0, |p| f(&p))),
            ))
        };
        columns.push(times(&|p| p.from_timestamp));
        columns.push(times(&|p| p.to_timestamp));
    }
    let summaries: Vec<Vec<_>> = stats
        .iter()
        .map(|episode| episode.iter().map(|f| f.stats.summary()).collect())
        .collect();
    for (f_index, feature) in stats[0].iter().enumerate() {
        for key in stat_keys() {
            if key == "count" {
                let mut b = ListBuilder::new(Int64Builder::new());
                for episode in stats {
                    b.values().append_value(episode[f_index].count as i64);
                    b.append(true);
                }
                columns.push(Arc::new(b.finish()));
            } else if feature.image {
                let mut b =
                    ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
                for summary in &summaries {
                    for v in summary[f_index].get(key).unwrap_or_default() {
                        b.values().values().values().append_value(*v);
                        b.values().values().append(true);
                        b.values().append(true);
                    }
                    b.append(true);
                }
                columns.push(Arc::new(b.finish()));
            } else {
                let mut b = ListBuilder::new(Float64Builder::new());
                for summary in &summaries {
                    b.values()
                        .append_slice(summary[f_index].get(key).unwrap_or_default());
                    b.append(true);
                }
                columns.push(Arc::new(b.finish()));
            }
        }
    }
    columns.push(ints(&|_| chunk_index));
    columns.push(ints(&|_| file_index));
    RecordBatch::try_new(schema, columns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::FeatureSpec;
    use crate::frames::FrameSpill;
    use dpdata_media::images::encode_png;
    use parquet::file::reader::{FileReader, SerializedFileReader};

    /// A 640x480 frame of noise (incompressible: about 900 KB as PNG).
    fn noise_png(seed: u32) -> Vec<u8> {
        let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        let pixels: Vec<u8> = (0..640 * 480 * 3)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                state as u8
            })
            .collect();
        encode_png(&pixels, 640, 480, 3).expect("png")
    }

    fn write(root: &Path, spec: &DatasetSpec, prepared: PreparedEpisode) {
        let mut writer = LeRobotWriter::create(root, spec.clone()).expect("writer");
        writer.write_prepared(vec![prepared]).expect("write");
        writer.finish().expect("finish");
    }

    #[test]
    fn a_long_camera_episode_is_written_a_row_group_at_a_time_the_same_held_or_spilled() {
        let spec = DatasetSpec::new(
            10,
            vec![
                FeatureSpec::vector("observation.state", 2, None),
                FeatureSpec::image("observation.images.cam", 480, 640, 3),
            ],
        );
        let frames: Vec<Vec<u8>> = (0..24).map(noise_png).collect();
        let total: usize = frames.iter().map(Vec::len).sum();
        assert!(total > ROW_GROUP_IMAGE_BYTES, "{total} bytes of frames");
        let length = frames.len();
        let state: Vec<f32> = (0..length * 2).map(|v| v as f32 * 0.25).collect();
        let episode = |images: Vec<Vec<u8>>| Episode {
            task: "reach".into(),
            length,
            columns: vec![Column::Vector(state.clone()), Column::Image(images)],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: 0,
                from_frame: 0,
                to_frame: length,
            },
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let (held, spilled) = (dir.path().join("held"), dir.path().join("spilled"));
        for root in [&held, &spilled] {
            std::fs::create_dir_all(root).expect("mkdir");
        }
        let prepared = PreparedEpisode::new(&spec, episode(frames.clone()), "held").expect("held");
        write(&held, &spec, prepared);

        let mut spill = FrameSpill::create_in(&spilled).expect("spill");
        let places = frames
            .iter()
            .map(|f| spill.push(f).expect("push"))
            .collect();
        let spilled_columns = SpilledColumns {
            store: spill.finish().expect("finish"),
            columns: vec![(1, places)],
        };
        let prepared =
            PreparedEpisode::spilled(&spec, episode(Vec::new()), spilled_columns, "spilled")
                .expect("spilled");
        write(&spilled, &spec, prepared);

        // Every file the same, byte for byte.
        let files = |root: &Path| {
            let mut files = Vec::new();
            let mut folders = vec![root.to_path_buf()];
            while let Some(folder) = folders.pop() {
                for entry in std::fs::read_dir(&folder).expect("dir") {
                    let path = entry.expect("entry").path();
                    if path.is_dir() {
                        folders.push(path);
                    } else {
                        let name = path.strip_prefix(root).expect("inside").to_path_buf();
                        files.push((name, std::fs::read(&path).expect("read")));
                    }
                }
            }
            files.sort();
            files
        };
        let written = files(&held);
        assert_eq!(
            written.len(),
            5,
            "{:?}",
            written.iter().map(|f| &f.0).collect::<Vec<_>>()
        );
        assert!(
            written == files(&spilled),
            "the spilled episode's files differ"
        );

        // Two row groups (the first ends at the frame that passes the limit), read back whole.
        let data = held.join("data/chunk-000/file-000.parquet");
        let reader = SerializedFileReader::new(File::open(&data).expect("data")).expect("parquet");
        let rows: Vec<i64> = reader
            .metadata()
            .row_groups()
            .iter()
            .map(|g| g.num_rows())
            .collect();
        let mut bytes = 0;
        let first = frames
            .iter()
            .position(|f| {
                bytes += f.len();
                bytes >= ROW_GROUP_IMAGE_BYTES
            })
            .expect("past the limit")
            + 1;
        assert_eq!(rows, [first as i64, (length - first) as i64]);
        let dataset = super::super::LeRobotDataset::open(&held).expect("open");
        let mut read = Vec::new();
        dataset
            .read_episodes(0, |e: Episode| -> Result<()> {
                read.push(e);
                Ok(())
            })
            .expect("read");
        assert_eq!(read.len(), 1);
        assert_eq!(read[0].columns, episode(frames).columns);
    }
}
