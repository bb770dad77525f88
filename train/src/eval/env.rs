//! The one receding-horizon loop every closed-loop evaluation runs: an [`Env`] holds a batch of
//! episodes and advances one of them an action at a time; a [`Controller`] chooses each running
//! episode's next actions from its last To observations; [`roll_out`] alternates the two until every
//! episode has ended or reached its step limit.

use crate::error::Result;
use crate::eval::policy::{Inference, Policy};

/// Steps after which an episode counts as timed out (diffusion_policy's `max_episode_steps` is 300).
pub const MAX_STEPS: usize = 300;

/// A batch of episodes, each stepped with `[x, y]` targets.
pub trait Env {
    /// Number of episodes.
    fn episodes(&self) -> usize;
    /// Episode `episode`'s observation row now.
    fn observation(&self, episode: usize) -> Vec<f64>;
    /// Episode `episode`'s camera frame now (HWC bytes), when the controller observes one.
    fn frame(&mut self, episode: usize) -> Result<Option<Vec<u8>>>;
    /// Whether the episode has ended before any action (a start already at its goal).
    fn ended_at_start(&self, episode: usize) -> bool;
    /// Executes one action in the episode; true when it ends with it.
    fn step(&mut self, episode: usize, action: [f64; 2]) -> Result<bool>;
}

/// One decision's observations of the listed episodes: each one's last To observation rows and,
/// when the environment has a camera, its last To frames (HWC bytes, oldest first; empty otherwise).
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

/// A trained run: the first Ta actions of each sampled chunk, the chunks of all listed episodes
/// sampled in one batch with noise drawn from `seed` and the decision's number.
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

/// Rolls every episode of `env` out with `controller`, receding horizon: at each decision the
/// controller sees every running episode's last `to` observations (and frames), and each episode
/// executes the actions it was given until it ends or has taken `max_steps`. Returns the steps each
/// episode took.
pub fn roll_out(
    env: &mut dyn Env,
    controller: &mut dyn Controller,
    (max_steps, to): (usize, usize),
) -> Result<Vec<usize>> {
    let n = env.episodes();
    let mut histories: Vec<Vec<Vec<f64>>> = (0..n).map(|i| vec![env.observation(i)]).collect();
    let mut frames: Vec<Vec<Vec<u8>>> = vec![Vec::new(); n];
    for (i, seen) in frames.iter_mut().enumerate() {
        seen.extend(env.frame(i)?);
    }
    let mut steps = vec![0usize; n];
    let mut done: Vec<bool> = (0..n).map(|i| env.ended_at_start(i)).collect();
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
        for (&i, chunk) in active.iter().zip(actions) {
            if chunk.is_empty() {
                done[i] = true;
            }
            for action in chunk {
                let ended = env.step(i, action)?;
                steps[i] += 1;
                histories[i].push(env.observation(i));
                frames[i].extend(env.frame(i)?);
                if ended || steps[i] >= max_steps {
                    done[i] = true;
                    break;
                }
            }
            let keep = histories[i].len().saturating_sub(to);
            histories[i].drain(..keep);
            let keep = frames[i].len().saturating_sub(to);
            frames[i].drain(..keep);
        }
    }
    Ok(steps)
}
