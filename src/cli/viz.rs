//! `dpdata viz`: Rerun recordings of demonstrations, coverage and sampled modes (`demos`, `coverage`,
//! `modes`, or `all` three in one recording).

use std::path::{Path, PathBuf};
use std::time::Instant;

use dpdata_modes::kmeans::{cluster, spread};
use dpdata_schemas::Column;
use dpdata_train::eval::policy::MAX_MODES;
use dpdata_train::training::cameras::CameraFrames;
use dpdata_train::training::data::ChunkData;
use dpdata_train::Policy;
use dpdata_viz::coverage::{log_coverage, CoverageOptions};
use dpdata_viz::demos::log_demos;
use dpdata_viz::modes::{log_modes, Instructions, ModesView, SampledObservation};
use dpdata_viz::{EpisodeSelection, PathSpec, Recording, ResolvedPath, Sink, VizDataset};

use dpdata_train::eval::policy::Sampled;

use super::embed::Instructor;

/// Observations `viz modes` samples at when `--frames` is not given.
const DEFAULT_OBSERVATIONS: usize = 5;

/// The `dpdata viz` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Per episode: state and action series, camera frames, the path of chosen dims, metadata.
    Demos {
        /// The dataset (dpdata or LeRobot v2/v3).
        dataset: PathBuf,
        /// Episodes to show (for example 0,3,5-9); all by default.
        #[arg(long)]
        episodes: Option<EpisodeSelection>,
        #[command(flatten)]
        path: PathArgs,
        #[command(flatten)]
        sink: SinkArgs,
    },
    /// Every episode's path colored by mode, a density image of the path dims, and mode shares.
    Coverage {
        /// The dataset (dpdata or LeRobot v2/v3).
        dataset: PathBuf,
        #[command(flatten)]
        path: PathArgs,
        #[command(flatten)]
        coverage: CoverageArgs,
        #[command(flatten)]
        sink: SinkArgs,
    },
    /// Sampled action chunks of a trained run at chosen observations, colored by mode.
    Modes {
        /// The run folder written by `dpdata train`.
        run: PathBuf,
        #[command(flatten)]
        modes: ModesArgs,
        #[command(flatten)]
        sink: SinkArgs,
    },
    /// `demos`, `coverage` and (with `--run`) `modes` in one recording, one tab each.
    All {
        /// The dataset (dpdata or LeRobot v2/v3).
        dataset: PathBuf,
        /// Episodes for the demos view (all by default).
        #[arg(long)]
        episodes: Option<EpisodeSelection>,
        /// A run trained on the dataset, for the modes view.
        #[arg(long)]
        run: Option<PathBuf>,
        #[command(flatten)]
        path: PathArgs,
        #[command(flatten)]
        coverage: CoverageArgs,
        #[command(flatten)]
        at: ObservationArgs,
        #[command(flatten)]
        sink: SinkArgs,
    },
}

/// The path option shared by the views.
#[derive(Debug, clap::Args)]
pub struct PathArgs {
    /// Dims drawn as the 2-D/3-D path, as FEATURE:DIMS (default: the state dims the actions are
    /// relative to, else observation.state:0,1).
    #[arg(long = "path")]
    path: Option<PathSpec>,
}

/// Coverage options.
#[derive(Debug, clap::Args)]
pub struct CoverageArgs {
    /// Largest number of modes looked for.
    #[arg(long, default_value_t = 4)]
    max_modes: usize,
    /// Cells per side of the density image.
    #[arg(long, default_value_t = 64)]
    grid: usize,
    /// Seed of the clustering (and of the sampled noise in modes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Where the modes view samples (`viz modes` and `viz all --run`).
#[derive(Debug, Clone, clap::Args)]
pub struct ObservationArgs {
    /// Episode whose observations are sampled at.
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Frames to sample at (default: five spread over the episode).
    #[arg(long, value_delimiter = ',')]
    frames: Vec<usize>,
    /// Chunks per observation (per instruction, for a run that follows instructions).
    #[arg(long, default_value_t = 32)]
    n: usize,
    /// An instruction to sample under, for a run trained with --text-encoder; repeat for several,
    /// each drawn in its own color [default: the run's own instructions].
    #[arg(long = "task")]
    tasks: Vec<String>,
}

/// Options of `viz modes`.
#[derive(Debug, clap::Args)]
pub struct ModesArgs {
    /// The dataset the run was trained on (its observations condition the samples).
    #[arg(long)]
    dataset: PathBuf,
    #[command(flatten)]
    at: ObservationArgs,
    /// Inference steps: DDIM steps for DDPM runs (default 16), iterations for CIDM runs (default 50).
    #[arg(long)]
    steps: Option<usize>,
    /// Seed of the initial noise and of the clustering.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Where the recording goes, and how the outcome is printed.
#[derive(Debug, clap::Args)]
pub struct SinkArgs {
    #[command(flatten)]
    target: Target,
}

/// Exactly one of --save, --connect, --spawn.
#[derive(Debug, clap::Args)]
#[group(required = true, multiple = false)]
pub struct Target {
    /// Write an .rrd file (open it with `rerun FILE`).
    #[arg(long)]
    save: Option<PathBuf>,
    /// Stream to a running viewer (default address rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, num_args = 0..=1, default_missing_value = dpdata_viz::sink::DEFAULT_VIEWER)]
    connect: Option<String>,
    /// Start a viewer (`rerun` on PATH, from `pip install rerun-sdk==0.36.3`) and stream to it.
    #[arg(long)]
    spawn: bool,
}

impl SinkArgs {
    fn sink(&self) -> Sink {
        match (&self.target.save, &self.target.connect) {
            (Some(file), _) => Sink::Save(file.clone()),
            (None, Some(url)) => Sink::Connect(url.clone()),
            (None, None) => Sink::Spawn,
        }
    }

