//! Image-conditioned training's data path on the vision sample task: camera frames decoded once and
//! found by the chunk rows' observed frame indices, cropped and drawn per row.

use std::path::{Path, PathBuf};

use base64::Engine;
use dpdata_tasks::sample_task::{SampleTask, Variant, DEFAULT_LEFT_SHARE};
use dpdata_train::training::cameras::{batch_frames, Augmentation, CameraFrames, FrameAugment};
use dpdata_train::training::data::ChunkData;

use crate::common::{dpdata, dpdata_ok, ingest_json, json, s};

fn byte(v: f32) -> u8 {
    ((v + 1.0) / 2.0 * 255.0).round() as u8
}

#[test]
fn chunk_rows_find_their_scenes_frames_and_draws_reproduce() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = vision_dataset(dir.path(), 3, 2);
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

/// Trains `run` on `dataset` with the small encoder (tiny U-Net, a few steps) and `extra` flags.
pub(crate) fn train_image_run(dataset: &Path, run: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "train",
        s(dataset),
        "--out",
        s(run),
        "--encoder",
        "small",
        "--preset",
        "tiny",
        "--steps",
        "6",
        "--batch-size",
        "8",
        "--warmup",
        "2",
        "--augment",
        "erase:p=0.5,scale=0.02-0.2",
        "--json",
    ];
    args.extend_from_slice(extra);
    json(&dpdata_ok(&args))
}

/// A vision sample-task dataset of `episodes` episodes of the scenes of `seed` in `dir`, its
/// chunks observing the agent's position.
pub(crate) fn vision_dataset(dir: &Path, episodes: usize, seed: u64) -> PathBuf {
    let raw = dir.join("raw");
    let (count, seed) = (episodes.to_string(), seed.to_string());
    dpdata_ok(&[
        "sample-data",
        "--format",
        "lerobot",
        "--variant",
        "vision",
        "--episodes",
        &count,
        "--seed",
        &seed,
        "--out",
        s(&raw),
    ]);
    let config = dir.join("chunks.toml");
    std::fs::write(&config, "[chunks]\nstate_dims = [0, 1]\n").expect("config");
    let dataset = dir.join("dataset");
    ingest_json(&raw, Some(&config), &dataset);
    dataset
}

/// The encoded frames of the camera `observation.image` of `dataset`, in episode order.
fn camera_frames(dataset: &Path) -> Vec<Vec<u8>> {
    let data = dpdata_schemas::lerobot::LeRobotDataset::open(dataset).expect("open");
    let camera = data
        .spec
        .feature_index("observation.image")
        .expect("camera");
    let mut frames = Vec::new();
    data.read_episodes(0, |episode| -> dpdata_schemas::Result<()> {
        if let dpdata_schemas::Column::Image(f) = &episode.columns[camera] {
            frames.extend(f.iter().cloned());
        }
        Ok(())
    })
    .expect("read");
    frames
}

