//! The training loop: seeded batches from the chunk rows, the objective's loss through the U-Net,
//! AdamW with warmup + cosine, EMA, validation loss on held-out episodes, periodic checkpoints and
//! resume. The same dataset, settings and seed give the same weights.

use std::io::IsTerminal;
use std::path::Path;
use std::time::Instant;

use dpdata_schemas::rng::Rng;

use crate::data::{batch_rows, ChunkData, Split};
use crate::error::{Error, Result};
use crate::net::{NetInput, Network, Tape};
use crate::objective::Objective;
use crate::optim::{lr_factor, AdamW};
use crate::run::{self, LossPoint, RunFile, TrainSettings, RUN_FORMAT};
use crate::schedule::NoiseSchedule;
use crate::weights::Weights;

/// Diffusion training steps of the cosine schedule.
pub const DIFFUSION_STEPS: usize = 100;
/// Validation rows evaluated at most per measurement.
const MAX_VAL_ROWS: usize = 1024;

/// How to train.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// Model size, steps, batch, seed, optimizer, warmup, validation share.
    pub settings: TrainSettings,
    /// The objective.
    pub objective: Objective,
    /// Steps between validation measurements and log lines.
    pub log_every: usize,
    /// Steps between checkpoints (the last step is always saved).
    pub checkpoint_every: usize,
    /// Continue the run in the output folder instead of starting over.
    pub resume: bool,
    /// Stop (with a checkpoint) after this step, as an interruption would; `resume` continues.
    pub stop_at: Option<usize>,
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// The run file as saved.
    pub run: RunFile,
    /// Parameters of the network.
    pub params: usize,
    /// Seconds spent in this invocation.
    pub seconds: f64,
    /// Steps taken in this invocation.
    pub steps: usize,
}

/// A noise stream for step `step` that does not depend on earlier steps (so resuming continues the
/// same sequence).
fn step_rng(seed: u64, step: usize, stream: u64) -> Rng {
    Rng::new(
        seed.wrapping_mul(0x2545_F491_4F6C_DD1D)
            ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ stream,
    )
}

fn gather(data: &ChunkData, rows: &[usize]) -> (Vec<f32>, Vec<f32>) {
    let mut obs = Vec::with_capacity(rows.len() * data.obs_width());
    let mut action = Vec::new();
    for row in rows {
        obs.extend_from_slice(data.obs_row(*row));
        action.extend_from_slice(data.action_row(*row));
    }
    (obs, action)
}

struct Context<'a> {
    data: &'a ChunkData,
    objective: Objective,
    schedule: NoiseSchedule,
    network: Network,
    run: RunFile,
}

/// One forward pass's loss, its gradient with respect to the prediction, and the tape.
struct Forward {
    loss: f64,
    dprediction: Vec<f32>,
    tape: Tape,
}

impl Context<'_> {
    fn forward(&self, params: &[f32], rows: &[usize], rng: &mut Rng) -> Result<Forward> {
        let (obs, action) = gather(self.data, rows);
        let shape = (rows.len(), self.data.horizon(), self.data.action_dim());
        let batch = self
            .objective
            .batch(&self.schedule, (&obs, &action), shape, rng)?;
        let input = NetInput {
            sample: &batch.sample,
            timesteps: &batch.timesteps,
            global_cond: &batch.cond,
            horizon: self.data.horizon(),
        };
        let (prediction, tape) = self.network.forward(params, &input)?;
        let (loss, dprediction) = self.objective.loss_grad(&prediction, &batch)?;
        Ok(Forward {
            loss,
            dprediction,
            tape,
        })
    }

    /// Mean loss over (at most [`MAX_VAL_ROWS`]) validation rows with fixed noise.
    fn validation(&self, params: &[f32], rows: &[usize]) -> Result<Option<f64>> {
        if rows.is_empty() {
            return Ok(None);
        }
        let stride = rows.len().div_ceil(MAX_VAL_ROWS);
        let picked: Vec<usize> = rows.iter().step_by(stride).copied().collect();
        let mut rng = step_rng(self.run.settings.seed, 0, 0x0056_414c_4944);
        let (mut total, mut count) = (0.0, 0);
        for batch in picked.chunks(self.run.settings.batch_size.max(1)) {
            let loss = self.forward(params, batch, &mut rng)?.loss;
            total += loss * batch.len() as f64;
            count += batch.len();
        }
        Ok(Some(total / count as f64))
    }
}

