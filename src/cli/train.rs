//! `dpdata train`: a Diffusion Policy (or CIDM) U-Net on a dataset's chunks.

use std::path::PathBuf;

use dpdata_train::objective::Objective;
use dpdata_train::optim::AdamWConfig;
use dpdata_train::run::TrainSettings;
use dpdata_train::{Preset, TrainOptions};

/// `--objective` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ObjectiveArg {
    /// DDPM noise prediction (100 steps, squaredcos_cap_v2, MSE).
    Ddpm,
    /// CIDM: time-invariant clipped denoising field, central sampling, radial L1 loss.
    Cidm,
}

/// `--preset` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PresetArg {
    /// down_dims [8, 16, 32].
    Tiny,
    /// down_dims [32, 64, 128].
    Small,
    /// down_dims [256, 512, 1024] (65.8M parameters on Push-T).
    Paper,
}

/// Arguments of `dpdata train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dpdata dataset (with dpdata/chunks.json).
    pub dataset: PathBuf,
    /// The run folder to write (checkpoints replace it atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Model size.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: PresetArg,
    /// Training objective.
    #[arg(long, value_enum, default_value = "ddpm")]
    pub objective: ObjectiveArg,
    /// Total optimizer steps.
    #[arg(long, default_value_t = 3000)]
    pub steps: usize,
    /// Chunk rows per batch.
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Seed of initialisation, split, shuffling and noise.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Peak learning rate (AdamW, betas 0.95/0.999, weight decay 1e-6).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Linear warmup steps before the cosine decay.
    #[arg(long, default_value_t = 500)]
    pub warmup: usize,
    /// Fraction of episodes held out for validation.
    #[arg(long, default_value_t = 0.02)]
    pub val_ratio: f64,
    /// CIDM's clipping radius c in normalized action units (over the whole chunk).
    #[arg(long, default_value_t = 0.5)]
    pub cidm_radius: f64,
    /// Steps between log lines with the validation loss.
    #[arg(long, default_value_t = 100)]
    pub log_every: usize,
    /// Steps between checkpoints (the last step is always saved).
    #[arg(long, default_value_t = 1000)]
    pub checkpoint_every: usize,
    /// Continue the run in --out (same dataset, preset and objective) up to --steps. The learning-rate
    /// schedule spans --steps, so resuming with the --steps of the first invocation continues the same
    /// run exactly; a larger --steps stretches the rest of the schedule.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this step (a checkpoint is written), as an interruption would; --resume continues.
    #[arg(long)]
    pub stop_at: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `dpdata train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.cidm_radius > 0.0,
        "--cidm-radius must be positive (it is in normalized action units)"
    );
    if args.out.exists() && !args.out.join("run.json").is_file() {
        anyhow::bail!(
            "{} exists and is not a run folder (no run.json){}; choose another --out",
            args.out.display(),
            if args.resume {
                ", so there is nothing to resume"
            } else {
                ""
            }
        );
    }
    let objective = match args.objective {
        ObjectiveArg::Ddpm => Objective::Ddpm,
        ObjectiveArg::Cidm => Objective::Cidm {
            radius: args.cidm_radius,
        },
    };
    let preset = match args.preset {
        PresetArg::Tiny => Preset::Tiny,
        PresetArg::Small => Preset::Small,
        PresetArg::Paper => Preset::Paper,
    };
    let options = TrainOptions {
        settings: TrainSettings {
            preset,
            steps: args.steps,
            batch_size: args.batch_size,
            seed: args.seed,
            optimizer: AdamWConfig {
                lr: args.lr,
                ..AdamWConfig::default()
            },
            warmup: args.warmup.min(args.steps / 2),
            val_ratio: args.val_ratio,
        },
        objective,
        log_every: args.log_every,
        checkpoint_every: args.checkpoint_every,
        resume: args.resume,
        stop_at: args.stop_at,
    };
    let summary = dpdata_train::train(&args.dataset, &args.out, &options)?;
    let last = summary.run.history.last();
    if args.json {
        let json = serde_json::json!({
            "ok": true,
            "run": args.out.display().to_string(),
            "params": summary.params,
            "steps": summary.steps,
            "total_steps": summary.run.step,
            "seconds": summary.seconds,
            "loss": last.map(|p| p.loss),
            "val_loss": last.and_then(|p| p.val_loss),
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
            args.steps,
            last.map_or(f64::NAN, |p| p.loss),
        );
    }
    Ok(())
}
