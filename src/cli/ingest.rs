//! `dpdata ingest` and `dpdata merge`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use dpdata_ingest::merge::MergeRequest;
use dpdata_ingest::shard::ShardArg;
use dpdata_ingest::{IngestReport, IngestRequest, SourceKind};

/// Arguments of `dpdata ingest`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Input files or folders, in episode order.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The dataset folder to create.
    #[arg(long)]
    pub out: PathBuf,
    /// The dpdata.toml config.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Force the input kind instead of detecting it.
    #[arg(long, value_enum)]
    pub kind: Option<KindArg>,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
    /// Build the dataset from the inputs that can be read; the report names each one left out and
    /// why. Without it, one bad input fails the ingest and nothing is written.
    #[arg(long)]
    pub keep_going: bool,
    /// Write one shard of the ingest: `I/N` (0-based), or `env` (a Slurm array's task id and count)
    /// or `env/N` (Slurm's or a Kubernetes indexed Job's index, of N). A log goes whole to the shard
    /// its path hashes to; a dataset input is split into N ranges of its episodes. `dpdata merge` of
    /// the N shards gives the dataset one ingest writes.
    #[arg(long)]
    pub shard: Option<ShardArg>,
}

/// Arguments of `dpdata merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The datasets (every shard of a sharded ingest, in any order, or ingested datasets in order).
    #[arg(required = true)]
    pub datasets: Vec<PathBuf>,
    /// The dataset folder to create.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
}

/// `--kind` values.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum KindArg {
    Lerobot,
    Zarr,
    Mcap,
    Bag,
    Rosbag2,
}

impl From<KindArg> for SourceKind {
    fn from(kind: KindArg) -> Self {
        match kind {
            KindArg::Lerobot => SourceKind::Lerobot,
            KindArg::Zarr => SourceKind::Zarr,
            KindArg::Mcap => SourceKind::Mcap,
            KindArg::Bag => SourceKind::Bag,
            KindArg::Rosbag2 => SourceKind::Rosbag2,
        }
    }
}

/// Runs an ingest and prints its report.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    let config = dpdata_datasets::requests::ingest_config(args.config.as_deref())?;
    // A log's camera frames are decoded and freed by the megabyte, never reused: return them
    // within 10 ms (a low-dim ingest keeps mimalloc's second: returning sooner cost Push-T's a fifth
    // of its quarter second).
    if config.maps_log_cameras() {
        dpdata_train::return_freed_memory_soon();
    }
    let started = Instant::now();
    let request = IngestRequest {
        inputs: args.inputs,
        kind: args.kind.map(SourceKind::from),
        config,
        out: args.out.clone(),
        overwrite: args.overwrite,
        keep_going: args.keep_going,
        shard: args.shard.map(ShardArg::resolve).transpose()?,
        selection: Default::default(),
    };
    let report = dpdata_ingest::ingest(&request)?;
    print_report(&report, &args.out, started.elapsed().as_secs_f64(), json)
}

/// Runs a merge and prints its report.
pub fn merge(args: MergeArgs, json: bool) -> anyhow::Result<()> {
    let started = Instant::now();
    let request = MergeRequest {
        parts: args.datasets,
        out: args.out.clone(),
        overwrite: args.overwrite,
    };
    let report = dpdata_ingest::merge::merge(&request)?;
    print_report(&report, &args.out, started.elapsed().as_secs_f64(), json)
}

/// Prints an ingest's report: per input, what was skipped, and the totals (or one JSON line).
fn print_report(report: &IngestReport, out: &Path, seconds: f64, json: bool) -> anyhow::Result<()> {
    if json {
        return super::print_json_report(report, out, seconds);
    }
    for input in report.inputs.iter() {
        let input = input?;
        println!(
            "{} ({}): {} episodes, {} frames",
            input.path,
            input.kind.as_str(),
            input.episodes,
            input.frames
        );
        if let Some(log) = &input.log {
            let decoded: u64 = log
                .topics
                .values()
                .filter(|t| t.mapped)
                .map(|t| t.decoded)
                .sum();
            let read: u64 = log.topics.values().map(|t| t.messages).sum();
            let worst = log
                .sync
                .staleness
                .iter()
                .max_by(|a, b| a.max_s.total_cmp(&b.max_s));
            println!(
                "  {read} messages read, {decoded} decoded into features; {} ticks, {} stale{}",
                log.sync.ticks,
                log.sync.stale_ticks,
                worst.map_or(String::new(), |w| format!(
                    "; worst staleness {:.1} ms ({} from {})",
                    w.max_s * 1e3,
                    w.feature,
                    w.topic
                ))
            );
        }
        for warning in &input.warnings {
            println!("  warning: {warning}");
        }
    }
    for skipped in &report.skipped {
        println!("skipped {}: {}", skipped.path, skipped.error);
    }
    println!(
        "wrote {}: {} episodes, {} frames, {} chunk rows in {seconds:.2} s",
        out.display(),
        report.episodes,
        report.frames,
        report.chunk_rows
    );
    if !report.skipped.is_empty() {
        println!("{} inputs skipped (--keep-going)", report.skipped.len());
    }
    if report.chunk_rows == 0 && report.episodes > 0 {
        println!(
            "warning: no chunk rows: no episode is long enough for one window of \
             chunks.pred_horizon frames (obs_horizon - 1 padded before, action_horizon - 1 after); \
             `dpdata train` needs rows"
        );
    }
    Ok(())
}
