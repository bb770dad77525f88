//! The episode table (polars): one row per episode built from the dataset's metadata alone (LeRobot's
//! episode list and per-episode stats, dpdata's manifest), lazily joined with `dpdata/modes.parquet`,
//! and selected with a polars SQL predicate (`mode = 1 AND length > 50`).

use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use arrow::datatypes::Float64Type;
use dpdata_modes::episodes::EpisodeModes;
use dpdata_schemas::arrow_util::{column, read_parquet, to_i64_values};
use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use polars::prelude::{
    col, AnyValue, Column, DataFrame, IntoLazy, JoinArgs, JoinType, LazyFrame, PlSmallStr,
};
use polars::sql::SQLContext;

/// The table name in SQL.
pub const TABLE: &str = "episodes";

/// A dataset's episode table, not yet collected.
pub struct EpisodeTable {
    dataset: PathBuf,
    frame: LazyFrame,
    columns: Vec<String>,
}

/// One episode's per-dim `(min, max)` of a feature, when its metadata has them.
type Range = Option<(Vec<f64>, Vec<f64>)>;

/// The per-dim `min`/`max` of one feature for every episode, from `meta/episodes/*.parquet`
/// (`stats/{feature}/min`), `None` where the metadata has none.
fn ranges(root: &Path, feature: &str, episodes: usize) -> anyhow::Result<Vec<Range>> {
    let mut out = vec![None; episodes];
    let meta = root.join("meta/episodes");
    if !meta.is_dir() {
        return Ok(out);
    }
    let mut files: Vec<PathBuf> = Vec::new();
    for chunk in std::fs::read_dir(&meta)? {
        let chunk = chunk?.path();
        if chunk.is_dir() {
            for file in std::fs::read_dir(&chunk)? {
                let file = file?.path();
                if file.extension().is_some_and(|e| e == "parquet") {
                    files.push(file);
                }
            }
        }
    }
    files.sort();
    for file in files {
        let (_, batches) = read_parquet(&file)?;
        for batch in &batches {
            let (Some(min), Some(max)) = (
                batch.column_by_name(&format!("stats/{feature}/min")),
                batch.column_by_name(&format!("stats/{feature}/max")),
            ) else {
                continue;
            };
            let index = to_i64_values(
                column(batch, "episode_index", &file)?,
                "episode_index",
                &file,
            )?;
            let values = |array: &dyn Array, row: usize| -> Option<Vec<f64>> {
                let list = array.as_list_opt::<i32>()?;
                if list.is_null(row) {
                    return None;
                }
                let item = list.value(row);
                let floats = item.as_primitive_opt::<Float64Type>()?;
                Some(floats.values().to_vec())
            };
            for (row, e) in index.iter().enumerate() {
                let slot = usize::try_from(*e).ok().and_then(|e| out.get_mut(e));
                if let (Some(slot), Some(lo), Some(hi)) =
                    (slot, values(min.as_ref(), row), values(max.as_ref(), row))
                {
                    *slot = Some((lo, hi));
                }
            }
        }
    }
    Ok(out)
}

fn range_columns(prefix: &str, ranges: &[Range]) -> Vec<Column> {
    let dims = ranges
        .iter()
        .flatten()
        .map(|(lo, _)| lo.len())
        .max()
        .unwrap_or(0);
    let mut columns = Vec::new();
    for d in 0..dims {
        for (bound, pick) in [("min", 0), ("max", 1)] {
            let values: Vec<Option<f64>> = ranges
                .iter()
                .map(|r| {
                    r.as_ref()
                        .and_then(|(lo, hi)| if pick == 0 { lo.get(d) } else { hi.get(d) })
                        .copied()
                })
                .collect();
            columns.push(Column::new(format!("{prefix}_{bound}_{d}").into(), values));
        }
    }
    columns
}

