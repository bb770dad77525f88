//! `dpdata check`: what is wrong with a LeRobot dataset (see `dpdata_ingest::check`).

use std::path::Path;

use dpdata_ingest::check::{check, CheckReport, Severity};
use dpdata_ingest::repair::{repair as repair_dataset, Fate, RepairRequest};

/// Checks the dataset at `path`; prints every finding (or, with `json`, the report as one object)
/// and fails when any is an error.
pub fn run(path: &Path, deep: bool, json: bool) -> anyhow::Result<()> {
    let report = check(path, deep);
    let errors = report.count(Severity::Error);
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_findings(&report)?;
    }
    if errors > 0 {
        anyhow::bail!("{}: errors: {errors}", report.dataset);
    }
    Ok(())
}

/// Writes the largest consistent subset of the dataset at `path` to `out` (with `keep_prefix`, the
/// verified prefixes of episodes cut short too); prints the findings and each episode's fate (or,
/// with `json`, the repair report as one object).
pub fn repair(
    path: &Path,
    (out, overwrite): (&Path, bool),
    (deep, keep_prefix): (bool, bool),
    json: bool,
) -> anyhow::Result<()> {
    let report = repair_dataset(&RepairRequest {
        source: path.to_path_buf(),
        out: out.to_path_buf(),
        overwrite,
        deep,
        keep_prefix,
    })?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    print_findings(&report.check)?;
    for e in &report.episodes {
        match (&e.fate, e.new_index, e.frames) {
            (Fate::Kept, Some(new), _) => println!("kept episode {} as {new}", e.episode),
            (Fate::Cut, Some(new), Some(frames)) => println!(
                "cut episode {} to its first {frames} frames, as {new}: {}",
                e.episode,
                e.reasons.join("; ")
            ),
            _ => println!("dropped episode {}: {}", e.episode, e.reasons.join("; ")),
        }
    }
    println!(
        "wrote {}: {} of {} episodes, {} frames",
        report.out,
        report.kept,
        report.episodes.len(),
        report.frames
    );
    Ok(())
}

fn print_findings(report: &CheckReport) -> anyhow::Result<()> {
    let errors = report.count(Severity::Error);
    {
        for f in &report.findings {
            let severity = match f.severity {
                Severity::Error => "error",
                Severity::Warning => "warning",
            };
            let mut place = f.file.clone().unwrap_or_default();
            if let Some(e) = f.episode {
                place.push_str(&format!(" episode {e}"));
            }
            if let Some(frame) = f.frame {
                place.push_str(&format!(" frame {frame}"));
            }
            let kind = serde_json::to_value(f.kind)?;
            println!(
                "{severity} [{}] {place}: {}",
                kind.as_str().unwrap_or_default(),
                f.message
            );
        }
        println!(
            "{}: LeRobot {}, {} episodes, {} frames; errors: {errors}, warnings: {}",
            report.dataset,
            report.version.as_deref().unwrap_or("(unread)"),
            report.episodes,
            report.frames,
            report.count(Severity::Warning)
        );
    }
    Ok(())
}
