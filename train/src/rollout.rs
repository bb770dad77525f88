//! Closed-loop evaluation in the sample task's own simulator: receding horizon, the policy sees the
//! last To agent positions and the first Ta actions of each sampled chunk are executed.

use dpdata_schemas::rng::Rng;
use dpdata_schemas::sample_task::{Mode, SampleTask};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::policy::{Inference, Policy};

/// Steps after which an episode counts as timed out (diffusion_policy's `max_episode_steps` is 300).
pub const MAX_STEPS: usize = 300;

/// How one rollout ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Reached the goal without touching the obstacle.
    Success,
    /// Touched the obstacle.
    Collision,
    /// Neither within [`MAX_STEPS`].
    Timeout,
}

/// One rollout.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rollout {
    /// Seed of the start position and of the sampling noise.
    pub seed: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// Steps taken.
    pub steps: usize,
    /// Which way around the obstacle the agent went.
    pub mode: &'static str,
}

/// Results over several seeded rollouts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Every rollout.
    pub rollouts: Vec<Rollout>,
    /// Successes / rollouts.
    pub success_rate: f64,
    /// Rollouts that passed left of the obstacle.
    pub left: usize,
    /// Rollouts that passed right.
    pub right: usize,
}

/// Checks the run observes exactly the agent position (`[x, y]`), as the sample task provides.
fn check_observation(policy: &Policy) -> Result<()> {
    let spec = &policy.run.spec;
    if spec.obs_dim != 2 || policy.action_dim() != 2 {
        return Err(Error::Environment {
            simulator: "the sample-task simulator",
            needs: "observes [x, y] and takes [x, y] targets".into(),
            obs_dim: spec.obs_dim,
            action_dim: policy.action_dim(),
        });
    }
    Ok(())
}

/// One episode in progress.
struct Episode {
    seed: u64,
    position: [f64; 2],
    history: Vec<Vec<f64>>,
    path: Vec<[f32; 2]>,
    steps: usize,
    outcome: Option<Outcome>,
}

/// Runs `episodes` rollouts with seeds `seed, seed + 1, ...`, all advanced together: at each decision
/// the chunks of every running episode are sampled in one batch, with noise drawn from
/// `sample_seed` and the decision's number.
pub fn evaluate(
    policy: &Policy,
    task: &SampleTask,
    episodes: usize,
    (seed, sample_seed): (u64, u64),
    inference: Inference,
) -> Result<Evaluation> {
    check_observation(policy)?;
    let mut running: Vec<Episode> = (0..episodes as u64)
        .map(|i| {
            let seed = seed + i;
            let mut rng = Rng::new(seed.wrapping_mul(0xA24B_AED4_963E_E407) ^ 0x5EED);
            let position = [
                task.start[0] + rng.range(-0.04, 0.04),
                task.start[1] + rng.range(-0.02, 0.02),
            ];
            Episode {
                seed,
                position,
                history: vec![position.to_vec()],
                path: vec![[position[0] as f32, position[1] as f32]],
                steps: 0,
                outcome: None,
            }
        })
        .collect();
    let to = policy.run.spec.obs_horizon;
    let width = policy.horizon() * policy.action_dim();
    for decision in 0u64.. {
        let active: Vec<usize> = (0..running.len())
            .filter(|i| running[*i].outcome.is_none())
            .collect();
        if active.is_empty() {
            break;
        }
        let mut cond = Vec::with_capacity(active.len() * policy.obs_width());
        for i in &active {
            cond.extend(policy.normalize_history(&running[*i].history)?);
        }
        let chunks = policy.sample_batch(&cond, inference, sample_seed ^ (decision << 32))?;
        for (k, i) in active.iter().enumerate() {
            let obs = &cond[k * policy.obs_width()..(k + 1) * policy.obs_width()];
            let normalized = &chunks[k * width..(k + 1) * width];
            let chunk = policy.to_absolute(obs, normalized);
            let episode = &mut running[*i];
            for action in policy.executed(&chunk).chunks_exact(2) {
                episode.position = task.step(episode.position, [action[0], action[1]]);
                episode.steps += 1;
                episode.history.push(episode.position.to_vec());
                episode
                    .path
                    .push([episode.position[0] as f32, episode.position[1] as f32]);
                let outcome = if task.collides(episode.position) {
                    Some(Outcome::Collision)
                } else if task.reached(episode.position) {
                    Some(Outcome::Success)
                } else if episode.steps >= MAX_STEPS {
                    Some(Outcome::Timeout)
                } else {
                    None
                };
                if outcome.is_some() {
                    episode.outcome = outcome;
                    break;
                }
            }
            let keep = episode.history.len().saturating_sub(to);
            episode.history.drain(..keep);
        }
    }
    let rollouts: Vec<Rollout> = running
        .into_iter()
        .map(|e| Rollout {
            seed: e.seed,
            outcome: e.outcome.unwrap_or(Outcome::Timeout),
            steps: e.steps,
            mode: match task.mode_of(&e.path) {
                Mode::Left => "left",
                Mode::Right => "right",
            },
        })
        .collect();
    let successes = rollouts
        .iter()
        .filter(|r| r.outcome == Outcome::Success)
        .count();
    let left = rollouts.iter().filter(|r| r.mode == "left").count();
    Ok(Evaluation {
        success_rate: successes as f64 / episodes.max(1) as f64,
        right: rollouts.len() - left,
        left,
        rollouts,
    })
}
