//! The instruction, a policy's third input: which encoder a run reads it with ([`TextSettings`],
//! recorded in `run.json`), the frozen encoder the trainer embeds with ([`Embed`], implemented by
//! the binary over `dpdata-text`), and each chunk row's task ([`RowTasks`]), from the dataset's
//! `meta/tasks` and each episode's task. Each distinct instruction is embedded once.

use std::path::Path;

use dpdata_schemas::lerobot::read::LeRobotDataset;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::nn::fusion::{TextRows, TextShape};
use crate::training::data::ChunkData;

/// The id of the learned table (`--text-encoder table`): a row per task of the dataset, exact for
/// its instructions and blind to any other.
pub const TABLE_ID: &str = "table";
/// The width of a table row.
pub const TABLE_DIM: usize = 64;

/// What a run reads its instruction with.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextSettings {
    /// The encoder's id (`all-minilm-l6-v2`, `wordllama-l2-256`), or [`TABLE_ID`].
    pub encoder: String,
    /// The sha256 of the encoder's weights (none for the table).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub sha256: String,
    /// The width of its vectors.
    pub dim: usize,
}

impl TextSettings {
    /// The learned table.
    pub fn table() -> TextSettings {
        TextSettings {
            encoder: TABLE_ID.into(),
            sha256: String::new(),
            dim: TABLE_DIM,
        }
    }

    /// Whether this is the learned table.
    pub fn is_table(&self) -> bool {
        self.encoder == TABLE_ID
    }

    /// The instruction input of a network with `tasks` tasks.
    pub fn shape(&self, tasks: usize) -> TextShape {
        if self.is_table() {
            TextShape::Table {
                tasks,
                dim: self.dim,
            }
        } else {
            TextShape::Vectors(self.dim)
        }
    }
}

/// A frozen text encoder: what the trainer embeds a dataset's instructions with.
pub trait Embed: std::fmt::Debug + Send + Sync {
    /// Its id, weights and width, as `run.json` records them.
    fn settings(&self) -> TextSettings;

    /// The unit vectors of `texts`, in order, [`TextSettings::dim`] wide each; an error names the
    /// instruction and why.
    fn embed(&self, texts: &[String]) -> Result<Vec<Vec<f32>>>;
}

/// Each chunk row's instruction: the dataset's distinct tasks, the task of each row, and (for a
/// frozen encoder) each task's vector.
#[derive(Debug, Clone)]
pub(crate) struct RowTasks {
    /// The dataset's tasks, in `task_index` order.
    pub tasks: Vec<String>,
    /// The task of each chunk row.
    row_task: Vec<usize>,
    /// `(tasks, dim)` vectors of a frozen encoder (empty for the table).
    vectors: Vec<f32>,
    dim: usize,
}

impl RowTasks {
    /// The tasks of `data`'s rows, read from the dataset at `dataset`: each row's episode's
    /// (first) task, as `meta/episodes` lists it. `embedder` embeds each task once (none: the
    /// learned table).
    pub fn open(
        dataset: &Path,
        data: &ChunkData,
        embedder: Option<&dyn Embed>,
    ) -> Result<RowTasks> {
        let meta = LeRobotDataset::open(dataset)?;
        let bad = |reason: String| Error::Dataset {
            path: dataset.to_path_buf(),
            reason,
        };
        let mut episode_task = std::collections::BTreeMap::new();
        for entry in &meta.episodes {
            let task = entry.tasks.first().ok_or_else(|| {
                bad(format!(
                    "episode {} lists no task in meta/episodes",
                    entry.index
                ))
            })?;
            let index = meta.tasks.iter().position(|t| t == task).ok_or_else(|| {
                bad(format!(
                    "episode {}'s task {task:?} is not in meta/tasks",
                    entry.index
                ))
            })?;
            episode_task.insert(entry.index as i64, index);
        }
        let row_task = data
            .episode_index
            .iter()
            .map(|e| {
                episode_task.get(e).copied().ok_or_else(|| {
                    bad(format!(
                        "chunk rows of episode {e}, which meta/episodes does not list"
                    ))
                })
            })
            .collect::<Result<Vec<usize>>>()?;
        let (vectors, dim) = match embedder {
            Some(embedder) => {
                let dim = embedder.settings().dim;
                let vectors = embedder.embed(&meta.tasks)?;
                if let Some((task, v)) = meta
                    .tasks
                    .iter()
                    .zip(&vectors)
                    .find(|(_, v)| v.len() != dim)
                {
                    return Err(Error::Instruction {
                        task: task.clone(),
                        reason: format!("embedded to {} values, not the encoder's {dim}", v.len()),
                    });
                }
                (vectors.concat(), dim)
            }
            None => (Vec::new(), TABLE_DIM),
        };
        Ok(RowTasks {
            tasks: meta.tasks,
            row_task,
            vectors,
            dim,
        })
    }

    /// The instructions of chunk rows `rows`, as a network takes them.
    pub fn batch(&self, rows: &[usize]) -> TextBatch {
        let tasks = rows.iter().map(|r| self.row_task[*r]);
        if self.vectors.is_empty() {
            TextBatch::Tasks(tasks.collect())
        } else {
            TextBatch::Vectors(
                tasks
                    .flat_map(|t| &self.vectors[t * self.dim..][..self.dim])
                    .copied()
                    .collect(),
            )
        }
    }
}

/// A batch's instructions, owned (see [`TextRows`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum TextBatch {
    /// A frozen encoder's vectors, `(rows, dim)`.
    Vectors(Vec<f32>),
    /// Each row's task.
    Tasks(Vec<usize>),
}

impl TextBatch {
    /// The batch as a network's input.
    pub fn rows(&self) -> TextRows<'_> {
        match self {
            TextBatch::Vectors(v) => TextRows::Vectors(v),
            TextBatch::Tasks(t) => TextRows::Tasks(t),
        }
    }
}
