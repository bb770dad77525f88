//! `dpdata eval`: closed-loop rollouts of a run in the sample task's simulator.

use std::path::PathBuf;

use dpdata_schemas::sample_task::SampleTask;
use dpdata_train::rollout::{evaluate, Outcome};
use dpdata_train::Policy;

/// Arguments of `dpdata eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder (trained on `dpdata sample-data` logs or datasets).
    pub run: PathBuf,
    /// Number of seeded rollouts.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Seed of the first rollout.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Inference steps: DDIM steps for DDPM runs (default 16), iterations for CIDM runs (default 50).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `dpdata eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let policy = Policy::load(&args.run)?;
    let inference = super::sample::inference(&policy, false, args.steps);
    let result = evaluate(
        &policy,
        &SampleTask::default(),
        args.episodes,
        args.seed,
        inference,
    )?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "ok": true, "evaluation": result })
        );
        return Ok(());
    }
    let count = |o: Outcome| result.rollouts.iter().filter(|r| r.outcome == o).count();
    println!(
        "{} rollouts of {}: {} reached the goal ({:.0}%), {} hit the obstacle, {} timed out; {} went left, {} right",
        args.episodes,
        args.run.display(),
        count(Outcome::Success),
        100.0 * result.success_rate,
        count(Outcome::Collision),
        count(Outcome::Timeout),
        result.left,
        result.right
    );
    Ok(())
}
