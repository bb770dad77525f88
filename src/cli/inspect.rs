//! `dpdata inspect`: ingest's report of a dataset or an input ([`dpdata_ingest::inspect`]),
//! printed as text or JSON.

use std::path::Path;

/// Describes `path` and prints it.
pub fn run(path: &Path, json: bool) -> anyhow::Result<()> {
    let report = dpdata_ingest::inspect::inspect(path)?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{report}");
    }
    Ok(())
}
