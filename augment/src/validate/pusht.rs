//! gym-pusht (pinned `gym-pusht==0.1.8`) as a validator, through an embedded Python: each episode is
//! restored at its first state (the block pose fitted from its 9 keypoints, set angle first as the
//! data was recorded) and its actions stepped; it is valid when the block ends within 2 px and
//! 0.02 rad of the pose its own last frame records. The dataset must be laid out as
//! `presets/pusht.toml` lays Push-T out: 9 keypoints then the agent in `observation.state`.

use dpdata_core::python;
use dpdata_schemas::config::ChunkConfig;
use dpdata_schemas::{DatasetSpec, Episode};
use dpdata_tasks::pusht::{self, GYM_PUSHT};
use pyo3::prelude::*;
use serde_json::json;

use super::{replay_dims, rows, Validator, Verdict};
use crate::mirror::geometry::angle_difference;
use crate::{Error, Result};

/// Largest final block position error of a valid episode, pixels.
pub const POSITION_TOLERANCE: f64 = 2.0;
/// Largest final block angle error of a valid episode, radians.
pub const ANGLE_TOLERANCE: f64 = 0.02;

/// Replays episodes in gym-pusht.
#[derive(Debug, Clone)]
pub struct PushTValidator {
    spec: DatasetSpec,
    state: String,
    action: (String, Vec<usize>),
}

type Replayed = (Vec<f64>, f64);

impl PushTValidator {
    /// The validator for a Push-T dataset (`presets/pusht.toml`'s features).
    pub fn new(spec: &DatasetSpec, chunks: &ChunkConfig) -> Result<PushTValidator> {
        Python::attach(|py| python::ready(py, GYM_PUSHT))
            .map_err(|why| Error::validator("pusht", why))?;
        let (agent, action) = replay_dims("pusht", spec, chunks, 2)?;
        let width = spec
            .feature_index(&chunks.relative_to)
            .and_then(|i| spec.features[i].vector_dim())
            .unwrap_or(0);
        if width < 20 || agent != [18, 19] {
            return Err(Error::validator(
                "pusht",
                format!("`{}` must hold the 9 block keypoints (dims 0-17) and the agent (18, 19), as presets/pusht.toml maps Push-T; it has {width} dims and the agent at {agent:?}", chunks.relative_to),
            ));
        }
        Ok(PushTValidator {
            spec: spec.clone(),
            state: chunks.relative_to.clone(),
            action: (chunks.action_feature.clone(), action),
        })
    }
}

fn python_error(py: Python<'_>, error: &PyErr) -> String {
    format!("gym-pusht failed: {}", error.value(py))
}

impl Validator for PushTValidator {
    fn name(&self) -> &'static str {
        "pusht"
    }

    fn check(&mut self, episodes: &[&Episode]) -> Result<Vec<Verdict>> {
        let all: Vec<usize> = (0..pusht::OBS_DIM).collect();
        let mut requests = Vec::with_capacity(episodes.len());
        let mut expected = Vec::with_capacity(episodes.len());
        for episode in episodes {
            let states = rows(&self.spec, episode, &self.state, &all).unwrap_or_default();
            let actions =
                rows(&self.spec, episode, &self.action.0, &self.action.1).unwrap_or_default();
            let (Some(first), Some(last)) = (states.first(), states.last()) else {
                return Err(Error::validator("pusht", "an episode has no frames"));
            };
            let (start, _) = pusht::state(first);
            let (end, _) = pusht::state(last);
            let steps: Vec<Vec<f64>> = actions[..actions.len().saturating_sub(1)].to_vec();
            requests.push((start, steps));
            expected.push(end);
        }
        let replayed: Vec<Replayed> = Python::attach(|py| -> std::result::Result<_, String> {
            pusht::bridge(py)?
                .getattr("replay")
                .and_then(|f| f.call1((requests,)))
                .and_then(|r| r.extract())
                .map_err(|e| python_error(py, &e))
        })
        .map_err(|why| Error::validator("pusht", why))?;
        Ok(replayed
            .into_iter()
            .zip(expected)
            .map(|((state, coverage), end)| {
                let position_error =
                    ((state[2] - end[2]).powi(2) + (state[3] - end[3]).powi(2)).sqrt();
                let angle_error = angle_difference(state[4], end[4]).abs();
                Verdict {
                    valid: position_error <= POSITION_TOLERANCE && angle_error <= ANGLE_TOLERANCE,
                    detail: json!({ "position_error": position_error, "angle_error": angle_error, "max_coverage": coverage }),
                }
            })
            .collect())
    }
}
