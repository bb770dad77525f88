//! `dpdata ingest`.

use std::path::PathBuf;
use std::time::Instant;

use dpdata_ingest::{IngestRequest, SourceKind};

/// Parsed arguments.
pub struct Args {
    pub inputs: Vec<PathBuf>,
    pub out: PathBuf,
    pub config: Option<PathBuf>,
    pub kind: Option<SourceKind>,
    pub overwrite: bool,
    pub json: bool,
}

/// Runs an ingest and prints its report.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = super::config::load(args.config.as_deref())?;
    let started = Instant::now();
    let request = IngestRequest {
        inputs: args.inputs,
        kind: args.kind,
        config,
        out: args.out.clone(),
        overwrite: args.overwrite,
    };
    let report = dpdata_ingest::ingest(&request)?;
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        let mut value = serde_json::to_value(&report)?;
        value["ok"] = true.into();
        value["out"] = args.out.display().to_string().into();
        value["seconds"] = seconds.into();
        println!("{value}");
        return Ok(());
    }
    for input in &report.inputs {
        println!(
            "{} ({}): {} episodes, {} frames",
            input.path,
            input.kind.as_str(),
            input.episodes,
            input.frames
        );
        for warning in &input.warnings {
            println!("  warning: {warning}");
        }
    }
    println!(
        "wrote {}: {} episodes, {} frames, {} chunk rows in {seconds:.2} s",
        args.out.display(),
        report.episodes,
        report.frames,
        report.chunk_rows
    );
    Ok(())
}