/// A camera of a LeRobot input stored as JPEG (`image_format = "jpeg"`): every frame a JPEG within
/// JPEG's error of the PNG ingest's, and the trainer, `augment` (whose mirrors are JPEG too) and
/// `select` (the frames' bytes unchanged) read it.
#[test]
fn a_jpeg_camera_trains_augments_and_selects() {
    let dir = tempfile::tempdir().expect("tempdir");
    let png = vision_dataset(dir.path(), 3, 2);
    let config = dir.path().join("jpeg.toml");
    std::fs::write(
        &config,
        "[features.\"observation.state\"]\narray = \"observation.state\"\n\
         [features.action]\narray = \"action\"\n\
         [features.\"observation.image\"]\narray = \"observation.image\"\n\
         image_format = \"jpeg\"\njpeg_quality = 90\n\
         [chunks]\nstate_dims = [0, 1]\n",
    )
    .expect("config");
    let jpeg = dir.path().join("jpeg");
    ingest_json(&dir.path().join("raw"), Some(&config), &jpeg);
    let (lossless, lossy) = (camera_frames(&png), camera_frames(&jpeg));
    assert_eq!(lossless.len(), lossy.len());
    let is_jpeg = dpdata_media::images::is_jpeg;
    assert!(lossy.iter().all(|f| is_jpeg(f)) && !lossless.iter().any(|f| is_jpeg(f)));
    let decode = |bytes: &[u8]| dpdata_media::images::decode(bytes, "frame").expect("decode");
    let mut worst = 0.0f64;
    for (a, b) in lossless.iter().zip(&lossy) {
        let (a, b) = (decode(a), decode(b));
        assert_eq!(
            (a.width, a.height, a.channels),
            (b.width, b.height, b.channels)
        );
        let mean = a
            .pixels
            .iter()
            .zip(&b.pixels)
            .map(|(x, y)| f64::from(x.abs_diff(*y)))
            .sum::<f64>()
            / a.pixels.len() as f64;
        worst = worst.max(mean);
    }
    eprintln!("jpeg at quality 90: worst mean pixel error {worst:.2} against PNG");
    assert!(worst < 3.0, "mean pixel error {worst}");

    train_image_run(&jpeg, &dir.path().join("run"), &[]);
    let mirrored = dir.path().join("mirrored");
    crate::augment::augment_json(
        &jpeg,
        &mirrored,
        &crate::common::root().join("presets/sample-mirror.toml"),
        &[],
    );
    let frames = camera_frames(&mirrored);
    assert_eq!(frames.len(), 2 * lossy.len());
    assert!(frames.iter().all(|f| is_jpeg(f)), "mirrors are JPEG too");
    assert!(frames[..lossy.len()] == lossy[..], "originals unchanged");
    let selected = dir.path().join("selected");
    dpdata_ok(&[
        "select",
        s(&jpeg),
        "--where",
        "episode_index = 0",
        "--out",
        s(&selected),
    ]);
    let first = camera_frames(&selected);
    assert!(!first.is_empty() && first[..] == lossy[..first.len()]);
}

/// The image run several tests share: a vision dataset (6 episodes of the scenes of seed 3) and a
/// `tiny` run on it with the small encoder ([`train_image_run`]), made once per test process.
struct ImageRun {
    dataset: PathBuf,
    run: PathBuf,
    /// What `train --json` printed.
    trained: serde_json::Value,
}

fn image_run() -> &'static ImageRun {
    static RUN: std::sync::OnceLock<ImageRun> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let dir = crate::common::shared_folder("image-run");
        let dataset = vision_dataset(&dir, 6, 3);
        let run = dir.join("run");
        let trained = train_image_run(&dataset, &run, &[]);
        ImageRun {
            dataset,
            run,
            trained,
        }
    })
}

/// An image run records its camera, its encoder and its augmentation, and its checkpoint holds the
/// U-Net and the encoder.
#[test]
fn an_image_run_records_its_camera_encoder_and_weights() {
    let ImageRun { run, trained, .. } = image_run();
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("run.json")).expect("run.json"))
            .expect("run.json is JSON");
    let camera = &file["cameras"][0];
    assert_eq!(camera["name"], "observation.image");
    assert_eq!(camera["frame"], serde_json::json!([64, 64, 3]));
    assert_eq!(
        (
            &camera["encoder"]["kind"],
            &camera["encoder"]["height"],
            &camera["encoder"]["width"],
            &camera["encoder"]["features"]
        ),
        (&"small".into(), &56.into(), &56.into(), &64.into())
    );
    assert_eq!(
        file["settings"]["vision"]["augment"],
        serde_json::json!(["erase:p=0.5,scale=0.02-0.2"])
    );
    // The U-Net's condition is To x (64 features + the 2-value state).
    assert_eq!(file["model"]["global_cond_dim"], 2 * (64 + 2));
    let tensors = dpdata_train::nn::weights::Weights::load(
        &run.join("ema.safetensors"),
        &dpdata_train::training::run::RunFile::read(run)
            .and_then(|r| r.param_specs())
            .expect("specs"),
    )
    .expect("the checkpoint holds the U-Net and the encoder");
    assert!(tensors
        .iter()
        .any(|(name, _)| name == "obs_encoder.observation.image.linear.weight"));
    assert_eq!(
        tensors.count() as u64,
        trained["params"].as_u64().expect("params")
    );
}

