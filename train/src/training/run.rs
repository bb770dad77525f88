//! A training run on disk: `run.json` (model config, objective, chunk spec, normalizer, settings, loss
//! history) beside `model.safetensors` (raw weights), `ema.safetensors` (the weights sampling uses)
//! and `optimizer.safetensors` (AdamW moments, for `--resume`). Each checkpoint replaces the folder
//! atomically, so a crash leaves the previous checkpoint whole.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use dpdata_schemas::atomic::StagedDir;
use dpdata_schemas::chunk::build::{ChunkNormalizers, ChunkSpec};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::nn::fusion::{FusedNet, FusionSettings};
use crate::nn::spec::{ParamLayout, ParamSpec};
use crate::nn::spec::{Preset, ShapeOverrides, UnetConfig};
use crate::nn::vision::{CameraInput, EncoderConfig, ImageConditionedNet, VisionSettings};
use crate::nn::weights::Weights;
use crate::training::instruction::TextSettings;
use crate::training::objective::Objective;
use crate::training::optim::{AdamW, AdamWConfig};

/// The format tag of `run.json`.
pub const RUN_FORMAT: &str = "dpdata.run/1";

/// Settings of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// The model size.
    pub preset: Preset,
    /// Changes to the preset's shape.
    #[serde(default, skip_serializing_if = "ShapeOverrides::is_empty")]
    pub shape: ShapeOverrides,
    /// Total optimizer steps.
    pub steps: usize,
    /// Rows per batch.
    pub batch_size: usize,
    /// Seed of initialisation, split, shuffling and noise.
    pub seed: u64,
    /// AdamW settings.
    pub optimizer: AdamWConfig,
    /// Linear warmup steps before the cosine decay.
    pub warmup: usize,
    /// Fraction of episodes held out for validation.
    pub val_ratio: f64,
    /// Image conditioning: an encoder per camera, the crop and the online augmentation (none:
    /// the policy sees the low-dim state only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vision: Option<VisionSettings>,
    /// The instruction's encoder (none: the policy reads no instruction).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<TextSettings>,
    /// The fusion of the inputs into the U-Net's global condition (none: `concat`, the inputs
    /// side by side).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fusion: Option<FusionSettings>,
}

impl TrainSettings {
    /// The network these settings train for the given action width and observation condition
    /// width (the state window and the cameras' features) in `obs_tokens` fusion tokens (a
    /// camera's features or the state window each): the fusion's width, or the observation's and
    /// instruction's side by side; under `--fusion cross`, the fused tokens as its context.
    pub fn model(
        &self,
        input_dim: usize,
        (obs_cond_dim, obs_tokens): (usize, usize),
    ) -> UnetConfig {
        let text_dim = self.text.as_ref().map_or(0, |t| t.dim);
        let global_cond_dim = match &self.fusion {
            Some(fusion) => fusion.width,
            None => obs_cond_dim + text_dim,
        };
        let mut model = self
            .shape
            .apply(self.preset.config(input_dim, global_cond_dim));
        model.context = self
            .fusion
            .as_ref()
            .and_then(|fusion| fusion.context(obs_tokens + usize::from(text_dim > 0)));
        model
    }

    /// Whether the run's condition goes through a [`FusedNet`] (an instruction, or a fusion).
    pub fn fused(&self) -> bool {
        self.text.is_some() || self.fusion.is_some()
    }
}

/// How a run trained against a wall-clock budget (`dpdata train --minutes`) fixed its step count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimeBudget {
    /// The budget.
    pub minutes: f64,
    /// Steps run before the plan was made (all inside the warmup, whose learning rates do not
    /// depend on the total).
    pub calibration_steps: usize,
    /// Seconds those steps took.
    #[serde(default)]
    pub calibration_seconds: f64,
    /// The steps before this one were not timed (the first are slower than the rest).
    #[serde(default)]
    pub timed_from: usize,
    /// Seconds per step from `timed_from` to `calibration_steps`.
    pub seconds_per_step: f64,
    /// The total the cosine schedule ran over (`settings.steps`): `--steps` with this value
    /// reproduces the weights.
    pub planned_steps: usize,
    /// The step reached, when the budget ran out before the plan did (then `--steps planned
    /// --stop-at reached` reproduces the weights).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped_at: Option<usize>,
}

