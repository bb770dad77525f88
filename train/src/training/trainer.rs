//! The training loop: seeded batches from the chunk rows, the objective's loss through the U-Net,
//! AdamW with warmup + cosine, EMA, validation loss on held-out episodes, periodic checkpoints and
//! resume. The same dataset, settings and seed give the same weights.

use std::io::IsTerminal;
use std::path::Path;
use std::time::Instant;

use dpdata_core::rng::Rng;

use crate::error::{Error, Result};
use crate::nn::fusion::TextRows;
use crate::nn::unet::NetInput;
use crate::nn::weights::Weights;
use crate::training::cameras::CameraLoader;
use crate::training::data::{batch_rows, ChunkData, Split};
use crate::training::instruction::{Embed, RowTasks, TextBatch};
use crate::training::model::Model;
use crate::training::objective::Objective;
use crate::training::optim::{lr_factor, AdamW};
use crate::training::run::{
    self, LossPoint, RunFile, SamplingDefaults, TimeBudget, TrainSettings, RUN_FORMAT,
};
use crate::training::schedule::NoiseSchedule;
use crate::training::shards::{self, ShardedTape};

/// Diffusion training steps of the cosine schedule.
pub const DIFFUSION_STEPS: usize = 100;
/// Validation rows evaluated at most per measurement.
const MAX_VAL_ROWS: usize = 1024;

/// How to train.
#[derive(Debug, Clone)]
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
    /// Train for this many minutes instead of `settings.steps`: the steps are planned from the
    /// first steps' pace (see [`TimeBudget`]).
    pub minutes: Option<f64>,
    /// How the run's policy is sampled by default, recorded in `run.json`.
    pub sampling: SamplingDefaults,
    /// The frozen encoder of the instructions, for a run whose `settings.text` names one (not the
    /// table): each of the dataset's tasks is embedded once.
    pub embedder: Option<std::sync::Arc<dyn Embed>>,
}

/// Steps at most before a `--minutes` run plans its total (all inside the warmup).
const CALIBRATION_STEPS: usize = 500;
/// One in this many of the calibration steps, the first ones, are left untimed: they pay for page
/// faults, the heap growing and caches filling. Timing 400 later steps instead of the first 100
/// also averages more of a shared machine's changing pace (the Push-T recipe, planned from its
/// first 100 steps at 157 ms a step, ran at 129 on average and ended 6 of its 30 minutes early).
const UNTIMED_SHARE: usize = 5;
/// Share of the budget after which the total is planned even before the calibration steps are done
/// (a network whose steps are slow for its budget).
const EARLY_PLAN: f64 = 0.1;
/// Share of the remaining budget the plan fills (validation, checkpoints and noise take the rest).
const BUDGET_FILL: f64 = 0.97;

/// A wall-clock budget while its plan is made: the steps up to `calibration` (all inside the
/// warmup, whose learning rates do not depend on the total, or just the first step, whose factor is
/// 1 whatever the total) run, those after the first fifth are timed, then the total is fixed so
/// that a rerun with `--steps` is the same run.
struct BudgetPlan {
    minutes: f64,
    /// The step after which the total is planned at the latest.
    calibration: usize,
    /// The step after which the timing starts.
    timed_from: usize,
    /// Seconds elapsed when `timed_from` steps were done.
    timed_from_s: Option<f64>,
}

impl BudgetPlan {
    fn new(minutes: f64, warmup: usize) -> BudgetPlan {
        let calibration = warmup.clamp(1, CALIBRATION_STEPS);
        let timed_from = calibration / UNTIMED_SHARE;
        BudgetPlan {
            minutes,
            calibration,
            timed_from,
            timed_from_s: (timed_from == 0).then_some(0.0),
        }
    }

    fn deadline_s(&self) -> f64 {
        self.minutes * 60.0
    }

    /// Called after each step until it returns the plan: `done` steps took `elapsed_s`.
    fn observe(&mut self, done: usize, elapsed_s: f64) -> Option<TimeBudget> {
        if done == self.timed_from {
            self.timed_from_s = Some(elapsed_s);
        }
        let early = elapsed_s >= self.deadline_s() * EARLY_PLAN;
        if done < self.calibration && !early {
            return None;
        }
        let (from, from_s) = match self.timed_from_s {
            Some(from_s) if done > self.timed_from => (self.timed_from, from_s),
            _ => (0, 0.0),
        };
        let per_step = (elapsed_s - from_s) / (done - from) as f64;
        let remaining = (self.deadline_s() - elapsed_s).max(0.0) * BUDGET_FILL;
        Some(TimeBudget {
            minutes: self.minutes,
            calibration_steps: done,
            calibration_seconds: elapsed_s,
            timed_from: from,
            seconds_per_step: per_step,
            planned_steps: done + (remaining / per_step.max(1e-9)).floor() as usize,
            stopped_at: None,
        })
    }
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
    cameras: Option<&'a CameraLoader>,
    tasks: Option<&'a RowTasks>,
    objective: Objective,
    schedule: NoiseSchedule,
    network: Model,
    run: RunFile,
}