/// An image run interrupted and resumed ends with the same weights; resuming it with other image
/// settings is refused.
#[test]
fn an_interrupted_image_run_resumes_to_the_same_weights() {
    let ImageRun { dataset, run, .. } = image_run();
    let dir = tempfile::tempdir().expect("tempdir");
    // Interrupted and resumed, the run (its frame draws included) ends with the same weights.
    let resumed = dir.path().join("resumed");
    train_image_run(dataset, &resumed, &["--stop-at", "3"]);
    train_image_run(dataset, &resumed, &["--resume"]);
    for name in [
        "ema.safetensors",
        "model.safetensors",
        "optimizer.safetensors",
    ] {
        assert!(
            std::fs::read(run.join(name)).expect("a")
                == std::fs::read(resumed.join(name)).expect("b"),
            "{name} differs after resuming"
        );
    }
    let conflict = dpdata(&[
        "train",
        s(dataset),
        "--out",
        s(&resumed),
        "--encoder",
        "small",
        "--preset",
        "tiny",
        "--steps",
        "8",
        "--batch-size",
        "8",
        "--warmup",
        "2",
        "--resume",
    ]);
    let said = String::from_utf8_lossy(&conflict.stderr);
    assert!(
        !conflict.status.success() && said.contains("image settings"),
        "{said}"
    );
}

/// An image run rolled out in held-out scenes with a moving patch repeats itself; a patch of no
/// size is refused.
#[test]
fn an_image_run_evaluates_occluded_repeatably() {
    let ImageRun { run, .. } = image_run();
    // Closed loop in held-out scenes, with a moving patch: seeded, so it repeats.
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            s(run),
            "--variant",
            "vision",
            "--episodes",
            "3",
            "--json",
        ];
        args.extend_from_slice(extra);
        json(&dpdata_ok(&args))["evaluation"]["rollouts"].clone()
    };
    let occluded = eval(&["--occlude", "patch:12:moving"]);
    assert_eq!(occluded.as_array().map(Vec::len), Some(3));
    assert_eq!(occluded, eval(&["--occlude", "patch:12:moving"]));
    let bad = dpdata(&["eval", s(run), "--occlude", "patch:0"]);
    let said = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && said.contains("positive patch size"),
        "{said}"
    );
}

/// An image run sampled at a dataset row (its frames found by the chunk's frame indices), and its
/// modes drawn there.
#[test]
fn an_image_run_samples_and_draws_modes_at_a_dataset_row() {
    let ImageRun { dataset, run, .. } = image_run();
    let dir = tempfile::tempdir().expect("tempdir");
    // Sampled at a dataset row (its frames found by the chunk's frame indices) ...
    let sampled = json(&dpdata_ok(&[
        "sample",
        s(run),
        "--dataset",
        s(dataset),
        "--episode",
        "1",
        "--frame",
        "4",
        "--n",
        "3",
        "--json",
    ]));
    assert_eq!(
        sampled["samples"].as_array().map(Vec::len),
        Some(3),
        "{sampled}"
    );
    let rrd = dir.path().join("modes.rrd");
    let modes = json(&dpdata_ok(&[
        "viz",
        "modes",
        s(run),
        "--dataset",
        s(dataset),
        "--episode",
        "1",
        "--frames",
        "0,4",
        "--n",
        "3",
        "--save",
        s(&rrd),
        "--json",
    ]));
    assert!(
        rrd.is_file() && modes.to_string().contains("\"frame\":4"),
        "{modes}"
    );
}

