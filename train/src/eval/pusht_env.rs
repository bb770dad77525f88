//! Closed-loop evaluation in gym-pusht (pinned `gym-pusht==0.1.8`, through an embedded Python):
//! receding horizon with the run's To and Ta, at most 300 steps, observations built as
//! `presets/pusht.toml` builds them (the 9 block keypoints of the state's pose, then the agent) or,
//! for an image run, as `presets/pusht-image.toml` does (the agent's position and gym-pusht's 96x96
//! render, maybe occluded).
//! An episode's score is its largest `clip(coverage / 0.95, 0, 1)` (diffusion_policy's max reward);
//! it succeeds when the coverage passes 0.95, where gym-pusht ends the episode.

use dpdata_tasks::pusht::{self, OBS_DIM};
use pyo3::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result, SimulatorError};
use crate::eval::occlusion::{Occluder, Occlusion};
use crate::eval::policy::{Inference, Policy};
use crate::eval::rollout::MAX_STEPS;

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

/// One decision's observations of the listed episodes: each one's last To observation rows and,
/// for [`View::Image`], its last To frames (HWC bytes, oldest first; empty otherwise).
pub struct Observed<'a> {
    /// Observation rows per episode.
    pub histories: &'a [&'a [Vec<f64>]],
    /// Frames per episode.
    pub frames: &'a [&'a [Vec<u8>]],
}

/// What chooses the actions.
pub trait Controller {
    /// The next absolute actions (each `[x, y]`) of every listed episode, given what each one
    /// observed; an empty list ends that episode.
    fn next(
        &mut self,
        episodes: &[usize],
        observed: &Observed,
        decision: u64,
    ) -> Result<Vec<Vec<[f64; 2]>>>;
}

/// A trained run: the first Ta actions of each sampled chunk.
pub struct PolicyController<'a> {
    /// The run.
    pub policy: &'a Policy,
    /// DDIM/DDPM/CIDM steps.
    pub inference: Inference,
    /// Seed of the sampling noise.
    pub seed: u64,
}

impl Controller for PolicyController<'_> {
    fn next(
        &mut self,
        _episodes: &[usize],
        observed: &Observed,
        decision: u64,
    ) -> Result<Vec<Vec<[f64; 2]>>> {
        let histories = observed.histories;
        let mut state = Vec::with_capacity(histories.len() * self.policy.obs_width());
        for history in histories {
            state.extend(self.policy.normalize_history(history)?);
        }
        let mut stacked = Vec::new();
        if !self.policy.cameras().is_empty() {
            for frames in observed.frames {
                self.policy.stack_frames(frames, &mut stacked)?;
            }
        }
        let frames = if stacked.is_empty() {
            Vec::new()
        } else {
            vec![stacked; self.policy.cameras().len()]
        };
        let cond = self.policy.condition(&state, &frames)?;
        let chunks =
            self.policy
                .sample_batch(&cond, self.inference, self.seed ^ (decision << 32))?;
        let width = self.policy.horizon() * self.policy.action_dim();
        Ok((0..histories.len())
            .map(|k| {
                let obs = &state[k * self.policy.obs_width()..(k + 1) * self.policy.obs_width()];
                let chunk = self
                    .policy
                    .to_absolute(obs, &chunks[k * width..(k + 1) * width]);
                self.policy
                    .executed(&chunk)
                    .chunks_exact(2)
                    .map(|a| [a[0], a[1]])
                    .collect()
            })
            .collect())
    }
}

/// Recorded actions replayed open loop, `per_decision` at a time (a scripted policy that checks the
/// harness: from a demo's first state it must reach what a direct replay reaches).
pub struct Replay {
    /// Each episode's actions.
    pub actions: Vec<Vec<[f64; 2]>>,
    /// Actions handed out per decision.
    pub per_decision: usize,
    /// How far each episode has got.
    pub cursor: Vec<usize>,
}