    fn describe(&self) -> String {
        match self.sink() {
            Sink::Save(file) => format!(
                "wrote {} (open it with `rerun {}`; pip install rerun-sdk==0.36.3)",
                file.display(),
                file.display()
            ),
            Sink::Connect(url) => format!("sent to {url}"),
            Sink::Spawn => "sent to the spawned viewer".into(),
        }
    }
}

/// The path to draw: `--path`, else the dataset's default (`None` when it has no vector feature with
/// two dims).
fn chosen_path(data: &VizDataset, path: &PathArgs) -> anyhow::Result<Option<ResolvedPath>> {
    let spec = path
        .path
        .clone()
        .or_else(|| PathSpec::default_for(&data.lerobot.spec, data.chunks.as_ref()));
    if let Some(spec) = spec.as_ref().filter(|s| !(2..=3).contains(&s.dims.len())) {
        anyhow::bail!(
            "{}: path `{spec}`: a drawn path takes 2 or 3 dims, not {}",
            data.name(),
            spec.dims.len()
        );
    }
    Ok(match spec {
        Some(spec) => Some(spec.resolve(&data.lerobot.spec, &data.name())?),
        None => None,
    })
}

/// The path coverage is computed over, which must exist.
fn required_path(data: &VizDataset, path: &PathArgs) -> anyhow::Result<ResolvedPath> {
    chosen_path(data, path)?.ok_or_else(|| {
        anyhow::anyhow!(
            "{}: no vector feature with two dims to draw as a path; give --path FEATURE:DIMS",
            data.name()
        )
    })
}

fn selected(data: &VizDataset, episodes: &Option<EpisodeSelection>) -> anyhow::Result<Vec<usize>> {
    let available = data.episode_indices();
    match episodes {
        Some(selection) => {
            selection.check(&available, &data.name())?;
            Ok(selection.0.clone())
        }
        None => Ok(available),
    }
}

fn recording_name(kind: &str, dataset: &Path) -> String {
    let name = dataset.file_name().map_or_else(
        || dataset.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    format!("{kind} of {name}")
}

/// The observations `viz modes` samples at: the given frames, else five spread over the frames of
/// the episode that have chunk rows (`last` is the latest).
fn observation_frames(frames: &[usize], last: usize) -> Vec<usize> {
    if !frames.is_empty() {
        return frames.to_vec();
    }
    let mut spread: Vec<usize> = (0..DEFAULT_OBSERVATIONS)
        .map(|i| i * last / (DEFAULT_OBSERVATIONS - 1))
        .collect();
    spread.dedup();
    spread
}

/// The action dims drawn: the ones mapped to state dims (relative actions), else the first two.
fn drawn_dims(policy: &Policy) -> Vec<usize> {
    let codec = &policy.run.spec.codec;
    match codec.action_dims.len() {
        2 | 3 => codec.action_dims.clone(),
        _ => (0..policy.action_dim().min(2)).collect(),
    }
}

/// `n` chunks at `(episode, frame)` under each of `tasks` (none: as the run samples), with the
/// instruction of each and their modes over all of them.
fn sample_under(
    policy: &mut Policy,
    (chunks, frames): (&ChunkData, &[CameraFrames]),
    at: (i64, i64),
    tasks: &[String],
    (n, inference, seed): (usize, dpdata_train::Inference, u64),
) -> anyhow::Result<(Sampled, Option<Instructions>)> {
    if tasks.is_empty() {
        let sampled = policy.sample_modes_at((chunks, frames), at, n, inference, seed)?;
        return Ok((sampled, None));
    }
    let mut instructor = Instructor::for_policy(policy)?;
    let (mut samples, mut of_sample) = (Vec::new(), Vec::new());
    for (g, task) in tasks.iter().enumerate() {
        instructor.follow(policy, Some(task))?;
        let sampled = policy.sample_modes_at((chunks, frames), at, n, inference, seed)?;
        of_sample.extend(std::iter::repeat_n(g, sampled.samples.len()));
        samples.extend(sampled.samples);
    }
    let modes = cluster(&samples, MAX_MODES, seed);
    let spread = spread(&samples, policy.action_dim());
    let instructions = Instructions {
        names: tasks.to_vec(),
        of_sample,
    };
    Ok((
        Sampled {
            samples,
            modes,
            spread,
        },
        Some(instructions),
    ))
}

/// Samples at each chosen observation of `episode` and pairs the chunks with the demo's own actions.
fn sample_observations(
    policy: &mut Policy,
    (chunks, frames): (&ChunkData, &[CameraFrames]),
    data: &VizDataset,
    options: &ObservationOptions,
) -> anyhow::Result<(ModesView, Vec<SampledObservation>)> {
    let spec = &policy.run.spec;
    let action_feature = data
        .lerobot
        .spec
        .feature_index(&spec.action_feature)
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no action feature `{}`",
                data.name(),
                spec.action_feature
            )
        })?;
    let mut actions = None;
    data.read(&[options.at.episode], |_, episode| {
        if let Some(Column::Vector(values)) = episode.columns.get(action_feature) {
            actions = Some((values.clone(), episode.length));
        }
        Ok(())
    })?;
    let (actions, length) = actions
        .ok_or_else(|| anyhow::anyhow!("{}: has no episode {}", data.name(), options.at.episode))?;
    let d = policy.action_dim();
    let first_step = 1 - spec.obs_horizon as i64;
    let inference = policy.inference(false, options.steps);
    let mut observations = Vec::new();
    let last = chunks
        .episode_index
        .iter()
        .zip(&chunks.frame_index)
        .filter(|(e, _)| **e == options.at.episode as i64)
        .map(|(_, f)| *f as usize)
        .max()
        .unwrap_or(0);
    for frame in observation_frames(&options.at.frames, last) {
        anyhow::ensure!(
            frame < length,
            "{}: episode {} has {length} frames, so frame {frame} does not exist",
            data.name(),
            options.at.episode
        );
        let tasks = match (&options.at.tasks, policy.text()) {
            (given, _) if !given.is_empty() => given.clone(),
            (_, Some(_)) => policy.run.tasks.clone(),
            (_, None) => Vec::new(),
        };
        let (
            Sampled {
                samples,
                modes,
                spread,
            },
            instructions,
        ) = sample_under(
            policy,
            (chunks, frames),
            (options.at.episode as i64, frame as i64),
            &tasks,
            (options.at.n, inference, options.seed),
        )?;
        let demo = (0..policy.horizon())
            .map(|k| {
                let f = (frame as i64 + first_step + k as i64).clamp(0, length as i64 - 1) as usize;
                actions[f * d..(f + 1) * d]
                    .iter()
                    .map(|v| *v as f64)
                    .collect()
            })
            .collect();
        observations.push(SampledObservation {
            episode: options.at.episode,
            frame,
            samples,
            modes,
            spread,
            demo,
            instructions,
        });
    }
    let names = data.lerobot.spec.features[action_feature].names.clone();
    let view = ModesView {
        action_names: (0..d)
            .map(|i| dpdata_viz::entity::dim_name(names.as_deref(), i))
            .collect(),
        dims: drawn_dims(policy),
        fps: data.lerobot.spec.fps,
        first_step,
    };
    Ok((view, observations))
}

