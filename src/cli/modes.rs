//! `dpdata modes`: every episode's behaviour mode (k-means over its path, or a rule), saved in the
//! dataset as `dpdata/modes.parquet` and `dpdata/modes.json`, with the shares and `H / log K`.

use std::path::{Path, PathBuf};

use dpdata_modes::episodes::{
    ModeCount, ModeMethod, ModeModel, ModeRule, DEFAULT_RESAMPLE, MODES_PARQUET,
};
use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::path_spec::PathSpec;
use dpdata_schemas::Episode;

/// Arguments of `dpdata modes`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A dpdata or LeRobot dataset; the labels are written into its `dpdata/` folder.
    pub dataset: PathBuf,
    /// The path each episode is reduced to (default: the state dims its actions are relative to).
    #[arg(long, value_name = "FEATURE:DIMS")]
    pub dims: Option<PathSpec>,
    /// Modes k-means makes: `auto` (2..=4 by silhouette, or one) or a count.
    #[arg(long, default_value = "auto")]
    pub k: ModeCount,
    /// Label by a rule file instead of k-means (see presets/sample-modes.toml).
    #[arg(long, conflicts_with = "k")]
    pub rule: Option<PathBuf>,
    /// Points each path is resampled to.
    #[arg(long, default_value_t = DEFAULT_RESAMPLE)]
    pub resample: usize,
    /// Seed of the k-means initialization.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Every episode of the dataset at `root`, in order.
pub fn read_all(root: &Path) -> anyhow::Result<(LeRobotDataset, Vec<Episode>)> {
    let dataset = LeRobotDataset::open(root)?;
    let mut episodes = Vec::with_capacity(dataset.episodes.len());
    dataset.read_episodes(0, |e| {
        episodes.push(e);
        Ok::<(), dpdata_schemas::Error>(())
    })?;
    Ok((dataset, episodes))
}

/// Labels the episodes, writes the modes into the dataset and prints them.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    let (dataset, episodes) = read_all(&args.dataset)?;
    let chunks = match args.dataset.join("dpdata/chunks.json") {
        p if p.is_file() => Some(ChunksFile::read(&p)?),
        _ => None,
    };
    let path = match args.dims.clone() {
        Some(path) => path,
        None => PathSpec::default_for(&dataset.spec, chunks.as_ref()).ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no vector feature with two dims; give --dims FEATURE:DIMS",
                args.dataset.display()
            )
        })?,
    };
    let method = match &args.rule {
        Some(file) => ModeMethod::Rule(ModeRule::read(file)?),
        None => ModeMethod::KMeans {
            count: args.k,
            seed: args.seed,
        },
    };
    let refs: Vec<&Episode> = episodes.iter().collect();
    let modes = ModeModel::fit(&dataset.spec, &refs, &path, args.resample, method)?;
    std::fs::create_dir_all(args.dataset.join("dpdata"))?;
    modes.write(&args.dataset)?;
    let shares = modes.shares();
    if json {
        let value = serde_json::json!({
            "ok": true,
            "dataset": args.dataset.display().to_string(),
            "path": path.to_string(),
            "method": modes.model.method,
            "modes": modes.model.count(),
            "names": modes.model.names,
            "shares": shares,
            "entropy": modes.entropy(),
            "silhouette": modes.model.silhouette,
            "episodes": modes.episodes,
        });
        println!("{value}");
        return Ok(());
    }
    let method = match &modes.model.method {
        ModeMethod::KMeans { .. } => {
            format!("k-means (silhouette {:.3})", modes.model.silhouette)
        }
        ModeMethod::Rule(_) => format!(
            "rule {}",
            args.rule.as_deref().unwrap_or(Path::new("")).display()
        ),
    };
    println!(
        "{}: {} episodes, {} modes of `{path}` by {method}",
        args.dataset.display(),
        modes.episodes.len(),
        modes.model.count()
    );
    for (mode, share) in shares.iter().enumerate() {
        let members = modes.episodes.iter().filter(|e| e.mode == mode).count();
        println!(
            "  mode {mode} ({}): {members} episodes, {:.1} %",
            modes.model.names[mode],
            share * 100.0
        );
    }
    println!(
        "  normalized entropy H / log K = {:.3}; wrote {}",
        modes.entropy(),
        args.dataset.join(MODES_PARQUET).display()
    );
    Ok(())
}