/// The first setting a resume asks to change that the run's weights, split or schedule depend on,
/// named by its flag (only `--steps` may change, to train longer).
fn resume_conflict(run: &TrainSettings, asked: &TrainSettings) -> Option<String> {
    let differs = |flag: &str, was: String, now: String| {
        (was != now).then(|| format!("{flag} {now} differs from the run's {was}"))
    };
    differs("--seed", run.seed.to_string(), asked.seed.to_string())
        .or_else(|| {
            differs(
                "--batch-size",
                run.batch_size.to_string(),
                asked.batch_size.to_string(),
            )
        })
        .or_else(|| {
            differs(
                "--val-ratio",
                run.val_ratio.to_string(),
                asked.val_ratio.to_string(),
            )
        })
        .or_else(|| {
            differs(
                "--lr",
                run.optimizer.lr.to_string(),
                asked.optimizer.lr.to_string(),
            )
        })
        .or_else(|| differs("--warmup", run.warmup.to_string(), asked.warmup.to_string()))
        .or_else(|| {
            differs(
                "the optimizer",
                format!("{:?}", run.optimizer),
                format!("{:?}", asked.optimizer),
            )
        })
}

/// Trains on `dataset` into the run folder `out`.
pub fn train(dataset: &Path, out: &Path, options: &TrainOptions) -> Result<TrainSummary> {
    crate::net::on_worker(|| train_on_worker(dataset, out, options))
}

