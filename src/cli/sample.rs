//! `dpdata sample`: action chunks from a trained run at one observation of a dataset, with their
//! spread and modes.

use std::path::PathBuf;

use dpdata_tasks::sample_task::{Mode, SampleTask};
use dpdata_train::eval::policy::Sampled;
use dpdata_train::Policy;

use super::embed::Instructor;
use super::inference::InferenceArgs;

/// Arguments of `dpdata sample`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder written by `dpdata train`.
    pub run: PathBuf,
    /// The dataset whose observation conditions the samples.
    #[arg(long, required_unless_present = "obs")]
    pub dataset: Option<PathBuf>,
    /// Sample at this raw observation instead of a dataset's: JSON rows, oldest first, each the run's
    /// observation features in order, as `dpdata serve` takes them (`[[0.5, 0.12]]`; fewer than To
    /// rows repeat the oldest).
    #[arg(long, conflicts_with = "dataset")]
    pub obs: Option<String>,
    /// Episode index.
    #[arg(long, default_value_t = 0)]
    pub episode: i64,
    /// Frame of the current observation.
    #[arg(long, default_value_t = 0)]
    pub frame: i64,
    /// Number of chunks.
    #[arg(long, default_value_t = 64)]
    pub n: usize,
    #[command(flatten)]
    pub inference: InferenceArgs,
    /// Seed of the initial noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The instruction the policy follows (runs trained with --text-encoder) [default with
    /// --dataset: the episode's task].
    #[arg(long)]
    pub task: Option<String>,
    /// Also say which way around the obstacle each chunk goes (datasets of `dpdata sample-data`).
    #[arg(long)]
    pub sample_task: bool,
}

/// The (first) task of `episode` in the dataset at `dataset`'s `meta/episodes`.
fn episode_task(dataset: &std::path::Path, episode: i64) -> anyhow::Result<Option<String>> {
    let meta = dpdata_schemas::lerobot::LeRobotDataset::open(dataset)?;
    Ok(meta
        .episodes
        .iter()
        .find(|e| e.index as i64 == episode)
        .and_then(|e| e.tasks.first().cloned()))
}

/// Runs `dpdata sample`.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    anyhow::ensure!(args.n > 0, "--n must be at least 1");
    let (policy, sampled, at, inference) = match (&args.dataset, &args.obs) {
        (Some(dataset), _) => {
            let (mut policy, data) = Policy::load_with_data(&args.run, dataset)?;
            // A run that follows instructions follows the episode's own unless told otherwise.
            let task = match (&args.task, policy.text()) {
                (Some(task), _) => Some(task.clone()),
                (None, Some(_)) => episode_task(dataset, args.episode)?,
                (None, None) => None,
            };
            Instructor::for_policy(&policy)?.follow(&mut policy, task.as_deref())?;
            let frames = policy.dataset_frames(dataset)?;
            let inference = args.inference.resolve(&policy);
            let sampled = policy.sample_modes_at(
                (&data, &frames),
                (args.episode, args.frame),
                args.n,
                inference,
                args.seed,
            )?;
            let at = format!("episode {} frame {}", args.episode, args.frame);
            (policy, sampled, at, inference)
        }
        (None, Some(obs)) => {
            let mut policy = Policy::load(&args.run)?;
            Instructor::for_policy(&policy)?.follow(&mut policy, args.task.as_deref())?;
            let rows: Vec<Vec<f64>> = serde_json::from_str(obs)
                .map_err(|e| anyhow::anyhow!("--obs: not JSON rows of numbers ({e})"))?;
            let cond = policy.normalize_history(&rows)?;
            let inference = args.inference.resolve(&policy);
            anyhow::ensure!(
                policy.cameras().is_empty(),
                "{} conditions on cameras; sample it at a dataset's frames (--dataset)",
                args.run.display()
            );
            let sampled = policy.sample_modes(&cond, &[], args.n, inference, args.seed)?;
            (policy, sampled, format!("observation {obs}"), inference)
        }
        (None, None) => anyhow::bail!("give --dataset (with --episode, --frame) or --obs"),
    };
    let Sampled {
        samples,
        modes,
        spread,
    } = sampled;
    let d = policy.action_dim();
    let mean_spread: Vec<f64> = spread
        .iter()
        .map(|s| s.iter().sum::<f64>() / s.len().max(1) as f64)
        .collect();
    let ends: Vec<Vec<f64>> = (0..modes.count)
        .map(|m| {
            let members: Vec<&Vec<f64>> = samples
                .iter()
                .zip(&modes.labels)
                .filter(|(_, l)| **l == m)
                .map(|(s, _)| s)
                .collect();
            let last = members[0].len() - d;
            (0..d)
                .map(|k| members.iter().map(|s| s[last + k]).sum::<f64>() / members.len() as f64)
                .collect()
        })
        .collect();
    let sides = args.sample_task.then(|| {
        let task = SampleTask::default();
        samples
            .iter()
            .map(|s| {
                let path: Vec<[f32; 2]> = s
                    .chunks_exact(d)
                    .map(|a| [a[0] as f32, a.get(1).copied().unwrap_or(0.0) as f32])
                    .collect();
                task.mode_of(&path)
            })
            .collect::<Vec<_>>()
    });
    let left = sides
        .as_ref()
        .map(|s| s.iter().filter(|m| **m == Mode::Left).count());
    if json {
        let chunks: Vec<Vec<Vec<f64>>> = samples
            .iter()
            .map(|s| s.chunks_exact(d).map(<[f64]>::to_vec).collect())
            .collect();
        let json = serde_json::json!({
            "ok": true,
            "run": args.run.display().to_string(),
            "at": at,
            "n": args.n,
            "inference": format!("{inference:?}"),
            "executed": [policy.run.spec.obs_horizon - 1, policy.run.spec.obs_horizon - 1 + policy.action_horizon()],
            "samples": chunks,
            "spread": spread,
            "mean_spread": mean_spread,
            "modes": {
                "count": modes.count,
                "shares": modes.shares,
                "labels": modes.labels,
                "silhouette": modes.silhouette,
                "mean_end": ends,
            },
            "sample_task": left.map(|l| serde_json::json!({ "left": l, "right": args.n - l })),
        });
        println!("{json}");
        return Ok(());
    }
    println!(
        "{} chunks of {} steps from {} at {at} ({inference:?})",
        args.n,
        policy.horizon(),
        args.run.display(),
    );
    println!(
        "modes: {} (silhouette {:.2})",
        modes.count, modes.silhouette
    );
    for (m, share) in modes.shares.iter().enumerate() {
        println!(
            "  mode {m}: {:.0}% of samples, mean last action {:.4?}",
            share * 100.0,
            ends[m]
        );
    }
    println!(
        "spread (std per step, mean over dims): first {:.4}, last {:.4}, max {:.4}",
        mean_spread.first().copied().unwrap_or(0.0),
        mean_spread.last().copied().unwrap_or(0.0),
        mean_spread.iter().copied().fold(0.0, f64::max)
    );
    if let Some(left) = left {
        println!("sample task: {left} go left, {} go right", args.n - left);
    }
    Ok(())
}