/// One forward pass's loss, its gradient with respect to the prediction, and the tape.
struct Forward {
    loss: f64,
    dprediction: Vec<f32>,
    tape: ShardedTape,
}

impl Context<'_> {
    /// The loss of chunk rows `rows`; `draw = Some((seed, step))` takes the training draws of the
    /// camera frames, `None` their centre crops.
    fn forward(
        &self,
        params: &[f32],
        rows: &[usize],
        rng: &mut Rng,
        draw: Option<(u64, u64)>,
    ) -> Result<Forward> {
        let frames = match self.cameras {
            Some(cameras) => cameras.batch(self.data, rows, draw)?,
            None => Vec::new(),
        };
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
        let text = self.tasks.map(|t| t.batch(rows));
        let text_rows = text.as_ref().map_or(TextRows::None, TextBatch::rows);
        let (prediction, tape) =
            shards::forward(&self.network, params, &input, (&frames, text_rows))?;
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
            let loss = self.forward(params, batch, &mut rng, None)?.loss;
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
                "the model shape",
                format!("{:?}", run.shape),
                format!("{:?}", asked.shape),
            )
        })
        .or_else(|| {
            differs(
                "the image settings (--encoder, --cameras, --crop, --augment)",
                format!("{:?}", run.vision),
                format!("{:?}", asked.vision),
            )
        })
        .or_else(|| {
            differs(
                "the instruction and fusion settings (--text-encoder, --fusion, --fusion-*)",
                format!("{:?} {:?}", run.text, run.fusion),
                format!("{:?} {:?}", asked.text, asked.fusion),
            )
        })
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
    crate::nn::unet::on_worker(|| train_on_worker(dataset, out, options))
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
    let cameras = settings
        .vision
        .as_ref()
        .map(|vision| CameraLoader::open(dataset, &data, vision))
        .transpose()?;
    let tasks = settings
        .text
        .as_ref()
        .map(|text| {
            let embedder = match (&options.embedder, text.is_table()) {
                (_, true) => None,
                (Some(embedder), false) if embedder.settings() == *text => Some(embedder.as_ref()),
                _ => {
                    return Err(Error::Setting {
                        name: "--text-encoder",
                        value: text.encoder.clone(),
                        reason: "needs the encoder itself to embed the dataset's instructions"
                            .into(),
                    })
                }
            };
            RowTasks::open(dataset, &data, embedder)
        })
        .transpose()?;
    let to = data.file.spec.obs_horizon;
    let features = cameras.as_ref().map_or(0, |c| to * c.features());
    // The fusion's observation tokens: each camera's features, and the state window.
    let obs_tokens =
        cameras.as_ref().map_or(0, |c| c.inputs().len()) + usize::from(data.file.spec.obs_dim > 0);
    let model = settings.model(data.action_dim(), (data.obs_width() + features, obs_tokens));
    let camera_inputs = cameras.as_ref().map_or(Vec::new(), |c| c.inputs().to_vec());
    if let Some(minutes) = options.minutes {
        if !(minutes.is_finite() && minutes > 0.0) {
            return Err(Error::Setting {
                name: "--minutes",
                value: minutes.to_string(),
                reason: "must be a positive number of minutes".into(),
            });
        }
        if options.resume || options.stop_at.is_some() {
            return Err(Error::Setting {
                name: "--minutes",
                value: minutes.to_string(),
                reason: "plans a fresh run; resume or stop a run by its steps (--steps, --stop-at)"
                    .into(),
            });
        }
    }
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
        let run_tasks = tasks.as_ref().map_or(&[][..], |t| t.tasks.as_slice());
        if run.model != model
            || run.objective != options.objective
            || run.spec != data.file.spec
            || run.cameras != camera_inputs
            || run.tasks != run_tasks
        {
            return Err(Error::Resume {
                run: out.to_path_buf(),
                reason: "--resume needs the same dataset chunks, tasks, network (preset and shape, fusion), cameras and objective as the run"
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
            budget: None,
            sampling: options.sampling.clone(),
            cameras: camera_inputs,
            tasks: tasks.as_ref().map_or(Vec::new(), |t| t.tasks.clone()),
        };
        let layout = run.param_layout()?;
        let params = Weights::init(layout.specs(), settings.seed)?.flatten(&layout)?;
        (run, AdamW::new(settings.optimizer, params))
    };
    let mut context = Context {
        data: &data,
        cameras: cameras.as_ref(),
        tasks: tasks.as_ref(),
        objective: options.objective,
        schedule: NoiseSchedule::squaredcos_cap_v2(DIFFUSION_STEPS),
        network: Model::for_run(&run)?,
        run,
    };
    // Settings a resume may change: the total steps (to train longer).
    context.run.settings.steps = settings.steps;
    let start = context.run.step;
    let mut plan = options
        .minutes
        .map(|minutes| BudgetPlan::new(minutes, settings.warmup));
    let mut end = match &plan {
        Some(plan) => plan.calibration,
        None => options
            .stop_at
            .map_or(settings.steps, |s| s.min(settings.steps)),
    };
    if start >= end {
        return Err(Error::Resume {
            run: out.to_path_buf(),
            reason: format!(
                "the run is already at step {start}; pass a larger --steps (or --stop-at) to continue"
            ),
        });
    }
    let params = context.network.layout().total();
    let progress = Progress::new(start, settings.steps);
    let started = Instant::now();
    let (mut window_loss, mut window_steps) = (0.0, 0usize);
    let weights = (!data.weight.is_empty()).then_some(data.weight.as_slice());
    let mut step = start;
    while step < end {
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
            Some((settings.seed, step as u64)),
        )?;
        let value = pass.loss;
        if !value.is_finite() {
            return Err(Error::Diverged { step, loss: value });
        }
        let grads = shards::backward(
            &context.network,
            &optimizer.params,
            &pass.tape,
            &pass.dprediction,
        )?;
        drop(pass);
        let lr =
            settings.optimizer.lr * lr_factor(step, settings.warmup, context.run.settings.steps);
        optimizer.step(&grads, lr)?;
        window_loss += value;
        window_steps += 1;
        let done = step + 1;
        step = done;
        progress.tick(done, value);
        if let Some(plan) = &mut plan {
            let elapsed = started.elapsed().as_secs_f64();
            match &mut context.run.budget {
                None => {
                    if let Some(budget) = plan.observe(done, elapsed) {
                        end = budget.planned_steps;
                        context.run.settings.steps = end;
                        progress.set_total(end);
                        context.run.budget = Some(budget);
                    }
                }
                Some(budget) if done < end && elapsed >= plan.deadline_s() => {
                    budget.stopped_at = Some(done);
                    end = done;
                }
                _ => {}
            }
        }
        let last = done == end;
        if done.is_multiple_of(options.log_every.max(1)) || last {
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
        if done.is_multiple_of(options.checkpoint_every.max(1)) || last {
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

    fn set_total(&self, total: usize) {
        if let Some(bar) = &self.bar {
            bar.set_length(total as u64);
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::BudgetPlan;

    /// Runs steps at `paces` (`(up to this step, seconds each)`) until `plan` makes its plan.
    fn run_until_planned(
        plan: &mut BudgetPlan,
        paces: &[(usize, f64)],
    ) -> crate::training::run::TimeBudget {
        let (mut done, mut elapsed) = (0, 0.0);
        for &(to, seconds) in paces {
            while done < to {
                done += 1;
                elapsed += seconds;
                if let Some(budget) = plan.observe(done, elapsed) {
                    return budget;
                }
            }
        }
        panic!("no plan after {done} steps");
    }

    #[test]
    fn a_budget_is_planned_at_the_pace_after_the_first_steps() {
        // 100 slow first steps (0.25 s), then 0.125 s a step: timed from step 100, planned at 500.
        let mut plan = BudgetPlan::new(21.0, 500);
        let budget = run_until_planned(&mut plan, &[(100, 0.25), (1000, 0.125)]);
        assert_eq!((budget.timed_from, budget.calibration_steps), (100, 500));
        assert_eq!(budget.seconds_per_step, 0.125);
        assert_eq!(budget.calibration_seconds, 75.0);
        // 97 % of the 1,185 seconds left, at 0.125 s a step (timing all 500 would plan 8,163 in all).
        assert_eq!(budget.planned_steps, 500 + 9_195);
    }

    #[test]
    fn a_slow_network_is_planned_once_a_tenth_of_its_budget_is_gone() {
        // 2.5 s a step in a one-minute budget: planned after 3 steps (7.5 s), all of them timed.
        let mut plan = BudgetPlan::new(1.0, 500);
        let budget = run_until_planned(&mut plan, &[(500, 2.5)]);
        assert_eq!((budget.timed_from, budget.calibration_steps), (0, 3));
        assert_eq!(budget.seconds_per_step, 2.5);
        assert_eq!(budget.planned_steps, 3 + 20);
    }

    #[test]
    fn a_short_warmup_is_timed_after_its_first_fifth() {
        let mut plan = BudgetPlan::new(30.0, 20);
        let budget = run_until_planned(&mut plan, &[(4, 1.0), (20, 0.5)]);
        assert_eq!((budget.timed_from, budget.calibration_steps), (4, 20));
        assert_eq!(budget.seconds_per_step, 0.5);
    }
}
