//! `dpdata eval`: closed-loop rollouts of a run in the sample task's simulator or in gym-pusht.

use std::path::{Path, PathBuf};

use dpdata_train::eval::occlusion::Occlusion;
use dpdata_train::eval::sample_task::{evaluate, Outcome, Scenes};
use dpdata_train::{Inference, Policy};

use anyhow::Context;
use dpdata_tasks::sample_task::{intent, Ask, AskKind, Variant};

use super::embed::Instructor;
use super::inference::InferenceArgs;
use super::sample_data::SceneVariant;

/// Arguments of `dpdata eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder (`--env sample-task`: trained on `dpdata sample-data`; `--env pusht`: on a
    /// dataset ingested with presets/pusht.toml).
    #[arg(required_unless_present = "replay")]
    pub run: Option<PathBuf>,
    /// The simulator.
    #[arg(long, value_enum, default_value = "sample-task")]
    pub env: EnvArg,
    /// `--env pusht` without a run: replay this Push-T dataset's own actions open loop from each
    /// episode's first state (a check of the harness against a direct replay).
    #[arg(long, conflicts_with = "run")]
    pub replay: Option<PathBuf>,
    /// Number of seeded rollouts (with --replay: the first N episodes).
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Seed of the first rollout (gym-pusht: the reset seed; diffusion_policy tests on 100000..).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the sampling noise [default: --seed]; the same rollouts with another noise stream.
    #[arg(long)]
    pub sample_seed: Option<u64>,
    #[command(flatten)]
    pub inference: InferenceArgs,
    /// Actions executed per decision [default: the run's, else the chunks' Ta].
    #[arg(long)]
    pub action_horizon: Option<usize>,
    /// `--env sample-task`: the scenes, `plain` (the fixed one), `vision` (a scene per rollout,
    /// never one a demonstration used) or `language` (the fixed one, each rollout judged by the way
    /// round its instruction asks for), as `dpdata sample-data --variant` made the training data.
    #[arg(long, value_enum, default_value = "plain")]
    pub variant: SceneVariant,
    /// Black out a square of every frame an image policy observes (the sample task's 64x64 render,
    /// gym-pusht's 96x96): `patch:SIZE` (pixels a side) at a place drawn per episode,
    /// `patch:SIZE:moving` at a new place every step. An image run sees the camera in either
    /// simulator; a state run, the state.
    #[arg(long, value_parser = parse_occlusion)]
    pub occlude: Option<Occlusion>,
    /// The instruction a run trained with --text-encoder follows; --episodes rollouts of it.
    #[arg(long, conflicts_with = "tasks")]
    pub task: Option<String>,
    /// A file of instructions, one per line: --episodes rollouts of each, reported per
    /// instruction [default with a run that reads instructions: the run's own]. Under `--variant
    /// language` each rollout is also judged by the way round its instruction asks for.
    #[arg(long)]
    pub tasks: Option<PathBuf>,
}

/// `--env` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EnvArg {
    /// The sample task's own simulator.
    SampleTask,
    /// gym-pusht (pip `gym-pusht==0.1.8`).
    Pusht,
}

fn parse_occlusion(text: &str) -> Result<Occlusion, String> {
    Occlusion::parse(text).map_err(|e| e.to_string())
}

/// Runs `dpdata eval`.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    match (args.env, &args.run, &args.replay) {
        (EnvArg::Pusht, _, Some(dataset)) => pusht::replay(dataset, &args, json),
        (EnvArg::Pusht, Some(run), None) => pusht::run(run, &args, json),
        (EnvArg::SampleTask, Some(run), None) => sample_task(run, &args, json),
        _ => anyhow::bail!("--replay needs --env pusht"),
    }
}

/// The run's policy with the command's action horizon, its inference and the two seeds.
fn load(run: &Path, args: &Args) -> anyhow::Result<(Policy, Inference, (u64, u64))> {
    let mut policy = Policy::load(run)?;
    anyhow::ensure!(
        args.occlude.is_none() || !policy.cameras().is_empty(),
        "--occlude covers camera frames, but {} observes no camera",
        run.display()
    );
    if let Some(ta) = args.action_horizon {
        policy.set_action_horizon(ta)?;
    }
    let inference = args.inference.resolve(&policy);
    Ok((
        policy,
        inference,
        (args.seed, args.sample_seed.unwrap_or(args.seed)),
    ))
}

