//! `dpdata ingest`.

use std::path::PathBuf;
use std::time::Instant;

use dpdata_ingest::{IngestRequest, SourceKind};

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
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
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
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = super::config::load(args.config.as_deref())?;
    let started = Instant::now();
    let request = IngestRequest {
        inputs: args.inputs,
        kind: args.kind.map(SourceKind::from),
        config,
        out: args.out.clone(),
        overwrite: args.overwrite,
        keep_going: args.keep_going,
    };
    let report = dpdata_ingest::ingest(&request)?;
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        return super::print_json_report(&report, &args.out, seconds);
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
        args.out.display(),
        report.episodes,
        report.frames,
        report.chunk_rows
    );
    if !report.skipped.is_empty() {
        println!("{} inputs skipped (--keep-going)", report.skipped.len());
    }
    Ok(())
}
