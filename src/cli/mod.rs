//! Command-line definitions (clap) and dispatch to one module per subcommand.

mod augment;
mod cat;
mod check;
mod config;
mod embed;
mod episodes;
mod eval;
mod inference;
mod ingest;
mod inspect;
mod modes;
mod sample;
mod sample_data;
mod serve;
mod train;
mod viz;

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use dpdata_tasks::sample_task::DEFAULT_LEFT_SHARE;

/// Robot teleoperation logs to diffusion-policy training data.
#[derive(Debug, Parser)]
#[command(name = "dpdata", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Read files a dataset's symlinks point to outside the dataset (by default such a link is
    /// refused; links within a Hugging Face Hub cache's repository folder are always read).
    #[arg(long, global = true)]
    follow_symlinks: bool,
    /// Print one JSON object instead of text: the command's report, or `{"ok": false, "error"}`
    /// when it fails (serve, cat, config show and sample-data print what they always do).
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Ingest MCAP logs, ROS bags, LeRobot datasets or diffusion_policy zarr buffers into a dpdata dataset.
    Ingest(ingest::Args),
    /// Merge dpdata datasets: the shards of a sharded ingest into the whole, or ingested datasets in order.
    Merge(ingest::MergeArgs),
    /// Rebuild a dataset from a pipeline file: only new or changed inputs are ingested, `ROOT/current`
    /// moves to a build once it reads back (exit 75 while another rebuild holds the root).
    Rebuild {
        /// The pipeline file (inputs and globs, ingest config, augment config, output root, keep).
        pipeline: PathBuf,
        /// List the added, changed and removed inputs and what would be ingested; change nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// Augment a dpdata dataset: mirrored and randomly erased episodes, optionally validated in a simulator.
    Augment(augment::Args),
    /// Label every episode's behaviour mode (k-means over its path, or a rule): dpdata/modes.parquet.
    Modes(modes::Args),
    /// The episode table (length, task, source, lineage, mode, ranges), filtered by a SQL predicate.
    Episodes(episodes::EpisodesArgs),
    /// Write the episodes matching a SQL predicate as a new dataset (chunks and stats recomputed).
    Select(episodes::SelectArgs),
    /// Describe a dataset (episodes, features, chunks, stats) or an input (what ingest would see).
    Inspect {
        /// A dpdata or LeRobot dataset, a zarr buffer or an MCAP file.
        path: PathBuf,
    },
    /// Check a LeRobot dataset (v2.0, v2.1, v3.0): every problem found, each with its file, episode
    /// and frame; exit 1 when any is an error. With --repair, write its largest consistent subset.
    Check {
        /// The dataset root.
        path: PathBuf,
        /// Also decode every frame of every video (once, files in parallel) and find each
        /// episode frame's time within the dataset's tolerance.
        #[arg(long)]
        deep: bool,
        /// Write every episode whose data and files are whole to --out, re-indexed, with stats and
        /// chunks recomputed (the source is only read); the report says which were kept, cut or
        /// dropped and why.
        #[arg(long, requires = "out")]
        repair: bool,
        /// The repaired dataset to create.
        #[arg(long, requires = "repair")]
        out: Option<PathBuf>,
        /// Replace an existing dataset at --out.
        #[arg(long, requires = "repair")]
        overwrite: bool,
        /// Keep the verified prefix of an episode cut short (the frames before the first one an
        /// error is about, when every error about it names a frame) instead of dropping it.
        #[arg(long, requires = "repair")]
        keep_prefix: bool,
    },
    /// Print the messages of an MCAP file decoded to JSON lines (`topic`, `log_time`, `type`, `message`).
    Cat {
        /// The MCAP file.
        path: PathBuf,
        /// Only these topics (repeat the flag for several).
        #[arg(long = "topic")]
        topics: Vec<String>,
        /// Stop after this many messages.
        #[arg(long)]
        limit: Option<usize>,
    },
    /// Train a Diffusion Policy (or CIDM) U-Net on a dataset's chunks.
    Train(Box<train::Args>),
    /// Sample action chunks from a trained run at one observation, with their spread and modes.
    Sample(sample::Args),
    /// Serve a trained run as a JSON-lines policy on stdin/stdout.
    Serve(serve::Args),
    /// Roll a trained run out in the sample task's simulator or in gym-pusht (receding horizon).
    Eval(eval::Args),
    /// Rerun recordings: demonstrations, coverage, sampled modes (save .rrd, or stream to a viewer).
    Viz {
        #[command(subcommand)]
        view: viz::Command,
    },
    /// Embed instructions with a frozen text encoder and print their cosines (or, with --json, the
    /// vectors).
    Embed(embed::Args),
    /// Show or check a dpdata.toml.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
    /// Write the bimodal sample task (a point agent goes around an obstacle): teleop logs, one ROS 2
    /// MCAP file per demonstration, or a LeRobot v3.0 dataset.
    SampleData {
        /// The folder to create.
        #[arg(long)]
        out: PathBuf,
        /// What to write.
        #[arg(long, value_enum, default_value = "mcap")]
        format: sample_data::Format,
        /// Number of demonstrations.
        #[arg(long, default_value_t = 40)]
        episodes: usize,
        /// The share going left, spread evenly (0.75: every fourth goes right).
        #[arg(long, default_value_t = DEFAULT_LEFT_SHARE)]
        left_share: f64,
        /// Seed of the scripted teleoperator's jitter (and of the vision variant's scenes).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The scenes: `plain` (one fixed scene) or `vision` (the obstacle and the goal moved per
        /// episode, seen only by the camera).
        #[arg(long, value_enum, default_value = "plain")]
        variant: sample_data::SceneVariant,
        /// Replace an existing dataset at --out.
        #[arg(long)]
        overwrite: bool,
    },
}

