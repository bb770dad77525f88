//! `dpdata train`: a Diffusion Policy (or CIDM) U-Net on a dataset's chunks.

use std::path::{Path, PathBuf};

use anyhow::Context;
use dpdata_train::nn::fusion::{FusionMode, FusionSettings};
use dpdata_train::nn::spec::ShapeOverrides;
use dpdata_train::nn::vision::EncoderKind;
use dpdata_train::nn::vision::VisionSettings;
use dpdata_train::training::objective::Objective;
use dpdata_train::training::optim::AdamWConfig;
use dpdata_train::training::recipe::Recipe;
use dpdata_train::training::run::{SamplingDefaults, TrainSettings};
use dpdata_train::{Preset, TrainOptions};

/// `--objective` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectiveArg {
    /// DDPM noise prediction (100 steps, squaredcos_cap_v2, MSE).
    Ddpm,
    /// CIDM: time-invariant clipped denoising field, central sampling, radial L1 loss.
    Cidm,
}

/// `--preset` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PresetArg {
    /// down_dims [8, 16, 32], step embedding 16.
    Tiny,
    /// down_dims [32, 64, 128], step embedding 64 (1.18M parameters on Push-T).
    Small,
    /// down_dims [64, 128, 256], step embedding 256 (5.4M parameters on Push-T).
    Reference,
    /// down_dims [256, 512, 1024], step embedding 256 (65.8M parameters on Push-T).
    Paper,
}

impl From<PresetArg> for Preset {
    fn from(arg: PresetArg) -> Preset {
        match arg {
            PresetArg::Tiny => Preset::Tiny,
            PresetArg::Small => Preset::Small,
            PresetArg::Reference => Preset::Reference,
            PresetArg::Paper => Preset::Paper,
        }
    }
}

/// Arguments of `dpdata train`. Every setting can also come from `--config`; a flag given on the
/// command line wins over the file.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dpdata dataset (with dpdata/chunks.json).
    pub dataset: PathBuf,
    /// The run folder to write (checkpoints replace it atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// A train config (TOML): any of the settings below by their flag's name with `_` for `-`
    /// (`preset`, `down_dims`, `lr`, `minutes`, ...), plus `[sampling]` (`steps`, `ddpm`,
    /// `action_horizon`), the run's default inference. See presets/pusht-train.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The run's settings, each also a key of `--config`.
    #[command(flatten)]
    pub knobs: TrainKnobs,
    /// How the run is driven: logging, checkpoints, resuming, stopping.
    #[command(flatten)]
    pub control: RunControl,
}

/// How a run is driven, which no train config gives: its log lines, checkpoints, resuming and
/// stopping early.
#[derive(Debug, Clone, clap::Args)]
pub struct RunControl {
    /// Steps between log lines with the validation loss.
    #[arg(long, default_value_t = 100)]
    pub log_every: usize,
    /// Steps between checkpoints (the last step is always saved).
    #[arg(long, default_value_t = 1000)]
    pub checkpoint_every: usize,
    /// Continue the run in --out (same dataset, network and objective) up to --steps. The learning-rate
    /// schedule spans --steps, so resuming with the --steps of the first invocation continues the same
    /// run exactly; a larger --steps stretches the rest of the schedule.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this step (a checkpoint is written), as an interruption would; --resume continues.
    #[arg(long)]
    pub stop_at: Option<usize>,
}

