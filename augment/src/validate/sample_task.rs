//! The sample task's simulator as a validator: the agent replayed from the first state with the
//! episode's targets must reach the goal without touching the obstacle, passing on the side its own
//! frames pass (a mirror's frames pass on the other side from its parent's).

use dpdata_schemas::config::ChunkConfig;
use dpdata_schemas::{DatasetSpec, Episode};
use dpdata_tasks::sample_task::{Mode, SampleTask};
use serde_json::json;

use super::{replay_dims, rows, Validator, Verdict};
use crate::Result;

/// Replays episodes in [`SampleTask`].
#[derive(Debug, Clone)]
pub struct SampleTaskValidator {
    task: SampleTask,
    spec: DatasetSpec,
    state: (String, Vec<usize>),
    action: (String, Vec<usize>),
}

impl SampleTaskValidator {
    /// The validator for a dataset whose chunks take `[x, y]` targets against `[x, y]` states.
    pub fn new(spec: &DatasetSpec, chunks: &ChunkConfig) -> Result<SampleTaskValidator> {
        let (state, action) = replay_dims("sample-task", spec, chunks, 2)?;
        Ok(SampleTaskValidator {
            task: SampleTask::default(),
            spec: spec.clone(),
            state: (chunks.relative_to.clone(), state),
            action: (chunks.action_feature.clone(), action),
        })
    }

    fn replay(&self, episode: &Episode) -> Verdict {
        let states = rows(&self.spec, episode, &self.state.0, &self.state.1).unwrap_or_default();
        let actions = rows(&self.spec, episode, &self.action.0, &self.action.1).unwrap_or_default();
        let Some(first) = states.first() else {
            return Verdict {
                valid: false,
                detail: json!({ "reason": "no frames" }),
            };
        };
        let mut position = [first[0], first[1]];
        let mut path = vec![[position[0] as f32, position[1] as f32]];
        let (mut collided, mut reached) = (false, false);
        for action in &actions {
            position = self.task.step(position, [action[0], action[1]]);
            collided |= self.task.collides(position);
            reached |= self.task.reached(position);
            path.push([position[0] as f32, position[1] as f32]);
        }
        let recorded: Vec<[f32; 2]> = states.iter().map(|s| [s[0] as f32, s[1] as f32]).collect();
        let (mode, expected) = (self.task.mode_of(&path), self.task.mode_of(&recorded));
        let name = |m: Mode| if m == Mode::Left { "left" } else { "right" };
        Verdict {
            valid: reached && !collided && mode == expected,
            detail: json!({ "reached": reached, "collided": collided, "mode": name(mode), "expected_mode": name(expected) }),
        }
    }
}

impl Validator for SampleTaskValidator {
    fn name(&self) -> &'static str {
        "sample-task"
    }

    fn check(&mut self, episodes: &[&Episode]) -> Result<Vec<Verdict>> {
        Ok(episodes.iter().map(|e| self.replay(e)).collect())
    }
}
