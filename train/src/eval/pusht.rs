//! Closed-loop evaluation in gym-pusht (pinned `gym-pusht==0.1.8`, through an embedded Python, as
//! an [`Env`] that [`roll_out`] runs): receding horizon with the run's To and Ta, at most 300 steps, observations built as
//! `presets/pusht.toml` builds them (the 9 block keypoints of the state's pose, then the agent) or,
//! for an image run, as `presets/pusht-image.toml` does (the agent's position and gym-pusht's 96x96
//! render, maybe occluded).
//! An episode's score is its largest `clip(coverage / 0.95, 0, 1)` (diffusion_policy's max reward);
//! it succeeds when the coverage passes 0.95, where gym-pusht ends the episode.

use dpdata_tasks::pusht::{self, OBS_DIM};
use pyo3::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result, SimulatorError};
use crate::eval::env::{roll_out, Controller, Env, PolicyController, MAX_STEPS};
use crate::eval::occlusion::{Occluder, Occlusion};
use crate::eval::policy::{Inference, Policy};

/// gym-pusht's success threshold on coverage.
pub const SUCCESS_COVERAGE: f64 = 0.95;

/// Where the episodes start.
#[derive(Debug, Clone, PartialEq)]
pub enum Starts {
    /// gym-pusht's random reset with each seed.
    Seeds(Vec<u64>),
    /// These states (`[agent_x, agent_y, block_x, block_y, block_angle]`), restored exactly.
    States(Vec<Vec<f64>>),
}

/// gym-pusht's observation render: `FRAME x FRAME` RGB.
pub const FRAME: usize = 96;

/// What a controller observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// The 9 block keypoints and the agent (`presets/pusht.toml`).
    Keypoints,
    /// The agent's position and the camera (`presets/pusht-image.toml`), with a patch over every
    /// frame if asked.
    Image {
        /// The patch.
        occlusion: Option<Occlusion>,
    },
}

/// One rollout.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PushTRollout {
    /// The reset seed, for seeded starts.
    pub seed: Option<u64>,
    /// The largest `clip(coverage / 0.95, 0, 1)`.
    pub max_reward: f64,
    /// The largest coverage of the goal.
    pub max_coverage: f64,
    /// Whether the coverage passed 0.95.
    pub success: bool,
    /// Steps taken.
    pub steps: usize,
}

/// Results over several rollouts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PushTEvaluation {
    /// Every rollout.
    pub rollouts: Vec<PushTRollout>,
    /// Mean of the max rewards (diffusion_policy's `mean_score`).
    pub mean_max_reward: f64,
    /// Mean of the max coverages.
    pub mean_max_coverage: f64,
    /// Share of successes.
    pub success_rate: f64,
}

/// Checks the run observes a Push-T layout and takes `[x, y]` targets: the keypoints and the agent
/// (`presets/pusht.toml`), or for an image run the agent and cameras of gym-pusht's 96x96 render
/// (`presets/pusht-image.toml`).
pub fn check_run(policy: &Policy) -> Result<()> {
    let spec = &policy.run.spec;
    let image = !policy.cameras().is_empty();
    let camera = policy
        .cameras()
        .iter()
        .find(|c| c.frame != [FRAME, FRAME, 3]);
    let obs_dim = if image { 2 } else { OBS_DIM };
    if spec.obs_dim != obs_dim || policy.action_dim() != 2 || camera.is_some() {
        return Err(Error::Environment {
            simulator: "gym-pusht",
            needs: if image {
                format!(
                    "gives the agent (2 dims) and {FRAME}x{FRAME} RGB frames (presets/pusht-image.toml) and takes [x, y] targets{}",
                    camera.map_or(String::new(), |c| format!("; camera `{}` is {:?}", c.name, c.frame))
                )
            } else {
                format!(
                    "gives the 9 block keypoints and the agent ({OBS_DIM} dims, presets/pusht.toml) and takes [x, y] targets"
                )
            },
            obs_dim: spec.obs_dim,
            action_dim: policy.action_dim(),
        });
    }
    Ok(())
}

/// What a controller sees of a gym-pusht state under `view`: the observation row.
fn observation(view: View, state: &[f64]) -> Vec<f64> {
    match view {
        View::Keypoints => pusht::observation(state),
        View::Image { .. } => state[..2].to_vec(),
    }
}

fn python_error(py: Python<'_>, error: &PyErr) -> Error {
    Error::Simulator(SimulatorError::Raised(error.value(py).to_string()))
}

/// gym-pusht's vectorized batch (the bridge's `Batch`) as an [`Env`]: the observation row of
/// `view`, and under [`View::Image`] the render, maybe occluded.
struct PushTEnv<'py> {
    py: Python<'py>,
    batch: Bound<'py, PyAny>,
    view: View,
    /// Each episode's last state.
    states: Vec<Vec<f64>>,
    /// Each episode's largest coverage so far.
    max_coverage: Vec<f64>,
    occluders: Vec<Option<Occluder>>,
}

