//! Closed-loop evaluation in the sample task's own simulator: receding horizon, the policy sees the
//! last To agent positions (and, for an image run, the last To frames the simulator renders, maybe
//! occluded) and the first Ta actions of each sampled chunk are executed.

use dpdata_core::rng::Rng;
use dpdata_tasks::sample_task::{SampleTask, Variant, IMAGE_SIZE};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::eval::occlusion::{Occluder, Occlusion};
use crate::eval::policy::{Inference, Policy};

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
    /// Reached the other goal of a two-goal scene.
    #[serde(rename = "wrong_goal")]
    WrongGoal,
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

/// Where the rollouts take place and what an image run's camera shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Scenes {
    /// The scenes: one fixed scene, or one per rollout ([`Variant::rollout_scene`]).
    pub variant: Variant,
    /// A patch over every frame the policy observes.
    pub occlusion: Option<Occlusion>,
}

/// The side of the simulator's square frames.
const FRAME: usize = IMAGE_SIZE as usize;

/// Checks the run observes exactly the agent position (`[x, y]`) and, if any, cameras of the
/// simulator's frames, as the sample task provides.
fn check_observation(policy: &Policy) -> Result<()> {
    let spec = &policy.run.spec;
    let camera = policy
        .cameras()
        .iter()
        .find(|c| c.frame != [FRAME, FRAME, 3]);
    if spec.obs_dim != 2 || policy.action_dim() != 2 || camera.is_some() {
        return Err(Error::Environment {
            simulator: "the sample-task simulator",
            needs: format!(
                "observes [x, y] (and {FRAME}x{FRAME} RGB frames) and takes [x, y] targets{}",
                camera.map_or(String::new(), |c| format!(
                    "; camera `{}` is {:?}",
                    c.name, c.frame
                ))
            ),
            obs_dim: spec.obs_dim,
            action_dim: policy.action_dim(),
        });
    }
    Ok(())
}

/// One episode in progress.
struct Episode {
    seed: u64,
    scene: SampleTask,
    position: [f64; 2],
    history: Vec<Vec<f64>>,
    /// The last To rendered (and occluded) frames, oldest first.
    frames: Vec<Vec<u8>>,
    occluder: Option<Occluder>,
    path: Vec<[f32; 2]>,
    steps: usize,
    outcome: Option<Outcome>,
}

impl Episode {
    /// Renders the frame the camera sees now, occluded, into the history.
    fn observe(&mut self, to: usize) {
        let mut frame = self.scene.render(self.position);
        if let Some(occluder) = &mut self.occluder {
            occluder.cover(&mut frame, (FRAME, FRAME, 3));
        }
        self.frames.push(frame);
        let keep = self.frames.len().saturating_sub(to);
        self.frames.drain(..keep);
    }
}

/// Runs `episodes` rollouts with seeds `seed, seed + 1, ...` in `scenes`, all advanced together: at
/// each decision the chunks of every running episode are sampled in one batch, with noise drawn
/// from `sample_seed` and the decision's number.
pub fn evaluate(
    policy: &Policy,
    scenes: Scenes,
    episodes: usize,
    (seed, sample_seed): (u64, u64),
    inference: Inference,
) -> Result<Evaluation> {
    check_observation(policy)?;
    let to = policy.run.spec.obs_horizon;
    let cameras = policy.cameras().len();
    let mut running: Vec<Episode> = (0..episodes as u64)
        .map(|i| {
            let seed = seed + i;
            let scene = scenes.variant.rollout_scene(seed);
            let mut rng = Rng::new(seed.wrapping_mul(0xA24B_AED4_963E_E407) ^ 0x5EED);
            let position = [
                scene.start[0] + rng.range(-0.04, 0.04),
                scene.start[1] + rng.range(-0.02, 0.02),
            ];
            let mut episode = Episode {
                seed,
                scene,
                position,
                history: vec![position.to_vec()],
                frames: Vec::new(),
                occluder: scenes.occlusion.map(|o| o.for_episode(seed)),
                path: vec![[position[0] as f32, position[1] as f32]],
                steps: 0,
                outcome: None,
            };
            if cameras > 0 {
                episode.observe(to);
            }
            episode
        })
        .collect();
    let width = policy.horizon() * policy.action_dim();
    for decision in 0u64.. {
        let active: Vec<usize> = (0..running.len())
            .filter(|i| running[*i].outcome.is_none())
            .collect();
        if active.is_empty() {
            break;
        }
        let mut state = Vec::with_capacity(active.len() * policy.obs_width());
        let mut frames = Vec::new();
        for i in &active {
            state.extend(policy.normalize_history(&running[*i].history)?);
            if cameras > 0 {
                policy.stack_frames(&running[*i].frames, &mut frames)?;
            }
        }
        let frames = vec![frames; cameras];
        let cond = policy.condition(&state, &frames)?;
        let chunks = policy.sample_batch(&cond, inference, sample_seed ^ (decision << 32))?;
        for (k, i) in active.iter().enumerate() {
            let obs = &state[k * policy.obs_width()..(k + 1) * policy.obs_width()];
            let normalized = &chunks[k * width..(k + 1) * width];
            let chunk = policy.to_absolute(obs, normalized);
            let episode = &mut running[*i];
            let task = episode.scene;
            for action in policy.executed(&chunk).chunks_exact(2) {
                episode.position = task.step(episode.position, [action[0], action[1]]);
                episode.steps += 1;
                episode.history.push(episode.position.to_vec());
                if cameras > 0 {
                    episode.observe(to);
                }
                episode
                    .path
                    .push([episode.position[0] as f32, episode.position[1] as f32]);
                let outcome = if task.collides(episode.position) {
                    Some(Outcome::Collision)
                } else if task.reached(episode.position) {
                    Some(Outcome::Success)
                } else if task.reached_decoy(episode.position) {
                    Some(Outcome::WrongGoal)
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
            mode: e.scene.mode_of(&e.path).name(),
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
