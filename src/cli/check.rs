//! `dpdata check`: what is wrong with a LeRobot dataset (see `dpdata_ingest::check`).

use std::path::Path;

use dpdata_ingest::check::{check, Severity};

/// Checks the dataset at `path`; prints every finding (or, with `json`, the report as one object)
/// and fails when any is an error.
pub fn run(path: &Path, json: bool) -> anyhow::Result<()> {
    let report = check(path);
    let errors = report.count(Severity::Error);
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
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
    if errors > 0 {
        anyhow::bail!("{}: errors: {errors}", report.dataset);
    }
    Ok(())
}
