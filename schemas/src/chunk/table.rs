//! `dpdata/chunks.json` and `dpdata/chunks/file-NNN.parquet`: the chunk spec, normalizers, stats and rows.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float32Array, Int64Array, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use super::build::{ChunkNormalizers, ChunkRows, ChunkSpec, ChunkStats, ChunkSummary};
use crate::arrow_util::{
    column, fixed_list_bool, fixed_list_f32, fixed_list_i64, fixed_list_type, read_parquet,
    to_bool_values, to_f32_values, to_i64_values, Dictionary, RowGroupWriter,
};
use crate::lerobot::info::EPISODES_PER_FILE;
use crate::stats::VectorStats;
use crate::{Error, Result};

/// The format tag of `chunks.json`.
pub const CHUNKS_FORMAT: &str = "dpdata.chunks/1";

/// Summary statistics as written for people (the mergeable state is beside it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatsView {
    /// Per-dim minimum.
    pub min: Vec<f64>,
    /// Per-dim maximum.
    pub max: Vec<f64>,
    /// Per-dim mean.
    pub mean: Vec<f64>,
    /// Per-dim population std.
    pub std: Vec<f64>,
    /// Per-dim 1% quantile.
    pub q01: Vec<f64>,
    /// Per-dim 99% quantile.
    pub q99: Vec<f64>,
    /// Values per dim.
    pub count: u64,
}

impl From<&VectorStats> for StatsView {
    fn from(stats: &VectorStats) -> Self {
        let s = stats.summary();
        let q = |key: &str| s.get(key).map(<[f64]>::to_vec).unwrap_or_default();
        StatsView {
            q01: q("q01"),
            q99: q("q99"),
            min: s.min,
            max: s.max,
            mean: s.mean,
            std: s.std,
            count: s.count,
        }
    }
}

/// Summaries of observation and action stats.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkStatsView {
    /// Observation rows.
    pub obs: StatsView,
    /// Encoded action rows.
    pub action: StatsView,
}

/// The content of `dpdata/chunks.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunksFile {
    /// Always [`CHUNKS_FORMAT`].
    pub format: String,
    /// How the rows were cut.
    pub spec: ChunkSpec,
    /// The normalizers applied to `obs` and `action`.
    pub normalizers: ChunkNormalizers,
    /// Stats summaries of the unnormalized encoded values.
    pub stats: ChunkStatsView,
    /// The mergeable stats state (count, mean, M2, min, max, sketch per dim).
    pub mergeable_stats: ChunkStats,
    /// Number of chunk rows.
    pub rows: usize,
    /// The chunk parquet files, relative to the dataset root.
    pub files: Vec<String>,
    /// Whether the rows carry a sampling `weight` column (mode balancing).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub weighted: bool,
}

impl ChunksFile {
    /// Describes the chunk table stored in `files`.
    pub fn new(set: &ChunkSummary, files: Vec<String>) -> ChunksFile {
        ChunksFile {
            format: CHUNKS_FORMAT.into(),
            spec: set.spec.clone(),
            normalizers: set.normalizers.clone(),
            stats: ChunkStatsView {
                obs: (&set.stats.obs).into(),
                action: (&set.stats.action).into(),
            },
            mergeable_stats: set.stats.clone(),
            rows: set.rows,
            files,
            weighted: set.weighted,
        }
    }

    /// Reads `chunks.json`.
    pub fn read(path: &Path) -> Result<ChunksFile> {
        let text = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let file: ChunksFile = serde_json::from_slice(&text).map_err(|e| Error::json(path, e))?;
        if file.format != CHUNKS_FORMAT {
            return Err(Error::format(
                path,
                format!("format `{}` is not `{CHUNKS_FORMAT}`", file.format),
            ));
        }
        Ok(file)
    }
}

fn chunk_schema(spec: &ChunkSpec, weighted: bool) -> Arc<Schema> {
    let (to, tp) = (spec.obs_horizon, spec.pred_horizon);
    let weight = weighted.then(|| Field::new("weight", DataType::Float32, false));
    Arc::new(Schema::new(
        [
            Field::new("episode_index", DataType::Int64, false),
            Field::new("frame_index", DataType::Int64, false),
            Field::new("index", DataType::Int64, false),
            Field::new(
                "obs",
                fixed_list_type(DataType::Float32, to * spec.obs_dim),
                false,
            ),
            Field::new(
                "action",
                fixed_list_type(DataType::Float32, tp * spec.codec.action_dim),
                false,
            ),
            Field::new("obs_is_pad", fixed_list_type(DataType::Boolean, to), false),
            Field::new(
                "action_is_pad",
                fixed_list_type(DataType::Boolean, tp),
                false,
            ),
            Field::new("obs_index", fixed_list_type(DataType::Int64, to), false),
        ]
        .into_iter()
        .chain(weight)
        .collect::<Vec<_>>(),
    ))
}