/// The settings of a run that a flag or the train config (`--config`) may give, each by its flag's
/// name with `_` for `-`. The command line's win over the file's ([`TrainKnobs::over`]), then the
/// defaults fill the rest ([`TrainKnobs::resolve`]), once.
#[derive(Debug, Default, clap::Args, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainKnobs {
    /// Model size [default: small].
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// Channels per U-Net level, replacing the preset's (e.g. `64,128,256`).
    #[arg(long, value_delimiter = ',')]
    pub down_dims: Option<Vec<usize>>,
    /// Width of the diffusion-step embedding, replacing the preset's.
    #[arg(long)]
    pub step_embed_dim: Option<usize>,
    /// Convolution kernel size (odd), replacing the preset's 5.
    #[arg(long)]
    pub kernel_size: Option<usize>,
    /// Training objective [default: ddpm].
    #[arg(long, value_enum)]
    pub objective: Option<ObjectiveArg>,
    /// Total optimizer steps [default: 3000].
    #[arg(long, conflicts_with = "minutes")]
    pub steps: Option<usize>,
    /// Train for this many minutes instead of a number of steps: the warmup's steps (up to 500, or
    /// a tenth of the budget) run, those after the first fifth are timed, the total is planned from
    /// their pace and the cosine schedule runs over it; run.json records the plan, and `--steps`
    /// with its `planned_steps` reproduces the weights.
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Chunk rows per batch [default: the preset's, 256; `dpdata config show --train`].
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Seed of initialisation, split, shuffling and noise [default: 42].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Peak learning rate (AdamW, betas 0.95/0.999, weight decay 1e-6) [default: the preset's:
    /// 1e-3 for tiny and small, Push-T's CPU recipe; 1e-4 for reference and paper, the paper's].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Linear warmup steps before the cosine decay [default: the preset's, 500; at most half the
    /// steps].
    #[arg(long)]
    pub warmup: Option<usize>,
    /// Fraction of episodes held out for validation [default: 0.02].
    #[arg(long)]
    pub val_ratio: Option<f64>,
    /// CIDM's clipping radius c in normalized action units (over the whole chunk) [default: 0.5].
    #[arg(long)]
    pub cidm_radius: Option<f64>,
    /// Condition on camera frames through this encoder, one per camera, trained end to end with
    /// the U-Net: `small` (three conv + GroupNorm + Mish layers, minutes on two cores) or
    /// `resnet18` (diffusion_policy's ResNet-18 with GroupNorm); both end in a 32-keypoint spatial
    /// softmax and 64 features per camera.
    #[arg(long, value_enum)]
    pub encoder: Option<EncoderArg>,
    /// The image features the policy sees, in order [default: every image feature of the chunks].
    #[arg(long, value_delimiter = ',', requires = "encoder")]
    pub cameras: Option<Vec<String>>,
    /// `HEIGHT,WIDTH` of the crop the encoder reads: random in training, centred when sampling
    /// [default: 7/8 of each side, 84 of Push-T's 96].
    #[arg(long, value_delimiter = ',', requires = "encoder")]
    pub crop: Option<Vec<usize>>,
    /// An online augmentation of the training frames, drawn per (seed, step, row, camera, frame);
    /// repeat for several: `erase:p=0.5,scale=0.02-0.33,ratio=0.3-3.3,value=0` (random erasing,
    /// torchvision's parameters) or `jitter:brightness=0.2,contrast=0.2,saturation=0.2`.
    #[arg(long, requires = "encoder")]
    #[serde(default)]
    pub augment: Vec<String>,
    /// Condition on each episode's instruction (its task in meta/tasks), embedded once per
    /// distinct instruction: `minilm` (all-MiniLM-L6-v2, 384-d), `wordllama` (256-d), both frozen
    /// and installed by `make text-encoders`, or `table` (a learned row per task of the dataset,
    /// which knows no other instruction).
    #[arg(long)]
    pub text_encoder: Option<String>,
    /// How the observation and the instruction reach the U-Net: `concat` (side by side in the
    /// global condition, the default without an instruction), `pooled` (each projected to a
    /// token, fused by self-attention and averaged; the default with one) or `cross` (pooled, and
    /// every residual block of the U-Net attends to the fused tokens).
    #[arg(long, value_enum)]
    pub fusion: Option<FusionArg>,
    /// The fusion's token width d [default: 256].
    #[arg(long)]
    pub fusion_width: Option<usize>,
    /// The fusion's attention heads, dividing its width [default: 4].
    #[arg(long)]
    pub fusion_heads: Option<usize>,
    /// The fusion's self-attention layers [default: 1].
    #[arg(long)]
    pub fusion_layers: Option<usize>,
    /// The run's default inference (`[sampling]` of the file: `steps`, `ddpm`, `action_horizon`).
    #[arg(skip)]
    #[serde(default)]
    pub sampling: SamplingDefaults,
}

/// `--fusion` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FusionArg {
    /// Side by side in the global condition (diffusion_policy's `obs_as_global_cond`).
    Concat,
    /// Tokens fused by self-attention, averaged into the global condition.
    Pooled,
    /// Pooled, and the U-Net's residual blocks attend to the fused tokens.
    Cross,
}

