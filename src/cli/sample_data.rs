//! `dpdata sample-data`: the bimodal sample task as a LeRobot v3.0 dataset.

use std::path::Path;

use dpdata_schemas::images::encode_png;
use dpdata_schemas::sample_task::{SampleTask, FPS, IMAGE_SIZE, TASK};
use dpdata_schemas::{Column, DatasetSpec, DatasetWriter, Episode, EpisodeOrigin, FeatureSpec};

/// Writes `episodes` demonstrations to `out`.
pub fn run(out: &Path, episodes: usize, seed: u64, overwrite: bool) -> anyhow::Result<()> {
    anyhow::ensure!(episodes > 0, "--episodes must be at least 1");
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
    let task = SampleTask::default();
    let demos = task.demos(episodes, seed);
    let mut writer = DatasetWriter::create(out, spec, None, overwrite)?;
    let mut from = 0;
    let mut rights = 0;
    for (index, demo) in demos.iter().enumerate() {
        rights += usize::from(demo.mode == dpdata_schemas::sample_task::Mode::Right);
        let length = demo.states.len();
        let images = demo
            .states
            .iter()
            .map(|s| {
                encode_png(
                    &task.render([f64::from(s[0]), f64::from(s[1])]),
                    IMAGE_SIZE,
                    IMAGE_SIZE,
                    3,
                )
            })
            .collect::<dpdata_schemas::Result<Vec<_>>>()?;
        let episode = Episode {
            task: TASK.into(),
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
    let written = writer.finish(None)?;
    println!(
        "wrote {}: {} episodes ({} left, {} right), {} frames at {FPS} fps",
        written.path.display(),
        written.episodes,
        written.episodes - rights,
        rights,
        written.frames
    );
    Ok(())
}
