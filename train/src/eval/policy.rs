//! A trained policy: the EMA weights of a run, sampling normalized action chunks (DDPM, DDIM or CIDM
//! iterations) and turning them into absolute actions with the current state.

use std::path::Path;

use dpdata_core::rng::Rng;
use dpdata_modes::kmeans::{cluster, spread, Modes};
use dpdata_schemas::chunk::build::absolute_actions;

use crate::error::{Error, Result};
use crate::nn::fusion::{FusedNet, TextRows};
use crate::nn::infer::InferenceUnet;
use crate::nn::vision::CameraInput;
use crate::nn::vision::ImageConditionedNet;
use crate::training::cameras::{CameraFrames, FrameAugment};
use crate::training::data::ChunkData;
use crate::training::instruction::{Embed, TextSettings};
use crate::training::objective::{normal, Objective};
use crate::training::run::{self, RunFile};
use crate::training::schedule::{NoiseSchedule, Sampler};

/// How to draw samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inference {
    /// The objective's default: DDIM 16 steps for DDPM runs, 50 iterations for CIDM runs.
    Default,
    /// Ancestral DDPM over every training step.
    Ddpm,
    /// DDIM with this many steps.
    Ddim(usize),
    /// CIDM fixed-point iterations `y <- y - eps(y)`.
    Iterations(usize),
}

/// Default CIDM iterations.
pub const CIDM_ITERATIONS: usize = 50;
/// Default DDIM steps.
pub const DDIM_STEPS: usize = 16;

/// The most modes [`Policy::sample_modes`] looks for.
pub const MAX_MODES: usize = 4;

/// Action chunks sampled at one observation, with their modes and spread.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    /// The chunks in absolute units, step-major.
    pub samples: Vec<Vec<f64>>,
    /// Their clustering.
    pub modes: Modes,
    /// Standard deviation per step and dim.
    pub spread: Vec<Vec<f64>>,
}

/// The networks before the U-Net of a policy whose condition is more than its state.
#[derive(Debug)]
enum Conditioner {
    /// The cameras' encoders.
    Image(Box<ImageConditionedNet>),
    /// The observation and the instruction, fused or side by side.
    Fused(Box<FusedNet>),
}

/// The encoders' part of a policy (with the U-Net they feed, over the run's EMA weights) and each
/// camera's centre crop.
#[derive(Debug)]
struct Encoders {
    net: Conditioner,
    params: Vec<f32>,
    crops: Vec<FrameAugment>,
}

/// The instruction a policy follows, as its network reads it.
#[derive(Debug, Clone, PartialEq)]
enum Instruction {
    /// A frozen encoder's vector.
    Vector(Vec<f32>),
    /// A row of the run's table.
    Task(usize),
}

/// A run loaded for sampling.
#[derive(Debug)]
pub struct Policy {
    /// The run file.
    pub run: RunFile,
    unet: InferenceUnet,
    schedule: NoiseSchedule,
    encoders: Option<Encoders>,
    instruction: Option<Instruction>,
}

impl Policy {
    /// Loads `RUN/run.json` and the EMA weights.
    pub fn load(run_dir: &Path) -> Result<Policy> {
        let run = RunFile::read(run_dir)?;
        let weights = run::load_ema(run_dir, &run)?;
        let unet = InferenceUnet::new(&run.model, &weights)?;
        let schedule = NoiseSchedule::squaredcos_cap_v2(run.diffusion_steps);
        let net = match (run.fused_network()?, run.image_network()?) {
            (Some(net), _) => Some(Conditioner::Fused(Box::new(net))),
            (None, Some(net)) => Some(Conditioner::Image(Box::new(net))),
            (None, None) => None,
        };
        let encoders = match net {
            Some(net) => Some(Encoders {
                params: weights.flatten(match &net {
                    Conditioner::Image(n) => n.layout(),
                    Conditioner::Fused(n) => n.layout(),
                })?,
                crops: run
                    .cameras
                    .iter()
                    .map(|c| FrameAugment::new((c.encoder.height, c.encoder.width), &[]))
                    .collect(),
                net,
            }),
            None => None,
        };
        Ok(Policy {
            run,
            unet,
            schedule,
            encoders,
            instruction: None,
        })
    }

    /// The cameras the policy looks through, in the order [`Policy::condition`] takes their frames
    /// (empty for a state-only run).
    pub fn cameras(&self) -> &[CameraInput] {
        &self.run.cameras
    }