impl<'py> PushTEnv<'py> {
    /// A batch from `starts`, each episode seeing `view`.
    fn new(py: Python<'py>, starts: &Starts, view: View) -> Result<PushTEnv<'py>> {
        let module =
            pusht::bridge(py).map_err(|e| Error::Simulator(SimulatorError::Unavailable(e)))?;
        let (seeds, states): (Vec<u64>, Vec<Vec<f64>>) = match starts {
            Starts::Seeds(s) => (s.clone(), Vec::new()),
            Starts::States(s) => (Vec::new(), s.clone()),
        };
        let batch = module
            .getattr("Batch")
            .and_then(|b| b.call1((seeds.clone(), states)))
            .map_err(|e| python_error(py, &e))?;
        let states: Vec<Vec<f64>> = batch
            .call_method0("states")
            .and_then(|s| s.extract())
            .map_err(|e| python_error(py, &e))?;
        let max_coverage: Vec<f64> = batch
            .call_method0("coverages")
            .and_then(|s| s.extract())
            .map_err(|e| python_error(py, &e))?;
        let occluders = (0..states.len())
            .map(|i| match view {
                View::Image {
                    occlusion: Some(occlusion),
                } => Some(occlusion.for_episode(seeds.get(i).copied().unwrap_or(i as u64))),
                _ => None,
            })
            .collect();
        Ok(PushTEnv {
            py,
            batch,
            view,
            states,
            max_coverage,
            occluders,
        })
    }
}

impl Env for PushTEnv<'_> {
    fn episodes(&self) -> usize {
        self.states.len()
    }

    fn observation(&self, episode: usize) -> Vec<f64> {
        observation(self.view, &self.states[episode])
    }

    fn frame(&mut self, episode: usize) -> Result<Option<Vec<u8>>> {
        if !matches!(self.view, View::Image { .. }) {
            return Ok(None);
        }
        let mut frame: Vec<u8> = self
            .batch
            .call_method1("pixels", (episode,))
            .and_then(|r| r.extract())
            .map_err(|e| python_error(self.py, &e))?;
        if frame.len() != FRAME * FRAME * 3 {
            return Err(Error::Simulator(SimulatorError::Frame {
                bytes: frame.len(),
                side: FRAME,
            }));
        }
        if let Some(occluder) = &mut self.occluders[episode] {
            occluder.cover(&mut frame, (FRAME, FRAME, 3));
        }
        Ok(Some(frame))
    }

    fn ended_at_start(&self, episode: usize) -> bool {
        self.max_coverage[episode] > SUCCESS_COVERAGE
    }

    fn step(&mut self, episode: usize, action: [f64; 2]) -> Result<bool> {
        let (state, coverage): (Vec<f64>, f64) = self
            .batch
            .call_method1("step", (episode, action.to_vec()))
            .and_then(|r| r.extract())
            .map_err(|e| python_error(self.py, &e))?;
        self.states[episode] = state;
        self.max_coverage[episode] = self.max_coverage[episode].max(coverage);
        Ok(coverage > SUCCESS_COVERAGE)
    }
}

/// Rolls every start out with `controller` for at most `max_steps` steps (all episodes advanced
/// together by [`roll_out`]: one controller call per decision for all running episodes), each
/// seeing `view`.
pub fn evaluate(
    controller: &mut dyn Controller,
    starts: &Starts,
    (max_steps, to): (usize, usize),
    view: View,
) -> Result<PushTEvaluation> {
    Python::attach(|py| -> Result<PushTEvaluation> {
        let mut env = PushTEnv::new(py, starts, view)?;
        let steps = roll_out(&mut env, controller, (max_steps.min(MAX_STEPS), to))?;
        let seeds = match starts {
            Starts::Seeds(s) => s.as_slice(),
            Starts::States(_) => &[],
        };
        let rollouts: Vec<PushTRollout> = env
            .max_coverage
            .iter()
            .zip(steps)
            .enumerate()
            .map(|(i, (&max_coverage, steps))| PushTRollout {
                seed: seeds.get(i).copied(),
                max_reward: (max_coverage / SUCCESS_COVERAGE).clamp(0.0, 1.0),
                max_coverage,
                success: max_coverage > SUCCESS_COVERAGE,
                steps,
            })
            .collect();
        let n = rollouts.len();
        let mean =
            |f: fn(&PushTRollout) -> f64| rollouts.iter().map(f).sum::<f64>() / n.max(1) as f64;
        Ok(PushTEvaluation {
            mean_max_reward: mean(|r| r.max_reward),
            mean_max_coverage: mean(|r| r.max_coverage),
            success_rate: mean(|r| f64::from(u8::from(r.success))),
            rollouts,
        })
    })
}

/// Rolls a run out from `episodes` seeded resets (`seed`, `seed + 1`, ...; diffusion_policy's test
/// seeds start at 100000), drawing the sampling noise from `sample_seed`; an image run sees the
/// camera through `occlusion`, if any.
pub fn evaluate_policy(
    policy: &Policy,
    episodes: usize,
    (seed, sample_seed): (u64, u64),
    inference: Inference,
    occlusion: Option<Occlusion>,
) -> Result<PushTEvaluation> {
    check_run(policy)?;
    let view = if policy.cameras().is_empty() {
        View::Keypoints
    } else {
        View::Image { occlusion }
    };
    let seeds = (0..episodes as u64).map(|i| seed + i).collect();
    let mut controller = PolicyController {
        policy,
        inference,
        seed: sample_seed,
    };
    evaluate(
        &mut controller,
        &Starts::Seeds(seeds),
        (MAX_STEPS, policy.run.spec.obs_horizon),
        view,
    )
}
