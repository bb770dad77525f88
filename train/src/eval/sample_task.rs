//! Closed-loop evaluation in the sample task's own simulator ([`SampleTaskEnv`], run by
//! [`roll_out`]): the policy sees the last To agent positions (and, for an image run, the last To
//! frames the simulator renders, maybe occluded) and the first Ta actions of each sampled chunk are
//! executed.

use dpdata_core::rng::Rng;
use dpdata_tasks::sample_task::{SampleTask, Variant, IMAGE_SIZE};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::eval::env::{roll_out, Env, PolicyController, MAX_STEPS};
use crate::eval::occlusion::{Occluder, Occlusion};
use crate::eval::policy::{Inference, Policy};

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
    occluder: Option<Occluder>,
    path: Vec<[f32; 2]>,
    outcome: Option<Outcome>,
}

/// The sample task's simulator as an [`Env`]: one scene per rollout, a start jittered by the
/// rollout's seed, and the rendered frame when the run observes a camera.
pub struct SampleTaskEnv {
    running: Vec<Episode>,
    camera: bool,
}

impl SampleTaskEnv {
    /// `episodes` rollouts with seeds `seed, seed + 1, ...` in `scenes`; `camera` when the run
    /// observes the simulator's frames.
    pub fn new(scenes: Scenes, episodes: usize, seed: u64, camera: bool) -> SampleTaskEnv {
        let running = (0..episodes as u64)
            .map(|i| {
                let seed = seed + i;
                let scene = scenes.variant.rollout_scene(seed);
                let mut rng = Rng::new(seed.wrapping_mul(0xA24B_AED4_963E_E407) ^ 0x5EED);
                let position = [
                    scene.start[0] + rng.range(-0.04, 0.04),
                    scene.start[1] + rng.range(-0.02, 0.02),
                ];
                Episode {
                    seed,
                    scene,
                    position,
                    occluder: scenes.occlusion.map(|o| o.for_episode(seed)),
                    path: vec![[position[0] as f32, position[1] as f32]],
                    outcome: None,
                }
            })
            .collect();
        SampleTaskEnv { running, camera }
    }
}

impl Env for SampleTaskEnv {
    fn episodes(&self) -> usize {
        self.running.len()
    }

    fn observation(&self, episode: usize) -> Vec<f64> {
        self.running[episode].position.to_vec()
    }

    fn frame(&mut self, episode: usize) -> Result<Option<Vec<u8>>> {
        if !self.camera {
            return Ok(None);
        }
        let episode = &mut self.running[episode];
        let mut frame = episode.scene.render(episode.position);
        if let Some(occluder) = &mut episode.occluder {
            occluder.cover(&mut frame, (FRAME, FRAME, 3));
        }
        Ok(Some(frame))
    }

    fn ended_at_start(&self, _episode: usize) -> bool {
        false
    }

    fn step(&mut self, episode: usize, action: [f64; 2]) -> Result<bool> {
        let episode = &mut self.running[episode];
        let task = episode.scene;
        episode.position = task.step(episode.position, action);
        episode
            .path
            .push([episode.position[0] as f32, episode.position[1] as f32]);
        episode.outcome = if task.collides(episode.position) {
            Some(Outcome::Collision)
        } else if task.reached(episode.position) {
            Some(Outcome::Success)
        } else if task.reached_decoy(episode.position) {
            Some(Outcome::WrongGoal)
        } else {
            None
        };
        Ok(episode.outcome.is_some())
    }
}

/// Runs `episodes` rollouts with seeds `seed, seed + 1, ...` in `scenes`, all advanced together: at
/// each decision the chunks of every running episode are sampled in one batch, with noise drawn
/// from `sample_seed` and the decision's number; an episode that reaches neither goal nor the
/// obstacle within [`MAX_STEPS`] times out.
pub fn evaluate(
    policy: &Policy,
    scenes: Scenes,
    episodes: usize,
    (seed, sample_seed): (u64, u64),
    inference: Inference,
) -> Result<Evaluation> {
    check_observation(policy)?;
    let mut env = SampleTaskEnv::new(scenes, episodes, seed, !policy.cameras().is_empty());
    let mut controller = PolicyController {
        policy,
        inference,
        seed: sample_seed,
    };
    let steps = roll_out(
        &mut env,
        &mut controller,
        (MAX_STEPS, policy.run.spec.obs_horizon),
    )?;
    let rollouts: Vec<Rollout> = env
        .running
        .into_iter()
        .zip(steps)
        .map(|(e, steps)| Rollout {
            seed: e.seed,
            outcome: e.outcome.unwrap_or(Outcome::Timeout),
            steps,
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