impl Controller for Replay {
    fn next(
        &mut self,
        episodes: &[usize],
        _observed: &Observed,
        _decision: u64,
    ) -> Result<Vec<Vec<[f64; 2]>>> {
        Ok(episodes
            .iter()
            .map(|e| {
                let (actions, at) = (&self.actions[*e], self.cursor[*e]);
                let end = (at + self.per_decision).min(actions.len());
                self.cursor[*e] = end;
                actions[at..end].to_vec()
            })
            .collect())
    }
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

/// Rolls every start out with `controller` for at most `max_steps` steps (all episodes advanced
/// together: one controller call per decision for all running episodes), each seeing `view`.
pub fn evaluate(
    controller: &mut dyn Controller,
    starts: &Starts,
    (max_steps, to): (usize, usize),
    view: View,
) -> Result<PushTEvaluation> {
    let max_steps = max_steps.min(MAX_STEPS);
    Python::attach(|py| -> Result<PushTEvaluation> {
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
        let first: Vec<Vec<f64>> = batch
            .call_method0("states")
            .and_then(|s| s.extract())
            .map_err(|e| python_error(py, &e))?;
        let coverages: Vec<f64> = batch
            .call_method0("coverages")
            .and_then(|s| s.extract())
            .map_err(|e| python_error(py, &e))?;
        let n = first.len();
        let mut histories: Vec<Vec<Vec<f64>>> =
            first.iter().map(|s| vec![observation(view, s)]).collect();
        let mut occluders: Vec<Option<Occluder>> = (0..n)
            .map(|i| match view {
                View::Image {
                    occlusion: Some(occlusion),
                } => Some(occlusion.for_episode(seeds.get(i).copied().unwrap_or(i as u64))),
                _ => None,
            })
            .collect();
        let capture = |i: usize, occluder: &mut Option<Occluder>| -> Result<Vec<u8>> {
            let mut frame: Vec<u8> = batch
                .call_method1("pixels", (i,))
                .and_then(|r| r.extract())
                .map_err(|e| python_error(py, &e))?;
            if frame.len() != FRAME * FRAME * 3 {
                return Err(Error::Simulator(SimulatorError::Frame {
                    bytes: frame.len(),
                    side: FRAME,
                }));
            }
            if let Some(occluder) = occluder {
                occluder.cover(&mut frame, (FRAME, FRAME, 3));
            }
            Ok(frame)
        };
        let image = matches!(view, View::Image { .. });
        let mut frames: Vec<Vec<Vec<u8>>> = vec![Vec::new(); n];
        if image {
            for (i, occluder) in occluders.iter_mut().enumerate() {
                frames[i].push(capture(i, occluder)?);
            }
        }
        let mut max_coverage = coverages;
        let mut steps = vec![0usize; n];
        let mut done: Vec<bool> = max_coverage.iter().map(|c| *c > SUCCESS_COVERAGE).collect();
        for decision in 0u64.. {
            let active: Vec<usize> = (0..n).filter(|i| !done[*i]).collect();
            if active.is_empty() {
                break;
            }
            let views: Vec<&[Vec<f64>]> = active.iter().map(|i| histories[*i].as_slice()).collect();
            let seen: Vec<&[Vec<u8>]> = active.iter().map(|i| frames[*i].as_slice()).collect();
            let observed = Observed {
                histories: &views,
                frames: &seen,
            };
            let actions = controller.next(&active, &observed, decision)?;
            for (i, chunk) in active.iter().zip(actions) {
                if chunk.is_empty() {
                    done[*i] = true;
                }
                for action in chunk {
                    let (state, coverage): (Vec<f64>, f64) = batch
                        .call_method1("step", (*i, action.to_vec()))
                        .and_then(|r| r.extract())
                        .map_err(|e| python_error(py, &e))?;
                    steps[*i] += 1;
                    max_coverage[*i] = max_coverage[*i].max(coverage);
                    histories[*i].push(observation(view, &state));
                    if image {
                        frames[*i].push(capture(*i, &mut occluders[*i])?);
                    }
                    if coverage > SUCCESS_COVERAGE || steps[*i] >= max_steps {
                        done[*i] = true;
                        break;
                    }
                }
                let keep = histories[*i].len().saturating_sub(to);
                histories[*i].drain(..keep);
                let keep = frames[*i].len().saturating_sub(to);
                frames[*i].drain(..keep);
            }
        }
        let rollouts: Vec<PushTRollout> = (0..n)
            .map(|i| PushTRollout {
                seed: seeds.get(i).copied(),
                max_reward: (max_coverage[i] / SUCCESS_COVERAGE).clamp(0.0, 1.0),
                max_coverage: max_coverage[i],
                success: max_coverage[i] > SUCCESS_COVERAGE,
                steps: steps[i],
            })
            .collect();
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