/// The instructions of `--task` or `--tasks FILE` (none given: a run's own, if it reads any).
fn instructions(policy: &Policy, args: &Args) -> anyhow::Result<Vec<String>> {
    if let Some(task) = &args.task {
        return Ok(vec![task.clone()]);
    }
    let Some(path) = &args.tasks else {
        return Ok(if policy.text().is_some() {
            policy.run.tasks.clone()
        } else {
            Vec::new()
        });
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the instructions {}", path.display()))?;
    let tasks: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect();
    anyhow::ensure!(
        !tasks.is_empty(),
        "{}: no instruction in it",
        path.display()
    );
    Ok(tasks)
}

fn sample_task(run: &Path, args: &Args, json: bool) -> anyhow::Result<()> {
    let (mut policy, inference, seeds) = load(run, args)?;
    let scenes = Scenes {
        variant: args.variant.into(),
        occlusion: args.occlude,
    };
    let tasks = instructions(&policy, args)?;
    if !tasks.is_empty() {
        return instructed(&mut policy, &tasks, (scenes, seeds, inference), args, json);
    }
    anyhow::ensure!(
        scenes.variant != Variant::Language,
        "--variant language judges rollouts by their instruction; {} reads none (train with \
         --text-encoder)",
        run.display()
    );
    let result = evaluate(&policy, scenes, args.episodes, seeds, inference)?;
    if json {
        println!(
            "{}",
            serde_json::json!({ "ok": true, "evaluation": result })
        );
        return Ok(());
    }
    let count = |o: Outcome| result.rollouts.iter().filter(|r| r.outcome == o).count();
    println!(
        "{} rollouts of {}{}: {} reached the goal ({:.0}%), {} hit the obstacle, {} timed out; {} went left, {} right",
        args.episodes,
        run.display(),
        args.occlude.map_or(String::new(), |o| format!(" occluded by {o}")),
        count(Outcome::Success),
        100.0 * result.success_rate,
        count(Outcome::Collision),
        count(Outcome::Timeout),
        result.left,
        result.right
    );
    Ok(())
}

/// What an instruction of the language variant asks, in words.
fn describe(ask: Ask) -> String {
    match ask.kind {
        AskKind::Way => format!("{} way round", ask.side.name()),
        AskKind::Goal => format!("the {} goal", ask.side.name()),
    }
}

/// One instruction's rollouts: how many reached the goal, and (for an instruction of the language
/// variant) how many reached it the way the instruction asks.
#[derive(Debug, serde::Serialize)]
struct Instructed {
    task: String,
    /// What it asks (`left way round`, `the right goal`), when the language variant knows it.
    intent: Option<String>,
    success_rate: f64,
    /// Rollouts that reached the goal the way asked, over all of them (none without an intent).
    followed_rate: Option<f64>,
    left: usize,
    right: usize,
}

/// `--episodes` rollouts per instruction (instruction `j`'s from seed `seed + j * episodes`),
/// reported per instruction and over all those with an intent.
fn instructed(
    policy: &mut Policy,
    tasks: &[String],
    (scenes, (seed, sample_seed), inference): (Scenes, (u64, u64), Inference),
    args: &Args,
    json: bool,
) -> anyhow::Result<()> {
    let mut instructor = Instructor::for_policy(policy)?;
    let mut rows = Vec::with_capacity(tasks.len());
    for (j, task) in tasks.iter().enumerate() {
        instructor.follow(policy, Some(task))?;
        let offset = (j * args.episodes) as u64;
        let ask = (scenes.variant == Variant::Language)
            .then(|| intent(task))
            .flatten();
        // Each instruction in its own scenes: a goal's in the two-goal scene of its side.
        let scenes = Scenes {
            variant: ask.map_or(scenes.variant, Ask::variant),
            ..scenes
        };
        let result = evaluate(
            policy,
            scenes,
            args.episodes,
            (seed + offset, sample_seed + offset),
            inference,
        )?;
        let followed = ask.map(|ask| {
            result
                .rollouts
                .iter()
                .filter(|r| r.outcome == Outcome::Success && r.mode == ask.side.name())
                .count() as f64
                / args.episodes.max(1) as f64
        });
        rows.push(Instructed {
            task: task.clone(),
            intent: ask.map(describe),
            success_rate: result.success_rate,
            followed_rate: followed,
            left: result.left,
            right: result.right,
        });
    }
    let judged: Vec<f64> = rows.iter().filter_map(|r| r.followed_rate).collect();
    let followed = (!judged.is_empty()).then(|| judged.iter().sum::<f64>() / judged.len() as f64);
    let success = rows.iter().map(|r| r.success_rate).sum::<f64>() / rows.len() as f64;
    if json {
        let report = serde_json::json!({
            "ok": true,
            "episodes_per_instruction": args.episodes,
            "success_rate": success,
            "followed_rate": followed,
            "instructions": rows,
        });
        println!("{report}");
        return Ok(());
    }
    println!(
        "{} instructions x {} rollouts: {:.0}% reached the goal{}",
        rows.len(),
        args.episodes,
        100.0 * success,
        followed.map_or(String::new(), |f| format!(
            ", {:.0}% the way the instruction asks",
            100.0 * f
        ))
    );
    for row in &rows {
        println!(
            "  {:>4.0}% goal {:>6} {:>3} left {:>3} right  {:?}{}",
            100.0 * row.success_rate,
            row.followed_rate
                .map_or("-".to_string(), |f| format!("{:.0}%", 100.0 * f)),
            row.left,
            row.right,
            row.task,
            row.intent
                .as_ref()
                .map_or(String::new(), |i| format!(" (asks {i})"))
        );
    }
    Ok(())
}

#[cfg(feature = "pusht")]
mod pusht {
    use std::path::Path;

    use anyhow::Context;
    use dpdata_schemas::lerobot::LeRobotDataset;
    use dpdata_schemas::Column;
    use dpdata_tasks::pusht::{self, OBS_DIM};
    use dpdata_train::eval::env::Replay;
    use dpdata_train::eval::pusht::{evaluate, evaluate_policy, PushTEvaluation, Starts, View};

    use super::Args;

    fn print(evaluation: &PushTEvaluation, what: &str, json: bool) {
        if json {
            println!(
                "{}",
                serde_json::json!({ "ok": true, "env": "pusht", "evaluation": evaluation })
            );
            return;
        }
        println!(
            "{} rollouts of {what} in gym-pusht: mean max reward {:.3}, mean max coverage {:.3}, success {:.0}% (coverage > 0.95)",
            evaluation.rollouts.len(),
            evaluation.mean_max_reward,
            evaluation.mean_max_coverage,
            100.0 * evaluation.success_rate
        );
    }

    /// Rolls a trained run out from seeded resets.
    pub fn run(run: &Path, args: &Args, json: bool) -> anyhow::Result<()> {
        let (mut policy, inference, seeds) = super::load(run, args)?;
        super::Instructor::for_policy(&policy)?.follow(&mut policy, args.task.as_deref())?;
        let evaluation = evaluate_policy(&policy, args.episodes, seeds, inference, args.occlude)?;
        print(&evaluation, &run.display().to_string(), json);
        Ok(())
    }

    /// Replays a Push-T dataset's first episodes open loop from their first states.
    pub fn replay(dataset: &Path, args: &Args, json: bool) -> anyhow::Result<()> {
        let data = LeRobotDataset::open(dataset)?;
        let state = data
            .spec
            .feature_index("observation.state")
            .context("no observation.state")?;
        let action = data.spec.feature_index("action").context("no action")?;
        if data.spec.features[state].vector_dim() != Some(OBS_DIM) {
            anyhow::bail!("{}: observation.state is not the Push-T layout of presets/pusht.toml ({OBS_DIM} dims)", dataset.display());
        }
        let (mut starts, mut actions) = (Vec::new(), Vec::new());
        let wanted = args.episodes;
        data.read_episodes(0, |episode| -> dpdata_schemas::Result<()> {
            if starts.len() >= wanted {
                return Ok(());
            }
            if let (Column::Vector(s), Column::Vector(a)) =
                (&episode.columns[state], &episode.columns[action])
            {
                let first: Vec<f64> = s[..OBS_DIM].iter().map(|v| f64::from(*v)).collect();
                starts.push(pusht::state(&first).0);
                let steps: Vec<[f64; 2]> = a
                    .chunks_exact(2)
                    .map(|p| [f64::from(p[0]), f64::from(p[1])])
                    .collect();
                actions.push(steps[..steps.len().saturating_sub(1)].to_vec());
            }
            Ok(())
        })?;
        let n = starts.len();
        let mut controller = Replay {
            actions,
            per_decision: 8,
            cursor: vec![0; n],
        };
        let evaluation = evaluate(
            &mut controller,
            &Starts::States(starts),
            (usize::MAX, 2),
            View::Keypoints,
        )?;
        print(
            &evaluation,
            &format!("the demos of {}", dataset.display()),
            json,
        );
        Ok(())
    }
}

#[cfg(not(feature = "pusht"))]
mod pusht {
    use std::path::Path;

    use super::Args;

    /// Without the `pusht` feature there is no gym-pusht.
    pub fn run(_run: &Path, _args: &Args, _json: bool) -> anyhow::Result<()> {
        anyhow::bail!("this dpdata was built without the `pusht` feature (no embedded Python)")
    }

    /// Without the `pusht` feature there is no gym-pusht.
    pub fn replay(dataset: &Path, args: &Args, json: bool) -> anyhow::Result<()> {
        run(dataset, args, json)
    }
}