/// How a run's policy is sampled unless a command says otherwise (`dpdata train --config`'s
/// `[sampling]`): the recipe travels with the weights.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingDefaults {
    /// Ancestral DDPM over every training step instead of DDIM.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub ddpm: bool,
    /// DDIM steps (DDPM runs) or iterations (CIDM runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// Actions executed per decision in closed loop (at most the chunk's steps after To - 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_horizon: Option<usize>,
}

impl SamplingDefaults {
    /// Whether nothing is set.
    pub fn is_empty(&self) -> bool {
        *self == SamplingDefaults::default()
    }
}

/// One point of the loss history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LossPoint {
    /// Optimizer steps taken.
    pub step: usize,
    /// Mean training loss since the previous point.
    pub loss: f64,
    /// Validation loss (raw weights), when measured.
    pub val_loss: Option<f64>,
    /// Learning rate at this step.
    pub lr: f64,
}

/// The content of `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunFile {
    /// Always [`RUN_FORMAT`].
    pub format: String,
    /// The network.
    pub model: UnetConfig,
    /// The objective.
    pub objective: Objective,
    /// Diffusion training steps of the noise schedule.
    pub diffusion_steps: usize,
    /// The chunk spec of the training data (horizons, features, action representation).
    pub spec: ChunkSpec,
    /// The normalizers of the training data.
    pub normalizers: ChunkNormalizers,
    /// The dataset trained on, as given.
    pub dataset: String,
    /// Settings.
    pub settings: TrainSettings,
    /// Optimizer steps done.
    pub step: usize,
    /// Held-out episodes.
    pub val_episodes: Vec<i64>,
    /// Loss history.
    pub history: Vec<LossPoint>,
    /// The wall-clock budget, for `--minutes` runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<TimeBudget>,
    /// How the policy is sampled by default.
    #[serde(default, skip_serializing_if = "SamplingDefaults::is_empty")]
    pub sampling: SamplingDefaults,
    /// The cameras of an image-conditioned run, in condition order (empty: state only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<CameraInput>,
    /// The instructions of the training data, in `task_index` order (the rows of a `table`
    /// run's table; empty for a run without instructions).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tasks: Vec<String>,
}

impl RunFile {
    /// Reads `RUN/run.json`.
    pub fn read(run: &Path) -> Result<RunFile> {
        let path = run.join("run.json");
        let text = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let file: RunFile = serde_json::from_slice(&text).map_err(|e| Error::json(&path, e))?;
        if file.format != RUN_FORMAT {
            return Err(Error::checkpoint(
                &path,
                format!("format `{}` is not `{RUN_FORMAT}`", file.format),
            ));
        }
        file.model
            .validate(file.spec.pred_horizon)
            .map_err(|e| Error::checkpoint(&path, e.to_string()))?;
        file.param_layout()
            .map_err(|e| Error::checkpoint(&path, e.to_string()))?;
        Ok(file)
    }

    fn camera_encoders(&self) -> Vec<(String, EncoderConfig)> {
        self.cameras
            .iter()
            .map(|c| (c.name.clone(), c.encoder.clone()))
            .collect()
    }

    /// The image-conditioned network of a run with cameras whose condition is not fused (`None`
    /// for a state-only or fused run).
    pub fn image_network(&self) -> Result<Option<ImageConditionedNet>> {
        if self.cameras.is_empty() || self.settings.fused() {
            return Ok(None);
        }
        ImageConditionedNet::new(
            &self.model,
            &self.camera_encoders(),
            self.spec.obs_horizon,
            self.spec.obs_dim,
        )
        .map(Some)
    }

    /// The fused network of a run with an instruction or a fusion (`None` otherwise).
    pub fn fused_network(&self) -> Result<Option<FusedNet>> {
        if !self.settings.fused() {
            return Ok(None);
        }
        let text = self
            .settings
            .text
            .as_ref()
            .map_or(crate::nn::fusion::TextShape::None, |t| {
                t.shape(self.tasks.len())
            });
        FusedNet::new(
            &self.model,
            &self.camera_encoders(),
            (self.spec.obs_horizon, self.spec.obs_dim),
            text,
            self.settings.fusion.as_ref(),
        )
        .map(Some)
    }

