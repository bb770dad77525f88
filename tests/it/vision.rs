//! Image-conditioned training's data path on the vision sample task: camera frames decoded once and
//! found by the chunk rows' observed frame indices, cropped and drawn per row.

use dpdata_schemas::sample_task::{SampleTask, Variant, DEFAULT_LEFT_SHARE};
use dpdata_train::data::ChunkData;
use dpdata_train::vision::{batch_frames, Augmentation, CameraFrames, FrameAugment};

use crate::common::{dpdata_ok, ingest_json, s};

fn byte(v: f32) -> u8 {
    ((v + 1.0) / 2.0 * 255.0).round() as u8
}

#[test]
fn chunk_rows_find_their_scenes_frames_and_draws_reproduce() {
    let dir = tempfile::tempdir().expect("tempdir");
    let raw = dir.path().join("raw");
    dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--variant",
        "vision",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--out",
        s(&raw),
    ]);
    let config = dir.path().join("chunks.toml");
    std::fs::write(&config, "[chunks]\nstate_dims = [0, 1]\n").expect("config");
    let dataset = dir.path().join("dataset");
    ingest_json(&raw, Some(&config), &dataset);
    let chunks = ChunkData::open(&dataset).expect("chunks");
    let cameras = CameraFrames::open(&dataset, &["observation.image".to_string()]).expect("frames");
    let demos = SampleTask::variant_demos(Variant::Vision, 3, 2, DEFAULT_LEFT_SHARE);
    let total: usize = demos.iter().map(|(_, d)| d.states.len()).sum();
    assert_eq!((cameras[0].len(), cameras[0].size()), (total, (64, 64, 3)));
    let to = chunks.file.spec.obs_horizon;
    assert_eq!(chunks.obs_index.len(), chunks.len() * to);

    // Evaluation's full-size centre crop is the frame itself: each row's observed frames are the
    // renders of its scene at the demonstration's states.
    let full = [FrameAugment::new((64, 64), &[])];
    let frames = batch_frames(&cameras, &full, &chunks.obs_index, to, None).expect("batch");
    let frame_len = 64 * 64 * 3;
    let starts: Vec<usize> = demos
        .iter()
        .scan(0, |start, (_, d)| {
            let here = *start;
            *start += d.states.len();
            Some(here)
        })
        .collect();
    let mut padded = 0;
    for row in (0..chunks.len()).step_by(7) {
        let episode = chunks.episode_index[row] as usize;
        let frame = chunks.frame_index[row] as usize;
        let (scene, demo) = &demos[episode];
        for t in 0..to {
            // The observed steps end at the current frame; before the episode starts, frame 0 again.
            let observed = (frame + t + 1).saturating_sub(to);
            padded += usize::from(frame + t + 1 < to);
            let expected_index = (starts[episode] + observed) as i64;
            assert_eq!(
                chunks.obs_index[row * to + t],
                expected_index,
                "row {row} step {t}"
            );
            let state = demo.states[observed];
            let expected = scene.render([f64::from(state[0]), f64::from(state[1])]);
            let at = (row * to + t) * frame_len;
            let got: Vec<u8> = frames[0][at..at + frame_len]
                .iter()
                .map(|v| byte(*v))
                .collect();
            assert!(
                got == expected,
                "row {row} (episode {episode}, frame {frame}) step {t}"
            );
        }
    }
    assert!(padded > 0, "some checked row starts an episode");

    // Training draws: 56x56 random crops and erasing, the same for the same (seed, step), another
    // for another step.
    let erase = Augmentation::parse("erase:p=1,scale=0.02-0.1").expect("erase");
    let train = [FrameAugment::new((56, 56), &[erase])];
    let rows = &chunks.obs_index[..8 * to];
    let draw = |step| batch_frames(&cameras, &train, rows, to, Some((9, step))).expect("draw");
    let (a, b, c) = (draw(3), draw(3), draw(4));
    assert_eq!(a[0].len(), 8 * to * 56 * 56 * 3);
    assert!(a == b, "the same draw reproduces");
    assert!(a != c, "another step draws anew");
    let black = a[0]
        .chunks_exact(3)
        .filter(|p| p.iter().all(|v| *v == -1.0))
        .count();
    assert!(
        black > 8 * to * 56 * 56 / 100,
        "every frame erased: {black} black pixels"
    );

    let beyond = cameras[0]
        .frame(total as i64)
        .expect_err("past the last frame")
        .to_string();
    assert!(
        beyond.contains(&format!("no frame {total} (it holds {total})")),
        "{beyond}"
    );
    let missing = CameraFrames::open(&dataset, &["observation.wrist".to_string()])
        .expect_err("no such camera")
        .to_string();
    assert!(
        missing.contains("no camera `observation.wrist`") && missing.contains("observation.image"),
        "{missing}"
    );
}