struct ObservationOptions {
    at: ObservationArgs,
    steps: Option<usize>,
    seed: u64,
}

/// Logs the modes view; returns its layout and a JSON summary.
fn modes_view(
    recording: &Recording,
    run: &Path,
    dataset: &Path,
    data: &VizDataset,
    options: &ObservationOptions,
) -> anyhow::Result<(dpdata_viz::Layout, serde_json::Value)> {
    anyhow::ensure!(options.at.n > 0, "--n must be at least 1");
    let (mut policy, chunks) = Policy::load_with_data(run, dataset)?;
    let frames = policy.dataset_frames(dataset)?;
    let (view, observations) = sample_observations(&mut policy, (&chunks, &frames), data, options)?;
    log_modes(recording.stream(), &view, &observations)?;
    let json = serde_json::json!(observations
        .iter()
        .map(|o| serde_json::json!({
            "episode": o.episode,
            "frame": o.frame,
            "n": o.samples.len(),
            "modes": { "count": o.modes.count, "shares": o.modes.shares, "labels": o.modes.labels },
            "instructions": o.instructions.as_ref().map(|i| &i.names),
            "instruction_of": o.instructions.as_ref().map(|i| &i.of_sample),
        }))
        .collect::<Vec<_>>());
    Ok((dpdata_viz::modes::layout(&view, &observations), json))
}