    /// The encoder the run reads its instruction with (none: it reads none).
    pub fn text(&self) -> Option<&TextSettings> {
        self.run.settings.text.as_ref()
    }

    /// Sets the instruction every following condition is made with: embedded by `embedder`,
    /// which must be the run's encoder, or looked up in a `table` run's tasks (which knows no
    /// other instruction). A run without instructions refuses any.
    pub fn instruct(&mut self, task: &str, embedder: Option<&dyn Embed>) -> Result<()> {
        let refuse = |reason: String| Error::Instruction {
            task: task.to_string(),
            reason,
        };
        let Some(text) = self.text() else {
            return Err(refuse(
                "this run was trained without instructions; train with --text-encoder to follow one"
                    .into(),
            ));
        };
        if task.trim().is_empty() {
            return Err(refuse("is empty".into()));
        }
        let instruction = if text.is_table() {
            let index = self
                .run
                .tasks
                .iter()
                .position(|t| t == task)
                .ok_or_else(|| {
                    refuse(format!(
                    "is not one of the {} instructions this `table` run was trained on ({}); a \
                     table knows no other, train with --text-encoder minilm to follow new ones",
                    self.run.tasks.len(),
                    self.run.tasks.join(" | ")
                ))
                })?;
            Instruction::Task(index)
        } else {
            let embedder = embedder.filter(|e| e.settings() == *text).ok_or_else(|| {
                refuse(format!(
                    "the run reads instructions with {} (weights sha256 {}), which is not the \
                         encoder given",
                    text.encoder, text.sha256
                ))
            })?;
            let vector = embedder
                .embed(&[task.to_string()])?
                .pop()
                .unwrap_or_default();
            Instruction::Vector(vector)
        };
        self.instruction = Some(instruction);
        Ok(())
    }