    /// Every parameter of the run's network in checkpoint order: the U-Net's, then each camera
    /// encoder's, the fusion's and the instruction table's.
    pub fn param_layout(&self) -> Result<ParamLayout> {
        if let Some(net) = self.fused_network()? {
            return Ok(net.layout().clone());
        }
        Ok(match self.image_network()? {
            Some(net) => net.layout().clone(),
            None => ParamLayout::new(self.model.param_specs()),
        })
    }

    /// The parameters' specs (see [`RunFile::param_layout`]).
    pub fn param_specs(&self) -> Result<Vec<ParamSpec>> {
        Ok(self.param_layout()?.specs().to_vec())
    }
}

/// Writes a checkpoint: the run file, raw and EMA weights, and the optimizer moments.
pub fn save(run: &Path, file: &RunFile, optimizer: &AdamW) -> Result<()> {
    let layout = file.param_layout()?;
    let staged = StagedDir::create(run, true)?;
    let dir = staged.path();
    let json =
        serde_json::to_vec_pretty(file).map_err(|e| Error::json(&dir.join("run.json"), e))?;
    let path = dir.join("run.json");
    std::fs::write(&path, json).map_err(|e| Error::io(&path, e))?;
    Weights::from_flat(&layout, &optimizer.params, "")?.save(&dir.join("model.safetensors"))?;
    Weights::from_flat(&layout, &optimizer.ema, "")?.save(&dir.join("ema.safetensors"))?;
    let mut moments: BTreeMap<String, Tensor> = BTreeMap::new();
    for (prefix, values) in [("m.", &optimizer.m), ("v.", &optimizer.v)] {
        let part = Weights::from_flat(&layout, values, prefix)?;
        moments.extend(part.iter().map(|(k, t)| (k.clone(), t.clone())));
    }
    Weights::from_map(moments).save(&dir.join("optimizer.safetensors"))?;
    staged.commit()?;
    Ok(())
}

/// The EMA weights of a run, checked against its model config.
pub fn load_ema(run: &Path, file: &RunFile) -> Result<Weights> {
    Weights::load(&run.join("ema.safetensors"), &file.param_specs()?)
}

/// Restores an optimizer (raw weights, moments, EMA, step count) from a run folder.
pub fn load_optimizer(run: &Path, file: &RunFile) -> Result<AdamW> {
    let layout = file.param_layout()?;
    let raw = Weights::load(&run.join("model.safetensors"), layout.specs())?;
    let ema = Weights::load(&run.join("ema.safetensors"), layout.specs())?;
    let path = run.join("optimizer.safetensors");
    let moments = candle_core::safetensors::load(&path, &Device::Cpu)
        .map_err(|e| Error::checkpoint(&path, e.to_string()))?;
    let moment = |prefix: &str| -> Result<Vec<f32>> {
        let mut flat = Vec::with_capacity(layout.total());
        for spec in layout.specs() {
            let key = format!("{prefix}{}", spec.name);
            let t = moments
                .get(&key)
                .ok_or_else(|| Error::checkpoint(&path, format!("no tensor `{key}`")))?;
            if t.elem_count() != layout.slot(&spec.name)?.len {
                return Err(Error::checkpoint(
                    &path,
                    format!(
                        "`{key}` has {} values, the model needs {:?}",
                        t.elem_count(),
                        spec.shape
                    ),
                ));
            }
            flat.extend(crate::nn::spec::pack(
                spec,
                &t.flatten_all()?.to_vec1::<f32>()?,
            ));
        }
        Ok(flat)
    };
    let mut optimizer = AdamW::new(file.settings.optimizer, raw.flatten(&layout)?);
    optimizer.m = moment("m.")?;
    optimizer.v = moment("v.")?;
    optimizer.ema = ema.flatten(&layout)?;
    optimizer.step = file.step;
    Ok(optimizer)
}