/// A chunk table written one row group per episode, as the episodes come, in files of at most
/// [`EPISODES_PER_FILE`] row groups (`file-000.parquet`, `file-001.parquet`, ... in one folder).
pub struct ChunkTableWriter {
    folder: PathBuf,
    writer: RowGroupWriter,
    /// Row groups in the open file.
    groups: usize,
    /// Names of the files started, in row order.
    files: Vec<String>,
    schema: Arc<Schema>,
    spec: ChunkSpec,
    weighted: bool,
}

/// The name of the chunk table's `index`-th file.
fn table_file_name(index: usize) -> String {
    format!("file-{index:03}.parquet")
}

impl ChunkTableWriter {
    /// Starts the table in `folder` for rows cut by `spec` (with a `weight` column when
    /// `weighted`); its first file is created even if no row comes.
    pub fn create(folder: &Path, spec: &ChunkSpec, weighted: bool) -> Result<ChunkTableWriter> {
        std::fs::create_dir_all(folder).map_err(|e| Error::io(folder, e))?;
        let schema = chunk_schema(spec, weighted);
        let name = table_file_name(0);
        Ok(ChunkTableWriter {
            writer: RowGroupWriter::create(Dictionary::Off, &folder.join(&name), schema.clone())?,
            folder: folder.to_path_buf(),
            groups: 0,
            files: vec![name],
            schema,
            spec: spec.clone(),
            weighted,
        })
    }

    /// Writes one episode's rows as a row group (nothing for an episode without rows).
    pub fn write_episode(&mut self, rows: ChunkRows) -> Result<()> {
        let path = self.writer.path().to_path_buf();
        if rows.is_empty() {
            return Ok(());
        }
        let weights = if self.weighted { rows.len() } else { 0 };
        if rows.weight.len() != weights {
            return Err(Error::invalid(
                path.display().to_string(),
                format!(
                    "{} weights for {} chunk rows",
                    rows.weight.len(),
                    rows.len()
                ),
            ));
        }
        let spec = &self.spec;
        let (to, tp) = (spec.obs_horizon, spec.pred_horizon);
        let (w_obs, w_act) = (to * spec.obs_dim, tp * spec.codec.action_dim);
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(rows.episode_index)),
            Arc::new(Int64Array::from(rows.frame_index)),
            Arc::new(Int64Array::from(rows.index)),
            fixed_list_f32(rows.obs, w_obs)?,
            fixed_list_f32(rows.action, w_act)?,
            fixed_list_bool(rows.obs_is_pad, to)?,
            fixed_list_bool(rows.action_is_pad, tp)?,
            fixed_list_i64(rows.obs_index, to)?,
        ];
        if self.weighted {
            columns.push(Arc::new(Float32Array::from(rows.weight)));
        }
        let batch = RecordBatch::try_new(self.schema.clone(), columns)
            .map_err(|e| Error::arrow(&path, e))?;
        if self.groups == EPISODES_PER_FILE {
            let name = table_file_name(self.files.len());
            let next = RowGroupWriter::create(
                Dictionary::Off,
                &self.folder.join(&name),
                self.schema.clone(),
            )?;
            std::mem::replace(&mut self.writer, next).close()?;
            self.files.push(name);
            self.groups = 0;
        }
        self.writer.write(&batch)?;
        self.groups += 1;
        Ok(())
    }

    /// Writes the last footer; gives the names of the table's files, in row order.
    pub fn close(self) -> Result<Vec<String>> {
        self.writer.close()?;
        Ok(self.files)
    }
}

/// Reads chunk rows back from a parquet file.
pub fn read_chunk_rows(path: &Path) -> Result<ChunkRows> {
    let (_, batches) = read_parquet(path)?;
    let mut rows = ChunkRows::default();
    for batch in &batches {
        let i64s = |name: &str| to_i64_values(column(batch, name, path)?, name, path);
        let f32s = |name: &str| to_f32_values(column(batch, name, path)?, name, path);
        let bools = |name: &str| to_bool_values(column(batch, name, path)?, name, path);
        rows.episode_index.extend(i64s("episode_index")?);
        rows.frame_index.extend(i64s("frame_index")?);
        rows.index.extend(i64s("index")?);
        rows.obs.extend(f32s("obs")?);
        rows.action.extend(f32s("action")?);
        rows.obs_is_pad.extend(bools("obs_is_pad")?);
        rows.action_is_pad.extend(bools("action_is_pad")?);
        if let Some(weight) = batch.column_by_name("weight") {
            rows.weight
                .extend(to_f32_values(weight.as_ref(), "weight", path)?);
        }
        let obs_index = column(batch, "obs_index", path)?;
        let list = arrow::array::AsArray::as_fixed_size_list(obs_index.as_ref());
        rows.obs_index
            .extend(to_i64_values(list.values().as_ref(), "obs_index", path)?);
    }
    Ok(rows)
}