fn report(
    (sink, as_json): (&SinkArgs, bool),
    started: Instant,
    mut json: serde_json::Value,
    text: &str,
) {
    if as_json {
        json["ok"] = true.into();
        json["seconds"] = started.elapsed().as_secs_f64().into();
        if let Some(file) = &sink.target.save {
            json["rrd"] = file.display().to_string().into();
        }
        println!("{json}");
    } else {
        println!("{text}; {}", sink.describe());
    }
}

/// Runs `dpdata viz`.
pub fn run(command: Command, as_json: bool) -> anyhow::Result<()> {
    let started = Instant::now();
    match command {
        Command::Demos {
            dataset,
            episodes,
            path,
            sink,
        } => {
            let data = VizDataset::open(&dataset)?;
            let episodes = selected(&data, &episodes)?;
            let route = chosen_path(&data, &path)?;
            let recording = Recording::open(&recording_name("demos", &dataset), &sink.sink())?;
            let summary = log_demos(recording.stream(), &data, &episodes, route.as_ref())?;
            recording.finish(dpdata_viz::demos::layout(&data, &episodes, route.as_ref()))?;
            let text = format!(
                "logged {} episodes, {} frames, {} camera frames",
                summary.episodes, summary.frames, summary.images
            );
            report(
                (&sink, as_json),
                started,
                serde_json::json!({ "demos": summary }),
                &text,
            );
        }
        Command::Coverage {
            dataset,
            path,
            coverage,
            sink,
        } => {
            let data = VizDataset::open(&dataset)?;
            let route = required_path(&data, &path)?;
            let recording = Recording::open(&recording_name("coverage", &dataset), &sink.sink())?;
            let summary = log_coverage(recording.stream(), &data, &route, &coverage.options())?;
            recording.finish(dpdata_viz::coverage::layout(&route))?;
            let text = coverage_text(&summary);
            report(
                (&sink, as_json),
                started,
                serde_json::json!({ "coverage": summary }),
                &text,
            );
        }
        Command::Modes { run, modes, sink } => {
            let data = VizDataset::open(&modes.dataset)?;
            let recording = Recording::open(&recording_name("modes", &run), &sink.sink())?;
            let options = ObservationOptions {
                at: modes.at.clone(),
                steps: modes.steps,
                seed: modes.seed,
            };
            let (layout, json) = modes_view(&recording, &run, &modes.dataset, &data, &options)?;
            recording.finish(layout)?;
            let text = format!(
                "sampled {} observations",
                json.as_array().map_or(0, Vec::len)
            );
            report(
                (&sink, as_json),
                started,
                serde_json::json!({ "modes": json }),
                &text,
            );
        }
        Command::All {
            dataset,
            episodes,
            run,
            path,
            coverage,
            at,
            sink,
        } => {
            let data = VizDataset::open(&dataset)?;
            let episodes = selected(&data, &episodes)?;
            let route = required_path(&data, &path)?;
            let recording = Recording::open(&recording_name("dpdata viz", &dataset), &sink.sink())?;
            let demos = log_demos(recording.stream(), &data, &episodes, Some(&route))?;
            let covered = log_coverage(recording.stream(), &data, &route, &coverage.options())?;
            let mut tabs = vec![
                dpdata_viz::demos::layout(&data, &episodes, Some(&route)),
                dpdata_viz::coverage::layout(&route),
            ];
            let mut json = serde_json::json!({ "demos": demos, "coverage": covered });
            if let Some(run) = &run {
                let options = ObservationOptions {
                    at,
                    steps: None,
                    seed: coverage.seed,
                };
                let (layout, modes) = modes_view(&recording, run, &dataset, &data, &options)?;
                tabs.push(layout);
                json["modes"] = modes;
            }
            recording.finish(dpdata_viz::tabs(tabs))?;
            let text = format!(
                "logged {} episodes ({} frames); {}",
                demos.episodes,
                demos.frames,
                coverage_text(&covered)
            );
            report((&sink, as_json), started, json, &text);
        }
    }
    Ok(())
}

impl CoverageArgs {
    fn options(&self) -> CoverageOptions {
        CoverageOptions {
            max_modes: self.max_modes,
            seed: self.seed,
            grid: self.grid,
            ..CoverageOptions::default()
        }
    }
}

fn coverage_text(summary: &dpdata_viz::coverage::CoverageSummary) -> String {
    let shares: Vec<String> = summary
        .modes
        .iter()
        .map(|m| format!("{} ({:.0}%)", m.episodes.len(), m.share * 100.0))
        .collect();
    format!(
        "coverage of {} episodes along {}: {} mode{} of {}",
        summary.episodes,
        summary.path,
        summary.modes.len(),
        if summary.modes.len() == 1 { "" } else { "s" },
        shares.join(", ")
    )
}