    /// The U-Net's condition for rows of observations: `state` holds each row's normalized stacked
    /// state (`rows x To x obs_dim`); `frames` holds, per camera of [`Policy::cameras`], every
    /// row's To observed frames, oldest first, as the dataset stores them (HWC bytes of the
    /// camera's `frame` size, concatenated). A state-only run takes no frames. A run with
    /// instructions conditions every row on the one [`Policy::instruct`] set.
    pub fn condition(&self, state: &[f32], frames: &[Vec<u8>]) -> Result<Vec<f32>> {
        let width = self.obs_width();
        if state.is_empty() || !state.len().is_multiple_of(width) {
            return Err(Error::Observation {
                what: "the stacked states",
                got: state.len(),
                needs: width,
                layout: format!(
                    "rows of To {} x obs_dim {}",
                    self.run.spec.obs_horizon, self.run.spec.obs_dim
                ),
            });
        }
        let Some(encoders) = &self.encoders else {
            if !frames.is_empty() {
                return Err(Error::frames_for_state_run(frames.len()));
            }
            return Ok(state.to_vec());
        };
        let rows = state.len() / width;
        let names = || {
            self.cameras()
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if frames.len() != self.cameras().len() {
            return Err(Error::Observation {
                what: "camera frames",
                got: frames.len(),
                needs: self.cameras().len(),
                layout: format!("one frame stack per camera: {}", names()),
            });
        }
        let observed = rows * self.run.spec.obs_horizon;
        let mut prepared = Vec::with_capacity(frames.len());
        for ((camera, crop), bytes) in self.cameras().iter().zip(&encoders.crops).zip(frames) {
            let [h, w, c] = camera.frame;
            let size = h * w * c;
            if bytes.len() != observed * size {
                return Err(Error::Observation {
                    what: "a camera's frames",
                    got: bytes.len(),
                    needs: observed * size,
                    layout: format!(
                        "`{}`: {rows} rows x To {} frames of {h}x{w}x{c} bytes",
                        camera.name, self.run.spec.obs_horizon
                    ),
                });
            }
            let mut values = Vec::with_capacity(observed * crop.crop.0 * crop.crop.1 * c);
            for frame in bytes.chunks_exact(size) {
                values.extend(crop.prepare(frame, (h, w, c), None)?);
            }
            prepared.push(values);
        }
        let slices: Vec<&[f32]> = prepared.iter().map(Vec::as_slice).collect();
        let params = &encoders.params;
        match &encoders.net {
            Conditioner::Image(net) => {
                crate::nn::unet::on_worker(|| net.condition(params, &slices, state, rows))
            }
            Conditioner::Fused(net) => {
                let (vectors, tasks);
                let text = match (self.text(), &self.instruction) {
                    (None, _) => TextRows::None,
                    (Some(_), Some(Instruction::Vector(v))) => {
                        vectors = v.repeat(rows);
                        TextRows::Vectors(&vectors)
                    }
                    (Some(_), Some(Instruction::Task(t))) => {
                        tasks = vec![*t; rows];
                        TextRows::Tasks(&tasks)
                    }
                    (Some(_), None) => {
                        return Err(Error::Instruction {
                            task: String::new(),
                            reason: format!(
                                "none given; this run follows instructions (pass --task, or \
                                 \"task\" in a request; it was trained on: {})",
                                self.run.tasks.join(" | ")
                            ),
                        })
                    }
                };
                crate::nn::unet::on_worker(|| net.condition(params, &slices, state, text, rows))
            }
        }
    }

    /// One camera's last observed frames (oldest first) as [`Policy::condition`] takes them for a
    /// row: the last To, fewer padded by repeating the oldest, as [`Policy::normalize_history`]
    /// pads the state, appended to `out`.
    pub fn stack_frames(&self, frames: &[Vec<u8>], out: &mut Vec<u8>) -> Result<()> {
        stack_frames(frames, self.run.spec.obs_horizon, out)
    }

    /// Every frame of the policy's cameras in the dataset at `dataset` (none for a state-only run),
    /// for [`Policy::sample_modes_at`].
    pub fn dataset_frames(&self, dataset: &Path) -> Result<Vec<CameraFrames>> {
        if self.cameras().is_empty() {
            return Ok(Vec::new());
        }
        let names: Vec<String> = self.cameras().iter().map(|c| c.name.clone()).collect();
        CameraFrames::open(dataset, &names)
    }

    /// Tp.
    pub fn horizon(&self) -> usize {
        self.run.spec.pred_horizon
    }

    /// Values per action step.
    pub fn action_dim(&self) -> usize {
        self.run.spec.codec.action_dim
    }

    /// Width of the stacked normalized observation.
    pub fn obs_width(&self) -> usize {
        self.run.spec.obs_horizon * self.run.spec.obs_dim
    }

    /// `n` normalized chunks (`n x Tp x D`, row-major) for one normalized stacked observation and,
    /// for an image run, its cameras' frames (as [`Policy::condition`] takes them).
    pub fn sample_normalized(
        &self,
        obs: &[f32],
        frames: &[Vec<u8>],
        n: usize,
        inference: Inference,
        seed: u64,
    ) -> Result<Vec<f32>> {
        if obs.len() != self.obs_width() {
            return Err(Error::Observation {
                what: "observation",
                got: obs.len(),
                needs: self.obs_width(),
                layout: format!(
                    "To {} x obs_dim {}",
                    self.run.spec.obs_horizon, self.run.spec.obs_dim
                ),
            });
        }
        let one = self.condition(obs, frames)?;
        let cond: Vec<f32> = one.iter().copied().cycle().take(n * one.len()).collect();
        self.sample_batch(&cond, inference, seed)
    }

    /// One normalized chunk per row of `cond` (rows of [`Policy::condition`]), drawn together in
    /// one batch.
    pub fn sample_batch(&self, cond: &[f32], inference: Inference, seed: u64) -> Result<Vec<f32>> {
        denoise(
            &self.unet,
            &self.schedule,
            self.run.objective,
            cond,
            self.horizon(),
            inference,
            seed,
        )
    }

    /// `n` chunks in absolute units (`n` vectors of `Tp x D`) for a normalized stacked observation
    /// (and an image run's frames).
    pub fn sample(
        &self,
        obs: &[f32],
        frames: &[Vec<u8>],
        n: usize,
        inference: Inference,
        seed: u64,
    ) -> Result<Vec<Vec<f64>>> {
        let normalized = self.sample_normalized(obs, frames, n, inference, seed)?;
        let width = self.horizon() * self.action_dim();
        Ok(normalized
            .chunks_exact(width)
            .map(|chunk| self.to_absolute(obs, chunk))
            .collect())
    }

    /// A normalized chunk in absolute units, given the normalized observation it was sampled for.
    pub fn to_absolute(&self, obs: &[f32], chunk: &[f32]) -> Vec<f64> {
        absolute_actions(&self.run.spec, &self.run.normalizers, obs, chunk)
    }

    /// Normalizes the last To raw observation rows (each `obs_dim` wide, oldest first; fewer rows
    /// are padded by repeating the oldest, as diffusion_policy does at reset).
    pub fn normalize_history(&self, rows: &[Vec<f64>]) -> Result<Vec<f32>> {
        let spec = &self.run.spec;
        if rows.is_empty() {
            return Err(Error::NoObservation);
        }
        if let Some(bad) = rows.iter().find(|r| r.len() != spec.obs_dim) {
            return Err(Error::Observation {
                what: "an observation row",
                got: bad.len(),
                needs: spec.obs_dim,
                layout: spec
                    .obs_features
                    .iter()
                    .map(|p| format!("{} [{}]", p.name, p.dim))
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        let to = spec.obs_horizon;
        let recent = &rows[rows.len().saturating_sub(to)..];
        let mut stacked = Vec::with_capacity(to * spec.obs_dim);
        for _ in recent.len()..to {
            stacked.extend_from_slice(&recent[0]);
        }
        for row in recent {
            stacked.extend_from_slice(row);
        }
        Ok(self
            .run
            .normalizers
            .obs
            .normalize(&stacked)
            .into_iter()
            .map(|v| v as f32)
            .collect())
    }

    /// Actions executed per decision: the run's `[sampling] action_horizon`, else the chunks' Ta.
    pub fn action_horizon(&self) -> usize {
        self.run
            .sampling
            .action_horizon
            .unwrap_or(self.run.spec.action_horizon)
    }

    /// Executes `ta` actions per decision from now on (1 up to `Tp - To + 1`).
    pub fn set_action_horizon(&mut self, ta: usize) -> Result<()> {
        let most = self.horizon() + 1 - self.run.spec.obs_horizon;
        if ta == 0 || ta > most {
            return Err(Error::Setting {
                name: "--action-horizon",
                value: ta.to_string(),
                reason: format!(
                    "must be 1 to {most}: the chunk has {} steps and starts To - 1 = {} steps back",
                    self.horizon(),
                    self.run.spec.obs_horizon - 1
                ),
            });
        }
        self.run.sampling.action_horizon = Some(ta);
        Ok(())
    }

    /// The executed part of an absolute chunk: steps `To - 1 .. To - 1 + Ta`.
    pub fn executed<'a>(&self, chunk: &'a [f64]) -> &'a [f64] {
        let (to, ta, d) = (
            self.run.spec.obs_horizon,
            self.action_horizon(),
            self.action_dim(),
        );
        let start = (to - 1) * d;
        &chunk[start..(start + ta * d).min(chunk.len())]
    }

    /// The inference a command's `--ddpm` / `--steps` choose for this run: `steps` are DDIM steps
    /// for a DDPM run and iterations for a CIDM run; without them, the run's `[sampling]` defaults.
    pub fn inference(&self, ddpm: bool, steps: Option<usize>) -> Inference {
        let cidm = matches!(self.run.objective, Objective::Cidm { .. });
        let ddpm = ddpm || (steps.is_none() && self.run.sampling.ddpm);
        let steps = steps.or(self.run.sampling.steps);
        match (ddpm, steps) {
            (true, _) => Inference::Ddpm,
            (false, Some(k)) if cidm => Inference::Iterations(k),
            (false, Some(k)) => Inference::Ddim(k),
            (false, None) => Inference::Default,
        }
    }

    /// Loads a run and the chunks of a dataset it can sample at (their chunk specs must agree).
    pub fn load_with_data(run_dir: &Path, dataset: &Path) -> Result<(Policy, ChunkData)> {
        let policy = Policy::load(run_dir)?;
        let data = ChunkData::open(dataset)?;
        if data.file.spec != policy.run.spec {
            return Err(Error::Dataset {
                path: dataset.to_path_buf(),
                reason: format!(
                    "its chunk spec differs from the one {} was trained on",
                    run_dir.display()
                ),
            });
        }
        Ok((policy, data))
    }

    /// `n` chunks sampled at a normalized stacked observation, clustered into at most
    /// [`MAX_MODES`] modes.
    pub fn sample_modes(
        &self,
        obs: &[f32],
        frames: &[Vec<u8>],
        n: usize,
        inference: Inference,
        seed: u64,
    ) -> Result<Sampled> {
        let samples = self.sample(obs, frames, n, inference, seed)?;
        let modes = cluster(&samples, MAX_MODES, seed);
        let spread = spread(&samples, self.action_dim());
        Ok(Sampled {
            samples,
            modes,
            spread,
        })
    }

    /// [`Policy::sample_modes`] at the observation of `(episode, frame)` in a dataset's chunks
    /// (with the dataset's frames of the policy's cameras, [`Policy::dataset_frames`]).
    pub fn sample_modes_at(
        &self,
        (data, cameras): (&ChunkData, &[CameraFrames]),
        (episode, frame): (i64, i64),
        n: usize,
        inference: Inference,
        seed: u64,
    ) -> Result<Sampled> {
        let row = data.find(episode, frame)?;
        let to = data.file.spec.obs_horizon;
        let frames = cameras
            .iter()
            .map(|camera| {
                let mut bytes = Vec::new();
                for index in &data.obs_index[row * to..(row + 1) * to] {
                    bytes.extend_from_slice(camera.frame(*index)?);
                }
                Ok(bytes)
            })
            .collect::<Result<Vec<_>>>()?;
        self.sample_modes(data.obs_row(row), &frames, n, inference, seed)
    }
}

/// The last `to` of one camera's `frames` (oldest first), fewer padded by repeating the oldest,
/// appended to `out`.
pub(crate) fn stack_frames(frames: &[Vec<u8>], to: usize, out: &mut Vec<u8>) -> Result<()> {
    let recent = &frames[frames.len().saturating_sub(to)..];
    let oldest = recent.first().ok_or(Error::NoObservation)?;
    for _ in recent.len()..to {
        out.extend_from_slice(oldest);
    }
    for frame in recent {
        out.extend_from_slice(frame);
    }
    Ok(())
}

/// Draws one normalized chunk of `horizon` steps from `unet` per row of `cond` (normalized stacked
/// observations or fused conditions, `condition_width` wide): DDPM or DDIM steps from Gaussian
/// noise for DDPM runs,
/// `y <- y - eps(y)` iterations from a uniform draw over [-1, 1] for CIDM runs.
pub fn denoise(
    unet: &InferenceUnet,
    schedule: &NoiseSchedule,
    objective: Objective,
    cond: &[f32],
    horizon: usize,
    inference: Inference,
    seed: u64,
) -> Result<Vec<f32>> {
    crate::nn::unet::on_worker(|| {
        let (t, d) = (horizon, unet.config().input_dim);
        let n = cond.len() / unet.config().condition_width().max(1);
        let mut rng = Rng::new(seed);
        let width = n * t * d;
        let predict = |x: &[f32], step: f32| unet.forward(x, &vec![step; n], cond, t);
        match (objective, inference) {
            (Objective::Cidm { .. }, Inference::Default | Inference::Iterations(_)) => {
                let iterations = match inference {
                    Inference::Iterations(k) => k,
                    _ => CIDM_ITERATIONS,
                };
                let mut y: Vec<f32> = (0..width).map(|_| rng.range(-1.0, 1.0) as f32).collect();
                for _ in 0..iterations {
                    let field = predict(&y, 0.0)?;
                    for (v, e) in y.iter_mut().zip(field) {
                        *v = (*v - e).clamp(-1.0, 1.0);
                    }
                }
                Ok(y)
            }
            (Objective::Ddpm, Inference::Iterations(_)) => Err(Error::Setting {
                name: "sampling",
                value: "by CIDM iterations".into(),
                reason: "needs a CIDM run; DDPM runs take --ddpm or --steps DDIM steps".into(),
            }),
            (Objective::Cidm { .. }, _) => Err(Error::Setting {
                name: "sampling",
                value: "by DDPM or DDIM".into(),
                reason: "needs a DDPM run; CIDM runs take --steps iterations".into(),
            }),
            (Objective::Ddpm, _) => {
                let sampler = match inference {
                    Inference::Ddpm => Sampler::Ddpm,
                    Inference::Ddim(steps) => Sampler::Ddim { steps },
                    _ => Sampler::Ddim { steps: DDIM_STEPS },
                };
                let timesteps = schedule.timesteps(sampler);
                let mut x: Vec<f32> = (0..width).map(|_| normal(&mut rng)).collect();
                let mut noise = vec![0f32; width];
                for (i, step) in timesteps.iter().enumerate() {
                    let eps = predict(&x, *step as f32)?;
                    match sampler {
                        Sampler::Ddpm => {
                            noise.iter_mut().for_each(|z| *z = normal(&mut rng));
                            schedule.ddpm_step(&mut x, &eps, *step, &noise);
                        }
                        Sampler::Ddim { .. } => {
                            schedule.ddim_step(&mut x, &eps, *step, timesteps.get(i + 1).copied());
                        }
                    }
                }
                Ok(x)
            }
        }
    })
}
