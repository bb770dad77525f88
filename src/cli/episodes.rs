//! `dpdata episodes` (the episode table, filtered by a SQL predicate) and `dpdata select` (the
//! matching episodes written as a new dataset).

use std::path::PathBuf;

use dpdata_datasets::episode_table::{rows_json, EpisodeTable};

/// Arguments of `dpdata episodes`.
#[derive(Debug, clap::Args)]
pub struct EpisodesArgs {
    /// A dpdata or LeRobot v3.0 dataset.
    pub dataset: PathBuf,
    /// A polars SQL predicate over the columns, e.g. `mode = 1 AND length > 50`.
    #[arg(long = "where", value_name = "PREDICATE")]
    pub predicate: Option<String>,
}

/// Arguments of `dpdata select`.
#[derive(Debug, clap::Args)]
pub struct SelectArgs {
    /// The dpdata dataset to select from (never modified).
    pub dataset: PathBuf,
    /// A polars SQL predicate over the episode table's columns (`dpdata episodes` lists them).
    #[arg(long = "where", value_name = "PREDICATE")]
    pub predicate: String,
    /// The dataset folder to create.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
}

/// Prints the table (the matching rows).
pub fn episodes(args: EpisodesArgs, json: bool) -> anyhow::Result<()> {
    let table = EpisodeTable::open(&args.dataset)?;
    let frame = table.select(args.predicate.as_deref())?;
    let rows = rows_json(&frame)?;
    if json {
        let value = serde_json::json!({
            "ok": true,
            "dataset": args.dataset.display().to_string(),
            "where": args.predicate,
            "columns": table.columns(),
            "rows": rows,
        });
        println!("{value}");
        return Ok(());
    }
    let cell = |v: &serde_json::Value| match v {
        serde_json::Value::Null => "-".to_string(),
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Number(n) => match n.as_f64() {
            Some(f) if n.is_f64() => format!("{f:.4}"),
            _ => n.to_string(),
        },
        other => other.to_string(),
    };
    let columns = table.columns();
    let cells: Vec<Vec<String>> = rows
        .iter()
        .map(|r| columns.iter().map(|c| cell(&r[c])).collect())
        .collect();
    let widths: Vec<usize> = columns
        .iter()
        .enumerate()
        .map(|(i, c)| cells.iter().map(|r| r[i].len()).fold(c.len(), usize::max))
        .collect();
    let line = |values: Vec<&str>| {
        values
            .iter()
            .zip(&widths)
            .map(|(v, w)| format!("{v:<w$}"))
            .collect::<Vec<_>>()
            .join("  ")
            .trim_end()
            .to_string()
    };
    println!("{}", line(columns.iter().map(String::as_str).collect()));
    for row in &cells {
        println!("{}", line(row.iter().map(String::as_str).collect()));
    }
    println!("{} episodes", rows.len());
    Ok(())
}

/// Writes the matching episodes as a new dataset.
pub fn select(args: SelectArgs, json: bool) -> anyhow::Result<()> {
    let table = EpisodeTable::open(&args.dataset)?;
    let chosen = table.episodes(Some(&args.predicate))?;
    let why = format!("--where `{}`", args.predicate);
    let written = dpdata_augment::subset::write_subset(
        &args.dataset,
        &chosen,
        &args.out,
        args.overwrite,
        &why,
    )?;
    if json {
        let value = serde_json::json!({
            "ok": true,
            "out": written.path.display().to_string(),
            "episodes": chosen,
            "frames": written.frames,
            "chunk_rows": written.chunk_rows,
        });
        println!("{value}");
        return Ok(());
    }
    println!(
        "wrote {}: {} episodes ({why}), {} frames, {} chunk rows",
        written.path.display(),
        written.episodes,
        written.frames,
        written.chunk_rows
    );
    Ok(())
}