/// `--encoder` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderArg {
    /// Three 3x3 conv + GroupNorm + Mish layers (strides 2, 2, 1).
    Small,
    /// ResNet-18 with GroupNorm(C/16), no pretraining.
    Resnet18,
}

impl From<EncoderArg> for EncoderKind {
    fn from(arg: EncoderArg) -> EncoderKind {
        match arg {
            EncoderArg::Small => EncoderKind::Small,
            EncoderArg::Resnet18 => EncoderKind::Resnet18,
        }
    }
}

/// The run's length when nothing gives one.
const DEFAULT_STEPS: usize = 3000;
/// The seed when nothing gives one.
const DEFAULT_SEED: u64 = 42;
/// The share of episodes held out for validation when nothing gives it.
const DEFAULT_VAL_RATIO: f64 = 0.02;
/// CIDM's clipping radius when nothing gives it, in normalized action units.
const DEFAULT_CIDM_RADIUS: f64 = 0.5;

impl TrainKnobs {
    /// The train config at `path`.
    fn read(path: &Path) -> anyhow::Result<TrainKnobs> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the train config {}", path.display()))?;
        let file: TrainKnobs = toml::from_str(&text)
            .with_context(|| format!("{}: not a train config", path.display()))?;
        if file.steps.is_some() && file.minutes.is_some() {
            anyhow::bail!("{}: give `steps` or `minutes`, not both", path.display());
        }
        Ok(file)
    }

    /// These settings (the command line's) over `file`'s: each one given here wins. The run's
    /// length is one setting, whichever kind each side gives (`steps` or `minutes`), and a list
    /// of augmentations given here replaces the file's whole; `[sampling]` is the file's.
    fn over(self, file: TrainKnobs) -> TrainKnobs {
        let (steps, minutes) = if self.steps.is_some() || self.minutes.is_some() {
            (self.steps, self.minutes)
        } else {
            (file.steps, file.minutes)
        };
        macro_rules! either {
            ($($field:ident),*) => {
                TrainKnobs {
                    $($field: self.$field.or(file.$field),)*
                    steps,
                    minutes,
                    augment: if self.augment.is_empty() { file.augment } else { self.augment },
                    sampling: file.sampling,
                }
            };
        }
        either!(
            preset,
            down_dims,
            step_embed_dim,
            kernel_size,
            objective,
            batch_size,
            seed,
            lr,
            warmup,
            val_ratio,
            cidm_radius,
            encoder,
            cameras,
            crop,
            text_encoder,
            fusion,
            fusion_width,
            fusion_heads,
            fusion_layers
        )
    }

    /// The run's options, driven by `control`: each knob given, else its default; the
    /// instruction encoder opened.
    fn resolve(self, control: &RunControl) -> anyhow::Result<TrainOptions> {
        let cidm_radius = self.cidm_radius.unwrap_or(DEFAULT_CIDM_RADIUS);
        anyhow::ensure!(
            cidm_radius > 0.0,
            "--cidm-radius must be positive (it is in normalized action units)"
        );
        let objective = match self.objective.unwrap_or(ObjectiveArg::Ddpm) {
            ObjectiveArg::Ddpm => Objective::Ddpm,
            ObjectiveArg::Cidm => Objective::Cidm {
                radius: cidm_radius,
            },
        };
        // A `--minutes` run's steps are planned by the trainer.
        let (steps, minutes) = match (self.steps, self.minutes) {
            (Some(steps), _) => (steps, None),
            (None, Some(minutes)) => (usize::MAX, Some(minutes)),
            (None, None) => (DEFAULT_STEPS, None),
        };
        let crop = match self.crop.as_deref() {
            None => None,
            Some(&[height, width]) => Some([height, width]),
            Some(other) => anyhow::bail!("--crop takes HEIGHT,WIDTH, not {} values", other.len()),
        };
        let vision = self.encoder.map(|encoder| VisionSettings {
            encoder: encoder.into(),
            cameras: self.cameras.unwrap_or_default(),
            crop,
            augment: self.augment,
        });
        let (text, embedder) = match &self.text_encoder {
            Some(name) => {
                let (settings, embedder) = super::embed::open_encoder(name)?;
                (Some(settings), embedder)
            }
            None => (None, None),
        };
        let shape = (self.fusion_width, self.fusion_heads, self.fusion_layers);
        let mode = match self.fusion {
            Some(FusionArg::Pooled) => Some(FusionMode::Pooled),
            Some(FusionArg::Cross) => Some(FusionMode::Cross),
            Some(FusionArg::Concat) => None,
            None => text.is_some().then_some(FusionMode::Pooled),
        };
        anyhow::ensure!(
            mode.is_some() || shape == (None, None, None),
            "--fusion-width, --fusion-heads and --fusion-layers shape the `pooled` or `cross` fusion; this run's is `concat`"
        );
        let fusion = mode.map(|mode| {
            let default = FusionSettings::default();
            FusionSettings {
                mode,
                width: shape.0.unwrap_or(default.width),
                heads: shape.1.unwrap_or(default.heads),
                layers: shape.2.unwrap_or(default.layers),
            }
        });
        // The preset's recipe fills the learning rate, warmup and batch nothing gives.
        let preset = self.preset.map_or(Preset::Small, Preset::from);
        let recipe = Recipe::of(preset);
        let warmup = self.warmup.unwrap_or(recipe.warmup);
        let settings = TrainSettings {
            preset,
            shape: ShapeOverrides {
                down_dims: self.down_dims,
                step_embed_dim: self.step_embed_dim,
                kernel_size: self.kernel_size,
            },
            steps,
            batch_size: self.batch_size.unwrap_or(recipe.batch_size),
            seed: self.seed.unwrap_or(DEFAULT_SEED),
            optimizer: AdamWConfig {
                lr: self.lr.unwrap_or(recipe.lr),
                ..AdamWConfig::default()
            },
            warmup: if minutes.is_some() {
                warmup
            } else {
                warmup.min(steps / 2)
            },
            val_ratio: self.val_ratio.unwrap_or(DEFAULT_VAL_RATIO),
            vision,
            text,
            fusion,
        };
        Ok(TrainOptions {
            settings,
            objective,
            log_every: control.log_every,
            checkpoint_every: control.checkpoint_every,
            resume: control.resume,
            stop_at: control.stop_at,
            minutes,
            sampling: self.sampling,
            embedder,
        })
    }
}

