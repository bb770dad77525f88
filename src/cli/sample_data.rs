//! `dpdata sample-data`: the bimodal sample task as teleop logs (one ROS 2 MCAP per demonstration) or
//! as a LeRobot v3.0 dataset.

use std::path::Path;

use dpdata_ingest::sample_logs;
use dpdata_media::images::encode_png;
use dpdata_schemas::atomic::StagedDir;
use dpdata_schemas::{
    Column, DatasetSpec, DatasetWriter, Episode, EpisodeOrigin, FeatureSpec, Provenance,
};
use dpdata_tasks::sample_task::{
    instruction, language_kind, Demo, Mode, SampleTask, Variant, FPS, IMAGE_SIZE, TASK,
};

/// What `sample-data` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// One ROS 2 MCAP file per demonstration (multi-rate topics, jittered timestamps).
    Mcap,
    /// A LeRobot v3.0 dataset at the task's 10 fps.
    Lerobot,
}

/// Which scenes the demonstrations take place in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneVariant {
    /// The one fixed scene.
    Plain,
    /// The obstacle and the goal moved per episode, visible only in the camera (the state is the
    /// agent's position): a policy must look to succeed.
    Vision,
    /// The fixed scene, each episode's instruction naming the way round (`go around the left side
    /// of the obstacle`), the only thing that tells it: a policy must read it to follow it (LeRobot
    /// format only, whose meta/tasks carries the instructions).
    Language,
}

impl From<SceneVariant> for Variant {
    fn from(variant: SceneVariant) -> Variant {
        match variant {
            SceneVariant::Plain => Variant::Plain,
            SceneVariant::Vision => Variant::Vision,
            SceneVariant::Language => Variant::Language,
        }
    }
}

/// Which demonstrations to write.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demos {
    /// How many.
    pub count: usize,
    /// The share going left.
    pub left_share: f64,
    /// The seed of the teleoperator's jitter (and of the vision variant's scenes).
    pub seed: u64,
    /// The scenes.
    pub variant: SceneVariant,
}

/// Writes the demonstrations to `out`.
pub fn run(out: &Path, demos: Demos, format: Format, overwrite: bool) -> anyhow::Result<()> {
    let Demos {
        count: episodes,
        left_share,
        seed,
        variant,
    } = demos;
    anyhow::ensure!(episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(
        (0.0..=1.0).contains(&left_share),
        "--left-share must be in [0, 1], not {left_share}"
    );
    let variant = Variant::from(variant);
    anyhow::ensure!(
        variant != Variant::Language || format == Format::Lerobot,
        "--variant language writes each episode's instruction to meta/tasks: use --format lerobot"
    );
    let demos = SampleTask::variant_demos(variant, episodes, seed, left_share);
    let rights = demos.iter().filter(|(_, d)| d.mode == Mode::Right).count();
    let modes = format!(
        "({} left, {rights} right{})",
        episodes - rights,
        match variant {
            Variant::Vision => ", one scene each",
            Variant::Language => ", each instructed which way round or which goal",
            Variant::Plain | Variant::TwoGoals(_) => "",
        }
    );
    match format {
        Format::Mcap => {
            let staged = StagedDir::create(out, overwrite)?;
            let messages = sample_logs::write_demos(staged.path(), &demos, seed)?;
            let path = staged.commit()?;
            let [state, command, camera] = sample_logs::RATES;
            println!(
                "wrote {}: {episodes} episodes {modes} as MCAP logs, {messages} messages ({} at {state} Hz, {} at {command} Hz, {} at {camera} Hz)",
                path.display(),
                sample_logs::STATE_TOPIC,
                sample_logs::COMMAND_TOPIC,
                sample_logs::CAMERA_TOPIC,
            );
        }
        Format::Lerobot => {
            let (path, frames) = write_lerobot(out, &demos, variant, overwrite)?;
            println!(
                "wrote {}: {episodes} episodes {modes}, {frames} frames at {FPS} fps",
                path.display()
            );
        }
    }
    Ok(())
}

fn write_lerobot(
    out: &Path,
    demos: &[(SampleTask, Demo)],
    variant: Variant,
    overwrite: bool,
) -> anyhow::Result<(std::path::PathBuf, usize)> {
    let xy = Some(vec!["x".to_string(), "y".to_string()]);
    let spec = DatasetSpec {
        fps: FPS,
        robot_type: Some("point_agent".into()),
        features: vec![
            FeatureSpec::vector("observation.state", 2, xy.clone()),
            FeatureSpec::vector("action", 2, xy),
            FeatureSpec::image("observation.image", IMAGE_SIZE, IMAGE_SIZE, 3),
        ],
    };
    let mut writer = DatasetWriter::create(out, spec, None, overwrite)?;
    let mut from = 0;
    // The k-th demonstration of each kind and side takes its k-th phrasing.
    let mut taken = std::collections::BTreeMap::new();
    for (index, (scene, demo)) in demos.iter().enumerate() {
        let length = demo.states.len();
        let images = demo
            .states
            .iter()
            .map(|s| {
                encode_png(
                    &scene.render([f64::from(s[0]), f64::from(s[1])]),
                    IMAGE_SIZE,
                    IMAGE_SIZE,
                    3,
                )
            })
            .collect::<dpdata_media::Result<Vec<_>>>()?;
        let task = match variant {
            Variant::Language => {
                let kind = language_kind(index);
                let k = taken.entry((kind as u8, demo.mode as u8)).or_insert(0usize);
                *k += 1;
                instruction(kind, demo.mode, *k - 1)
            }
            Variant::Plain | Variant::Vision | Variant::TwoGoals(_) => TASK,
        };
        let episode = Episode {
            task: task.into(),
            length,
            columns: vec![
                Column::Vector(demo.states.iter().flatten().copied().collect()),
                Column::Vector(demo.actions.iter().flatten().copied().collect()),
                Column::Image(images),
            ],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: index,
                from_frame: from,
                to_frame: from + length,
            },
        };
        from += length;
        writer.write_episodes(vec![episode])?;
    }
    let written = writer.finish(None::<Provenance>)?;
    Ok((written.path, written.frames))
}