#[derive(Debug, Subcommand)]
enum ConfigAction {
    /// Print the config with every default filled in (the defaults alone without a file). An
    /// augment file (one with `[[steps]]`) is shown as an augment config.
    Show {
        /// The config file.
        file: Option<PathBuf>,
        /// Without a file: show the augment defaults (a mirror and an erase step) instead.
        #[arg(long)]
        augment: bool,
        /// Without a file: show `dpdata train`'s defaults of each preset (learning rate, warmup,
        /// batch) instead.
        #[arg(long, conflicts_with_all = ["file", "augment"])]
        train: bool,
    },
    /// Validate a config file; a bad key is named with the fix.
    Check {
        /// The config file.
        file: PathBuf,
        /// Also check it against this input (a dpdata.toml): its mapping planned against the
        /// input's arrays or first log, and a dataset input's episodes against the window.
        #[arg(long)]
        input: Option<PathBuf>,
    },
}

impl Cli {
    /// Whether a failure is said as one JSON object: under `--json`, except for `check`, whose
    /// report (printed whether or not it fails) is that object.
    pub fn json_errors(&self) -> bool {
        self.json && !matches!(self.command, Command::Check { .. })
    }
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    dpdata_schemas::confine::set_follow_symlinks(cli.follow_symlinks);
    let json = cli.json;
    match cli.command {
        Command::Ingest(args) => ingest::run(args, json),
        Command::Merge(args) => ingest::merge(args, json),
        Command::Rebuild { pipeline, dry_run } => rebuild(&pipeline, dry_run, json),
        Command::Augment(args) => augment::run(args, json),
        Command::Modes(args) => modes::run(args, json),
        Command::Episodes(args) => episodes::episodes(args, json),
        Command::Select(args) => episodes::select(args, json),
        Command::Inspect { path } => inspect::run(&path, json),
        Command::Check {
            path,
            deep,
            repair: true,
            out: Some(out),
            overwrite,
            keep_prefix,
        } => check::repair(&path, (&out, overwrite), (deep, keep_prefix), json),
        Command::Check { path, deep, .. } => check::run(&path, deep, json),
        Command::Train(args) => train::run(*args, json),
        Command::Sample(args) => sample::run(args, json),
        Command::Serve(args) => serve::run(args),
        Command::Eval(args) => eval::run(args, json),
        Command::Viz { view } => viz::run(view, json),
        Command::Embed(args) => embed::run(args, json),
        Command::Cat {
            path,
            topics,
            limit,
        } => cat::run(&path, &topics, limit),
        Command::Config {
            action:
                ConfigAction::Show {
                    file,
                    augment,
                    train: true,
                },
        } if file.is_none() && !augment => config::show_train(),
        Command::Config {
            action: ConfigAction::Show { file, augment, .. },
        } => config::show(file.as_deref(), augment),
        Command::Config {
            action: ConfigAction::Check { file, input },
        } => config::check(&file, input.as_deref(), json),
        Command::SampleData {
            out,
            format,
            episodes,
            left_share,
            seed,
            variant,
            overwrite,
        } => sample_data::run(
            &out,
            sample_data::Demos {
                count: episodes,
                left_share,
                seed,
                variant,
            },
            format,
            overwrite,
        ),
    }
}

/// Runs `dpdata rebuild` and prints what it did.
fn rebuild(pipeline: &std::path::Path, dry_run: bool, json: bool) -> anyhow::Result<()> {
    let report = dpdata_datasets::rebuild::rebuild(pipeline, dry_run)?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let list = |what: &str, items: &[String]| {
        if !items.is_empty() {
            println!("{what} ({}): {}", items.len(), items.join(", "));
        }
    };
    list("added", &report.added);
    list("changed", &report.changed);
    list("removed", &report.removed);
    list(
        if dry_run { "would ingest" } else { "ingested" },
        &report.ingested,
    );
    for skipped in &report.skipped {
        println!("skipped {}: {}", skipped.path, skipped.error);
    }
    match report.status.as_str() {
        "built" => println!(
            "built {} ({} episodes, {} frames; {} inputs from the cache) in {:.2} s; current -> builds/{0}",
            report.build.as_deref().unwrap_or_default(),
            report.episodes,
            report.frames,
            report.cached,
            report.seconds
        ),
        "unchanged" => println!(
            "unchanged: current is {} ({} episodes)",
            report.build.as_deref().unwrap_or_default(),
            report.episodes
        ),
        _ => println!("dry run: nothing written"),
    }
    Ok(())
}

/// Prints a written dataset's report as one JSON line, with `ok`, the output folder and the seconds
/// it took (the `--json` form of `ingest` and `augment`).
fn print_json_report(
    report: &impl serde::Serialize,
    out: &std::path::Path,
    seconds: f64,
) -> anyhow::Result<()> {
    /// The report's fields, then the run's; streamed, as a report may list thousands of inputs.
    #[derive(serde::Serialize)]
    struct Printed<'a, R> {
        #[serde(flatten)]
        report: &'a R,
        ok: bool,
        out: String,
        seconds: f64,
    }
    let mut stdout = std::io::stdout().lock();
    let printed = Printed {
        report,
        ok: true,
        out: out.display().to_string(),
        seconds,
    };
    serde_json::to_writer(&mut stdout, &printed)?;
    std::io::Write::write_all(&mut stdout, b"\n")?;
    Ok(())
}