/// An image run served: frames as base64 PNG or as raw bytes with their shape give the same
/// actions; a frame of the wrong size and a request without the camera are answered with errors.
#[test]
fn an_image_run_serves_png_and_raw_frames() {
    let ImageRun { run, .. } = image_run();
    let scene = SampleTask::vision_scene(11);
    let pixels = scene.render([0.5, 0.12]);
    let png = dpdata_media::images::encode_png(&pixels, 64, 64, 3).expect("png");
    let b64 = |bytes: &[u8]| base64::engine::general_purpose::STANDARD.encode(bytes);
    let step = |image: serde_json::Value| serde_json::json!({ "observation.state": [0.5, 0.12], "observation.image": image });
    let requests = [
        serde_json::json!({ "id": 1, "seed": 5, "observation": [step(serde_json::json!({ "png": b64(&png) }))] }),
        serde_json::json!({ "id": 2, "seed": 5, "observation": [step(serde_json::json!({ "shape": [64, 64, 3], "bytes": b64(&pixels) }))] }),
        serde_json::json!({ "id": 3, "observation": [step(serde_json::json!({ "shape": [32, 32, 3], "bytes": b64(&pixels[..32 * 32 * 3]) }))] }),
        serde_json::json!({ "id": 4, "obs": [[0.5, 0.12]] }),
    ];
    let input: String = requests.iter().map(|r| format!("{r}\n")).collect();
    let replies = crate::common::serve_replies(&[s(run)], &[input.as_bytes()]);
    assert_eq!(replies.len(), 4);
    assert_eq!(
        replies[0]["actions"].as_array().map(Vec::len),
        Some(8),
        "{}",
        replies[0]
    );
    assert_eq!(
        replies[0]["actions"], replies[1]["actions"],
        "the same frame either way"
    );
    let error = |i: usize| replies[i]["error"].as_str().unwrap_or_default().to_string();
    assert!(
        error(2).contains("32x32x3") && error(2).contains("64x64x3"),
        "{}",
        error(2)
    );
    assert!(error(3).contains("cameras"), "{}", error(3));
}

/// An image run on Push-T's camera (presets/pusht-image.toml) evaluated in gym-pusht, whose
/// observation render is the camera the dataset recorded (same state, same picture).
#[test]
fn pusht_image_runs_see_gym_pushts_render_of_the_recorded_camera() {
    let test = "pusht_image_runs_see_gym_pushts_render_of_the_recorded_camera";
    let Some(fixtures) = crate::common::fixtures(test) else {
        return;
    };
    let Some(python) = crate::common::python(test, &["gym_pusht"]) else {
        return;
    };
    let zarr = fixtures.join("pusht/pusht_cchi_v7_replay.zarr");
    let rendered = json(&crate::common::run_python(
        &python,
        "pusht_direct.py",
        &["render", s(&zarr), "10"],
    ));
    let diffs: Vec<f64> = serde_json::from_value(rendered["mean_abs_diff"].clone()).expect("diffs");
    println!("gym-pusht's render vs the recorded camera, first frames of episodes 0-9: mean |difference| {diffs:.3?} (0-255)");
    assert!(
        diffs.len() == 10 && diffs.iter().all(|d| *d < 1.0),
        "{diffs:?}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = dir.path().join("pusht");
    ingest_json(
        &zarr,
        Some(&crate::common::root().join("presets/pusht-image.toml")),
        &dataset,
    );
    let run = dir.path().join("run");
    train_image_run(&dataset, &run, &[]);
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("run.json")).expect("run.json"))
            .expect("JSON");
    assert_eq!(file["cameras"][0]["frame"], serde_json::json!([96, 96, 3]));
    assert_eq!(file["cameras"][0]["encoder"]["height"], 84, "7/8 of 96");
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            s(&run),
            "--env",
            "pusht",
            "--episodes",
            "2",
            "--seed",
            "100000",
            "--json",
        ];
        args.extend_from_slice(extra);
        json(&dpdata_ok(&args))["evaluation"].clone()
    };
    let occluded = eval(&["--occlude", "patch:10:moving"]);
    assert_eq!(occluded["rollouts"].as_array().map(Vec::len), Some(2));
    assert_eq!(occluded, eval(&["--occlude", "patch:10:moving"]), "seeded");
}