impl EpisodeTable {
    /// Builds the table of the dataset at `root` from its metadata.
    pub fn open(root: &Path) -> anyhow::Result<EpisodeTable> {
        let dataset = LeRobotDataset::open(root)?;
        let manifest = match root.join("dpdata/manifest.json") {
            p if p.is_file() => Some(Manifest::read(&p)?),
            _ => None,
        };
        let chunks = match root.join("dpdata/chunks.json") {
            p if p.is_file() => Some(ChunksFile::read(&p)?),
            _ => None,
        };
        let n = dataset.episodes.len();
        let fps = f64::from(dataset.spec.fps.max(1));
        let entry = |i: usize| {
            manifest
                .as_ref()
                .and_then(|m| m.episodes.iter().find(|e| e.episode_index == i))
        };
        let lineage = |i: usize| entry(i).map(|e| &e.lineage);
        let index: Vec<i64> = dataset.episodes.iter().map(|e| e.index as i64).collect();
        let source_file: Vec<Option<String>> = dataset
            .episodes
            .iter()
            .map(|e| {
                let entry = entry(e.index)?;
                manifest
                    .as_ref()?
                    .inputs
                    .get(entry.origin.input)
                    .map(|i| i.path.clone())
            })
            .collect();
        let (action, state) = match &chunks {
            Some(c) => (c.spec.action_feature.clone(), c.spec.state_feature.clone()),
            None => ("action".to_string(), "observation.state".to_string()),
        };
        let mut columns = vec![
            Column::new("episode_index".into(), index.clone()),
            Column::new(
                "length".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| e.length as i64)
                    .collect::<Vec<_>>(),
            ),
            Column::new(
                "duration".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| e.length as f64 / fps)
                    .collect::<Vec<_>>(),
            ),
            Column::new(
                "task".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| e.tasks.join("; "))
                    .collect::<Vec<_>>(),
            ),
            Column::new("source_file".into(), source_file),
            Column::new(
                "source_episode".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| entry(e.index).map(|p| p.origin.source_episode as i64))
                    .collect::<Vec<_>>(),
            ),
            Column::new(
                "lineage".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| {
                        lineage(e.index).map_or_else(|| "original".to_string(), |l| l.kind.clone())
                    })
                    .collect::<Vec<_>>(),
            ),
            Column::new(
                "parent".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| lineage(e.index).and_then(|l| l.parent).map(|p| p as i64))
                    .collect::<Vec<_>>(),
            ),
            Column::new(
                "validated".into(),
                dataset
                    .episodes
                    .iter()
                    .map(|e| lineage(e.index).and_then(|l| l.validated))
                    .collect::<Vec<_>>(),
            ),
        ];
        columns.extend(range_columns("action", &ranges(root, &action, n)?));
        columns.extend(range_columns("state", &ranges(root, &state, n)?));
        let mut frame = DataFrame::new_infer_height(columns)?.lazy();
        if let Some(modes) = EpisodeModes::read(root)? {
            let names = modes.model.names.clone();
            let labels = DataFrame::new_infer_height(vec![
                Column::new(
                    "episode_index".into(),
                    modes
                        .episodes
                        .iter()
                        .map(|e| e.episode as i64)
                        .collect::<Vec<_>>(),
                ),
                Column::new(
                    "mode".into(),
                    modes
                        .episodes
                        .iter()
                        .map(|e| e.mode as i64)
                        .collect::<Vec<_>>(),
                ),
                Column::new(
                    "mode_name".into(),
                    modes
                        .episodes
                        .iter()
                        .map(|e| names.get(e.mode).cloned().unwrap_or_default())
                        .collect::<Vec<_>>(),
                ),
                Column::new(
                    "mode_distance".into(),
                    modes
                        .episodes
                        .iter()
                        .map(|e| e.distance)
                        .collect::<Vec<_>>(),
                ),
            ])?;
            frame = frame.join(
                labels.lazy(),
                [col("episode_index")],
                [col("episode_index")],
                JoinArgs::new(JoinType::Left),
            );
        } else {
            frame = frame.with_columns([
                polars::prelude::lit(polars::prelude::NULL)
                    .cast(polars::prelude::DataType::Int64)
                    .alias("mode"),
                polars::prelude::lit(polars::prelude::NULL)
                    .cast(polars::prelude::DataType::String)
                    .alias("mode_name"),
                polars::prelude::lit(polars::prelude::NULL)
                    .cast(polars::prelude::DataType::Float64)
                    .alias("mode_distance"),
            ]);
        }
        let columns = frame
            .collect_schema()?
            .iter_names()
            .map(|n| n.to_string())
            .collect();
        Ok(EpisodeTable {
            dataset: root.to_path_buf(),
            frame,
            columns,
        })
    }

    /// The dataset it describes.
    pub fn dataset(&self) -> &Path {
        &self.dataset
    }

    /// The column names.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// The rows matching `predicate` (a SQL `WHERE` clause; every row without one), in episode order.
    pub fn select(&self, predicate: Option<&str>) -> anyhow::Result<DataFrame> {
        let Some(predicate) = predicate else {
            return Ok(self
                .frame
                .clone()
                .sort(["episode_index"], Default::default())
                .collect()?);
        };
        let context = SQLContext::new();
        context.register(TABLE, self.frame.clone());
        let mut context = context;
        let query = format!("SELECT * FROM {TABLE} WHERE {predicate} ORDER BY episode_index");
        context
            .execute(&query)
            .and_then(LazyFrame::collect)
            .map_err(|e| {
                // Polars appends the query plan; the first paragraphs (and its "did you mean") are
                // what a user needs.
                let text = e.to_string();
                let message = text
                    .split("\n\n")
                    .take_while(|part| !part.starts_with("Resolved plan"))
                    .map(|part| part.split("; valid columns:").next().unwrap_or(part).trim())
                    .collect::<Vec<_>>()
                    .join(". ");
                anyhow::anyhow!(
                    "{}: --where `{predicate}`: {message}; the columns are: {}",
                    self.dataset.display(),
                    self.columns.join(", ")
                )
            })
    }

    /// The episode indices matching `predicate`, ascending.
    pub fn episodes(&self, predicate: Option<&str>) -> anyhow::Result<Vec<usize>> {
        let frame = self.select(predicate)?;
        let index = frame.column("episode_index")?.i64()?.clone();
        Ok(index.into_no_null_iter().map(|e| e as usize).collect())
    }
}

/// A cell as JSON.
pub fn json_value(value: &AnyValue) -> serde_json::Value {
    match value {
        AnyValue::Null => serde_json::Value::Null,
        AnyValue::Boolean(b) => (*b).into(),
        AnyValue::Int64(v) => (*v).into(),
        AnyValue::Int32(v) => (*v).into(),
        AnyValue::UInt32(v) => (*v).into(),
        AnyValue::UInt64(v) => (*v).into(),
        AnyValue::Float64(v) => (*v).into(),
        AnyValue::Float32(v) => f64::from(*v).into(),
        AnyValue::String(s) => (*s).into(),
        AnyValue::StringOwned(s) => s.as_str().into(),
        other => other.to_string().into(),
    }
}

/// The rows of a frame as JSON objects.
pub fn rows_json(frame: &DataFrame) -> anyhow::Result<Vec<serde_json::Value>> {
    let names: Vec<PlSmallStr> = frame.get_column_names_owned();
    (0..frame.height())
        .map(|row| {
            let mut object = serde_json::Map::new();
            for name in &names {
                let value = frame.column(name)?.get(row)?;
                object.insert(name.to_string(), json_value(&value));
            }
            Ok(serde_json::Value::Object(object))
        })
        .collect()
}