fn train_on_worker(dataset: &Path, out: &Path, options: &TrainOptions) -> Result<TrainSummary> {
    let data = ChunkData::open(dataset)?;
    let settings = &options.settings;
    for (name, value) in [
        ("--steps", settings.steps),
        ("--batch-size", settings.batch_size),
    ] {
        if value == 0 {
            return Err(Error::Setting {
                name,
                value: value.to_string(),
                reason: "must be at least 1".into(),
            });
        }
    }
    let model = settings.preset.config(data.action_dim(), data.obs_width());
    model.validate(data.horizon())?;
    let split = Split::new(&data, settings.val_ratio, settings.seed);
    if split.train.is_empty() {
        return Err(Error::Dataset {
            path: dataset.to_path_buf(),
            reason: format!(
                "no training rows left after holding out {} validation episodes",
                split.val_episodes.len()
            ),
        });
    }
    if !data.weight.is_empty() && split.train.iter().all(|r| data.weight[*r] == 0.0) {
        return Err(Error::Dataset {
            path: dataset.to_path_buf(),
            reason: "every training row has weight 0 in the chunk table's `weight` column".into(),
        });
    }
    let (run, mut optimizer) = if options.resume && out.join("run.json").is_file() {
        let run = RunFile::read(out)?;
        if run.model != model || run.objective != options.objective || run.spec != data.file.spec {
            return Err(Error::Resume {
                run: out.to_path_buf(),
                reason: "--resume needs the same dataset chunks, preset and objective as the run"
                    .into(),
            });
        }
        if let Some(conflict) = resume_conflict(&run.settings, settings) {
            return Err(Error::Resume {
                run: out.to_path_buf(),
                reason: format!("--resume continues the run with its own settings, but {conflict}"),
            });
        }
        let optimizer = run::load_optimizer(out, &run)?;
        (run, optimizer)
    } else {
        let network = Network::new(&model)?;
        let weights = Weights::init(network.layout().specs(), settings.seed)?;
        let params = weights.flatten(network.layout())?;
        let run = RunFile {
            format: RUN_FORMAT.into(),
            model: model.clone(),
            objective: options.objective,
            diffusion_steps: DIFFUSION_STEPS,
            spec: data.file.spec.clone(),
            normalizers: data.file.normalizers.clone(),
            dataset: dataset.display().to_string(),
            settings: settings.clone(),
            step: 0,
            val_episodes: split.val_episodes.clone(),
            history: Vec::new(),
        };
        (run, AdamW::new(settings.optimizer, params))
    };
    let mut context = Context {
        data: &data,
        objective: options.objective,
        schedule: NoiseSchedule::squaredcos_cap_v2(DIFFUSION_STEPS),
        network: Network::new(&model)?,
        run,
    };
    // Settings a resume may change: the total steps (to train longer).
    context.run.settings.steps = settings.steps;
    let start = context.run.step;
    let end = options
        .stop_at
        .map_or(settings.steps, |s| s.min(settings.steps));
    if start >= end {
        return Err(Error::Resume {
            run: out.to_path_buf(),
            reason: format!(
                "the run is already at step {start}; pass a larger --steps (or --stop-at) to continue"
            ),
        });
    }
    let params = model.param_count();
    let progress = Progress::new(start, settings.steps);
    let started = Instant::now();
    let (mut window_loss, mut window_steps) = (0.0, 0usize);
    let weights = (!data.weight.is_empty()).then_some(data.weight.as_slice());
    for step in start..end {
        let rows = batch_rows(
            &split.train,
            weights,
            settings.batch_size,
            settings.seed,
            step,
        );
        let pass = context.forward(
            &optimizer.params,
            &rows,
            &mut step_rng(settings.seed, step, 1),
        )?;
        let value = pass.loss;
        if !value.is_finite() {
            return Err(Error::Diverged { step, loss: value });
        }
        let grads = context
            .network
            .backward(&optimizer.params, &pass.tape, &pass.dprediction)?;
        drop(pass);
        let lr = settings.optimizer.lr * lr_factor(step, settings.warmup, settings.steps);
        optimizer.step(&grads, lr)?;
        window_loss += value;
        window_steps += 1;
        let done = step + 1;
        progress.tick(done, value);
        let last = done == end;
        if done % options.log_every.max(1) == 0 || last {
            let val_loss = context.validation(&optimizer.params, &split.val)?;
            context.run.history.push(LossPoint {
                step: done,
                loss: window_loss / window_steps as f64,
                val_loss,
                lr,
            });
            progress.log(context.run.history.last());
            (window_loss, window_steps) = (0.0, 0);
        }
        if done % options.checkpoint_every.max(1) == 0 || last {
            context.run.step = done;
            run::save(out, &context.run, &optimizer)?;
        }
    }
    progress.finish();
    Ok(TrainSummary {
        run: context.run,
        params,
        seconds: started.elapsed().as_secs_f64(),
        steps: end.saturating_sub(start),
    })
}

/// A progress bar on a terminal, plain log lines otherwise (both on stderr).
struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    fn new(start: usize, total: usize) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_position(start as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} eta {eta} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        });
        Progress { bar }
    }

    fn tick(&self, step: usize, loss: f64) {
        if let Some(bar) = &self.bar {
            bar.set_position(step as u64);
            bar.set_message(format!("loss {loss:.4}"));
        }
    }

    fn log(&self, point: Option<&LossPoint>) {
        let Some(p) = point else { return };
        let val = p
            .val_loss
            .map_or(String::new(), |v| format!(" val_loss {v:.5}"));
        let line = format!("step {} loss {:.5}{val} lr {:.2e}", p.step, p.loss, p.lr);
        match &self.bar {
            Some(bar) => bar.println(line),
            None => eprintln!("{line}"),
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
