//! `dpdata augment`.

use std::path::PathBuf;
use std::time::Instant;

use dpdata_augment::balance::BalanceReport;
use dpdata_augment::{AugmentReport, ValidatorKind};

use dpdata_datasets::requests::augment_request;

/// Arguments of `dpdata augment`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dpdata dataset to augment (never modified).
    pub dataset: PathBuf,
    /// The dataset folder to create: the original episodes plus the new ones.
    #[arg(long)]
    pub out: PathBuf,
    /// The augment config (`[[steps]]`; see presets/*-mirror.toml, presets/*-erase.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Replay every new episode in this simulator and keep those that reach their expected outcome.
    #[arg(long, value_enum)]
    pub validate: Option<ValidateArg>,
    /// With --validate: keep episodes that fail, flagged `validated = false`, instead of dropping them.
    #[arg(long)]
    pub keep_invalid: bool,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
}

/// `--validate` values.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ValidateArg {
    /// The sample task's own simulator.
    SampleTask,
    /// gym-pusht (pip `gym-pusht==0.1.8`).
    Pusht,
}

impl From<ValidateArg> for ValidatorKind {
    fn from(arg: ValidateArg) -> Self {
        match arg {
            ValidateArg::SampleTask => ValidatorKind::SampleTask,
            ValidateArg::Pusht => ValidatorKind::Pusht,
        }
    }
}

/// Runs an augment and prints its report.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    let started = Instant::now();
    let mut request = augment_request(&args.dataset, &args.out, &args.config, args.overwrite)?;
    request.validate = args.validate.map(ValidatorKind::from);
    request.keep_invalid = args.keep_invalid;
    let report = dpdata_augment::augment(&request)?;
    let seconds = started.elapsed().as_secs_f64();
    if json {
        return super::print_json_report(&report, &args.out, seconds);
    }
    print_report(&report);
    println!(
        "wrote {}: {} episodes, {} frames, {} chunk rows in {seconds:.2} s",
        args.out.display(),
        report.episodes,
        report.frames,
        report.chunk_rows
    );
    Ok(())
}

fn shares(shares: &[f64]) -> String {
    shares
        .iter()
        .map(|s| format!("{:.0}%", 100.0 * s))
        .collect::<Vec<_>>()
        .join("/")
}

fn print_balance(balance: &BalanceReport) {
    println!(
        "  modes ({}; {}): {} before (entropy {:.2}), target {}, {} after (entropy {:.2}), {} of the rows drawn (entropy {:.2})",
        balance.model,
        balance.names.join("/"),
        shares(&balance.before),
        balance.entropy_before,
        shares(&balance.target),
        shares(&balance.after),
        balance.entropy_after,
        shares(&balance.sampled),
        balance.entropy_sampled
    );
    for g in &balance.generators {
        let mut line = format!(
            "  {}: {} tried, {} kept, {} failed validation, {} in another mode, {} not needed",
            g.generator.name(),
            g.tried,
            g.kept,
            g.failed,
            g.mislabelled,
            g.unused
        );
        if let Some(note) = &g.note {
            line.push_str(&format!(" ({note})"));
        }
        println!("{line}");
    }
}

fn print_report(report: &AugmentReport) {
    for step in &report.steps {
        let mut line = format!(
            "step {} ({}): {} of {} episodes -> {} new",
            step.step, step.kind, step.selected, step.episodes_in, step.produced
        );
        if let Some(validator) = report.validator {
            line.push_str(&format!(
                ", {} validated in {validator}, {} failed ({} dropped)",
                step.validated, step.failed, step.dropped
            ));
        }
        if let Some(error) = step.involution_error {
            line.push_str(&format!("; involution error {error:.1e}"));
        }
        if let Some(residual) = step.rigid_fit_residual {
            line.push_str(&format!("; rigid-body fit residual {residual:.3}"));
        }
        if let Some(erase) = &step.erase {
            line.push_str(&format!(
                "; {} of {} images erased, mean area {:.1}%",
                erase.erased,
                erase.images,
                100.0 * erase.mean_area
            ));
        }
        println!("{line}");
        if let Some(balance) = &step.balance {
            print_balance(balance);
        }
    }
    if let Some(modes) = &report.modes {
        println!(
            "modes of {}: {} before (entropy {:.2}), {} after (entropy {:.2})",
            modes.path,
            shares(&modes.before),
            modes.entropy_before,
            shares(&modes.after),
            modes.entropy_after
        );
    }
}
