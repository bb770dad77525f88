//! Simulators as validators: a new episode is replayed from its first state with its own actions and
//! kept when it reaches the outcome its frames record (for a mirror, the mirrored outcome of its parent).

#[cfg(feature = "pusht")]
pub mod pusht;
pub mod sample_task;

use dpdata_schemas::config::ChunkConfig;
use dpdata_schemas::{DatasetSpec, Episode};
use serde::Serialize;

use crate::{Error, Result};

/// The verdict on one episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// Whether it reached its expected outcome.
    pub valid: bool,
    /// What the replay measured.
    pub detail: serde_json::Value,
}

/// A simulator that replays episodes.
pub trait Validator {
    /// The name `--validate` takes.
    fn name(&self) -> &'static str;

    /// Replays each episode from its first state with its actions.
    fn check(&mut self, episodes: &[&Episode]) -> Result<Vec<Verdict>>;
}

/// The simulators `--validate` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ValidatorKind {
    /// The sample task's own simulator (`dpdata sample-data`).
    SampleTask,
    /// gym-pusht through an embedded Python.
    Pusht,
}

impl ValidatorKind {
    /// The name `--validate` takes.
    pub fn name(self) -> &'static str {
        match self {
            ValidatorKind::SampleTask => "sample-task",
            ValidatorKind::Pusht => "pusht",
        }
    }

    /// Opens the simulator for a dataset's features.
    pub fn open(self, spec: &DatasetSpec, chunks: &ChunkConfig) -> Result<Box<dyn Validator>> {
        match self {
            ValidatorKind::SampleTask => Ok(Box::new(sample_task::SampleTaskValidator::new(
                spec, chunks,
            )?)),
            #[cfg(feature = "pusht")]
            ValidatorKind::Pusht => Ok(Box::new(pusht::PushTValidator::new(spec, chunks)?)),
            #[cfg(not(feature = "pusht"))]
            ValidatorKind::Pusht => Err(Error::validator(
                "pusht",
                "this dpdata was built without the `pusht` feature (no embedded Python)",
            )),
        }
    }
}

/// The frames of some dims of a vector feature, one row per frame.
pub fn rows(
    spec: &DatasetSpec,
    episode: &Episode,
    feature: &str,
    dims: &[usize],
) -> Option<Vec<Vec<f64>>> {
    let index = spec.feature_index(feature)?;
    let width = spec.features[index].vector_dim()?;
    let values = episode.vector(index)?;
    Some(
        values
            .chunks_exact(width)
            .map(|row| dims.iter().map(|d| f64::from(row[*d])).collect())
            .collect(),
    )
}

/// The state and action dims a validator replays with: `chunks.relative_to` at `state_dims` and
/// `chunks.action_feature` at `action_dims` (the first `n` dims when unset), checked against the spec.
pub fn replay_dims(
    validator: &'static str,
    spec: &DatasetSpec,
    chunks: &ChunkConfig,
    n: usize,
) -> Result<(Vec<usize>, Vec<usize>)> {
    let first: Vec<usize> = (0..n).collect();
    let state = chunks.state_dims.clone().unwrap_or_else(|| first.clone());
    let action = chunks.action_dims.clone().unwrap_or(first);
    for (feature, dims) in [
        (&chunks.relative_to, &state),
        (&chunks.action_feature, &action),
    ] {
        let width = spec
            .feature_index(feature)
            .and_then(|i| spec.features[i].vector_dim())
            .ok_or_else(|| {
                Error::validator(
                    validator,
                    format!("the dataset has no vector feature `{feature}`"),
                )
            })?;
        if dims.len() != n || dims.iter().any(|d| *d >= width) {
            return Err(Error::validator(
                validator,
                format!("the simulator replays {n} dims of `{feature}`; the dataset's chunks use dims {dims:?} of its {width}"),
            ));
        }
    }
    Ok((state, action))
}