/// Runs `dpdata train`.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    if args.out.exists() && !args.out.join("run.json").is_file() {
        anyhow::bail!(
            "{} exists and is not a run folder (no run.json){}; choose another --out",
            args.out.display(),
            if args.control.resume {
                ", so there is nothing to resume"
            } else {
                ""
            }
        );
    }
    let file = match &args.config {
        Some(path) => TrainKnobs::read(path)?,
        None => TrainKnobs::default(),
    };
    let options = args.knobs.over(file).resolve(&args.control)?;
    let summary = dpdata_train::train(&args.dataset, &args.out, &options)?;
    let last = summary.run.history.last();
    if json {
        let json = serde_json::json!({
            "ok": true,
            "run": args.out.display().to_string(),
            "params": summary.params,
            "steps": summary.steps,
            "total_steps": summary.run.step,
            "seconds": summary.seconds,
            "loss": last.map(|p| p.loss),
            "val_loss": last.and_then(|p| p.val_loss),
            "budget": summary.run.budget,
            "history": summary.run.history,
        });
        println!("{json}");
    } else {
        let val = last
            .and_then(|p| p.val_loss)
            .map_or(String::new(), |v| format!(", val loss {v:.5}"));
        println!(
            "trained {}: {} parameters, {} steps in {:.1} s ({:.1} ms/step), step {} of {}, loss {:.5}{val}",
            args.out.display(),
            summary.params,
            summary.steps,
            summary.seconds,
            1000.0 * summary.seconds / summary.steps.max(1) as f64,
            summary.run.step,
            summary.run.settings.steps,
            last.map_or(f64::NAN, |p| p.loss),
        );
        if let Some(budget) = &summary.run.budget {
            let (stopped, rerun) = match budget.stopped_at {
                Some(step) => (
                    format!(", stopped at step {step} when the time ran out"),
                    format!("--steps {} --stop-at {step}", budget.planned_steps),
                ),
                None => (String::new(), format!("--steps {}", budget.planned_steps)),
            };
            println!(
                "budget {} min: {:.1} ms/step over steps {}-{}, planned {} steps{stopped}; `{rerun}` reproduces the weights",
                budget.minutes,
                1000.0 * budget.seconds_per_step,
                budget.timed_from,
                budget.calibration_steps,
                budget.planned_steps,
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> TrainKnobs {
        toml::from_str(text).expect("a train config")
    }

    /// The run control of `dpdata train` without its flags.
    fn control() -> RunControl {
        RunControl {
            log_every: 100,
            checkpoint_every: 1000,
            resume: false,
            stop_at: None,
        }
    }

    #[test]
    fn a_flag_wins_over_the_file_and_a_length_is_one_setting() {
        let from_file = || {
            file("lr = 0.001\nbatch_size = 64\nminutes = 2.0\naugment = [\"jitter:brightness=0.1\"]\n[sampling]\nsteps = 8\n")
        };
        let flags = TrainKnobs {
            lr: Some(0.01),
            steps: Some(100),
            ..TrainKnobs::default()
        };
        let merged = flags.over(from_file());
        assert_eq!((merged.lr, merged.batch_size), (Some(0.01), Some(64)));
        // `--steps` replaces the file's `minutes`: the run has one length.
        assert_eq!((merged.steps, merged.minutes), (Some(100), None));
        assert_eq!(merged.augment, ["jitter:brightness=0.1"]);
        assert_eq!(merged.sampling.steps, Some(8));
        // Nothing on the command line: the file's, then the named defaults.
        let resolved = TrainKnobs::default()
            .over(file("seed = 7\n"))
            .resolve(&control())
            .expect("resolve");
        let settings = &resolved.settings;
        assert_eq!((settings.seed, settings.steps), (7, DEFAULT_STEPS));
        // The `small` preset's recipe: Push-T's on two cores.
        let recipe = Recipe::of(Preset::Small);
        assert_eq!(settings.batch_size, recipe.batch_size);
        assert_eq!(
            (settings.warmup, settings.optimizer.lr),
            (recipe.warmup, 1e-3)
        );
        assert_eq!(settings.val_ratio, DEFAULT_VAL_RATIO);
        // `paper` trains with the paper's rate unless told otherwise.
        let paper = file("preset = \"paper\"\n")
            .resolve(&control())
            .expect("resolve");
        assert_eq!(paper.settings.optimizer.lr, 1e-4);
        assert!(resolved.minutes.is_none() && settings.vision.is_none());
    }

    #[test]
    fn a_crop_of_other_than_two_sides_is_refused() {
        let knobs = file("encoder = \"small\"\ncrop = [84, 84, 3]\n");
        let Err(error) = knobs.resolve(&control()) else {
            panic!("a crop of three sides resolved");
        };
        assert!(error.to_string().contains("HEIGHT,WIDTH"), "{error}");
    }
}
