//! LeRobot video features read through FFmpeg: datasets whose camera PyAV wrote as mp4 (lossless
//! H.264 RGB, and AV1 with LeRobot's encoder settings, several episodes per file, a non-zero
//! `from_timestamp`) ingest with every frame equal to PyAV's decode at the same time; a frame off
//! its time, a missing file and a damaged one are errors that name them; the real G1 dataset's AV1
//! camera decodes as PyAV decodes it.

use sha2::{Digest, Sha256};

use dpdata_media::images::decode;
use dpdata_media::video::{Decoder, FrameStream};
use dpdata_schemas::lerobot::LeRobotDataset;

use crate::common::{
    dpdata, fixtures, ingest_json, json, make_input, python, run_python, s, state_and_action_config,
};

const FRONT: &str = "observation.images.front";

/// Ingests the input of `kind` and checks, with PyAV, every frame of the video camera.
fn video_matches_pyav(kind: &str) -> serde_json::Value {
    let Some(python) = python(kind, &["datasets", "pyarrow"]) else {
        return serde_json::Value::Null;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, kind, dir.path());
    let out = dir.path().join("out");
    let report = ingest_json(&input, None, &out);
    assert_eq!(report["frames"], 70);
    let warnings = report["inputs"][0]["warnings"].to_string();
    assert!(!warnings.contains(FRONT), "the camera is read: {warnings}");
    let check = json(&run_python(
        &python,
        "check_dataset.py",
        &[s(&out), s(&input)],
    ));
    assert_eq!(check["checked"][FRONT], "video");
    assert_eq!(check["datasets_features"][FRONT], "Image");
    let video = check["videos"][FRONT].clone();
    assert_eq!(video["frames"], 70, "{video}");
    video
}

#[test]
fn lossless_h264_camera_ingests_with_every_frame_equal_to_pyav() {
    let video = video_matches_pyav("lerobot-v30");
    if video.is_null() {
        return;
    }
    assert_eq!(video["max_abs_diff"], 0, "{video}");
}

#[test]
fn inspect_shows_the_video_streams_files_and_episode_ranges() {
    let Some(python) = python("inspect_shows_the_video_streams", &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, "lerobot-v30", dir.path());
    let report = json(&crate::common::dpdata_ok(&["inspect", s(&input), "--json"]));
    let video = &report["videos"][0];
    assert_eq!(video["feature"], FRONT);
    assert_eq!(video["codec"], "h264");
    assert_eq!(
        (video["width"].as_u64(), video["height"].as_u64()),
        (Some(6), Some(8))
    );
    assert_eq!(video["fps"], 15.0);
    let files = video["files"].as_array().expect("files");
    assert_eq!(files.len(), 2);
    assert!((files[0]["duration_s"].as_f64().expect("duration") - 40.0 / 15.0).abs() < 1e-3);
    let episodes = video["episodes"].as_array().expect("episodes");
    assert_eq!(episodes.len(), 3);
    assert!((episodes[1]["from_s"].as_f64().expect("from") - 23.0 / 15.0).abs() < 1e-9);
    assert_eq!(
        episodes[2]["file"],
        format!("videos/{FRONT}/chunk-000/file-001.mp4")
    );
    assert_eq!(episodes[2]["exists"], true);
    // H.264 is not decoded in the process: FFmpeg reads it.
    assert_eq!(video["decoder"], "ffmpeg (codec avc1)");
    let text = crate::common::dpdata_ok(&["inspect", s(&input)]);
    assert!(text.contains("h264 gbrp 6x8 15.000 fps, 2 files"), "{text}");
    assert!(text.contains("decoded by ffmpeg (codec avc1)"), "{text}");
}

/// Every frame of `file` from the key frame before `start_s`, by `decoder`: times and pixels.
fn decode_all(
    decoder: Decoder,
    file: &std::path::Path,
    start_s: f64,
    size: (u32, u32),
) -> Vec<(f64, Vec<u8>)> {
    let mut stream = FrameStream::open_with(decoder, file, start_s, size.0, size.1).expect("open");
    assert_eq!(stream.decoder(), decoder);
    let mut frames = Vec::new();
    while let Some(frame) = stream.next_frame().expect("decode") {
        frames.push(frame);
    }
    frames
}

/// libdav1d in the process and `ffmpeg` give `file`'s frames from each of `starts` at the same
/// times with the same pixels; the number of frames compared.
fn in_process_equals_ffmpeg(file: &std::path::Path, size: (u32, u32), starts: &[f64]) -> usize {
    let mut compared = 0;
    for &start in starts {
        let ours = decode_all(Decoder::Dav1d, file, start, size);
        let theirs = decode_all(Decoder::Ffmpeg, file, start, size);
        // Both begin at a key frame at or before `start`; from `start` on they must agree.
        let from = |frames: &[(f64, Vec<u8>)]| frames.iter().position(|(t, _)| *t >= start - 1e-9);
        let (ours, theirs) = (
            &ours[from(&ours).expect("ours")..],
            &theirs[from(&theirs).expect("ffmpeg's")..],
        );
        assert_eq!(
            ours.len(),
            theirs.len(),
            "{} from {start} s",
            file.display()
        );
        for ((t, pixels), (their_t, their_pixels)) in ours.iter().zip(theirs) {
            assert_eq!(t, their_t, "{}: frame times", file.display());
            let (max, sum) = pixels
                .iter()
                .zip(their_pixels)
                .fold((0u8, 0u64), |(m, s), (a, b)| {
                    (m.max(a.abs_diff(*b)), s + u64::from(a.abs_diff(*b)))
                });
            assert_eq!(
                (max, sum),
                (0, 0),
                "{} at {t} s: largest difference {max}, mean {}",
                file.display(),
                sum as f64 / pixels.len() as f64
            );
        }
        compared += ours.len();
    }
    compared
}

/// AV1 is decoded in the process by libdav1d with the frames, times and pixels of `ffmpeg`
/// (whose RGB conversion it reproduces): the real G1 camera (640x480) and PyAV's AV1 with
/// LeRobot's settings (64x64, two episodes in one file), from the start and after a seek. A
/// damaged sample is an error naming the file; `DPDATA_VIDEO_DECODER=ffmpeg` turns it off.
#[test]
fn av1_decodes_in_process_with_the_frames_of_ffmpeg() {
    let Some(python) = python("av1_decodes_in_process", &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, "lerobot-v30-av1", dir.path());
    let file = input.join(format!("videos/{FRONT}/chunk-000/file-000.mp4"));
    let compared = in_process_equals_ffmpeg(&file, (64, 64), &[0.0, 23.0 / 15.0]);
    println!("AV1 64x64: {compared} frames equal");
    assert!(compared >= 40, "{compared}");

    let report = json(&crate::common::dpdata_ok(&["inspect", s(&input), "--json"]));
    let decoder = report["videos"][0]["decoder"].as_str().expect("decoder");
    assert!(decoder.starts_with("libdav1d 1."), "{decoder}");
    let off = std::process::Command::new(env!("CARGO_BIN_EXE_dpdata"))
        .args(["inspect", s(&input), "--json"])
        .env("DPDATA_VIDEO_DECODER", "ffmpeg")
        .output()
        .expect("inspect");
    let report = json(&String::from_utf8_lossy(&off.stdout));
    assert_eq!(
        report["videos"][0]["decoder"],
        "ffmpeg (DPDATA_VIDEO_DECODER=ffmpeg)"
    );

    // Bytes inside the coded frames overwritten: libdav1d refuses them, naming the file.
    let damaged = dir.path().join("damaged.mp4");
    let mut bytes = std::fs::read(&file).expect("video");
    let middle = bytes.len() / 2;
    bytes[middle - 200..middle + 200].fill(0x5a);
    std::fs::write(&damaged, &bytes).expect("write");
    let mut stream = FrameStream::open_with(Decoder::Dav1d, &damaged, 0.0, 64, 64).expect("open");
    let error = std::iter::from_fn(|| stream.next_frame().transpose())
        .find_map(Result::err)
        .expect("a damaged frame is an error");
    assert!(
        error.to_string().contains("damaged.mp4") && error.to_string().contains("libdav1d"),
        "{error}"
    );

    if let Some(fixtures) = fixtures("av1_decodes_in_process (G1)") {
        let camera = fixtures.join("lerobot/g1-v2.1/videos/chunk-000/observation.images.cam_high");
        let compared =
            in_process_equals_ffmpeg(&camera.join("episode_000001.mp4"), (640, 480), &[0.0, 5.0]);
        println!("G1 640x480: {compared} frames equal");
        assert!(compared >= 393 + 240, "{compared}");
    }
}

#[test]
fn av1_camera_ingests_as_pyav_decodes_it() {
    let video = video_matches_pyav("lerobot-v30-av1");
    if video.is_null() {
        return;
    }
    // AV1 decoding is exact by the spec: FFmpeg's dav1d and PyAV's agree to the bit.
    println!(
        "AV1 64x64 camera, 70 frames: largest difference from PyAV {}, PSNR {}",
        video["max_abs_diff"],
        video["min_psnr_db"]
            .as_f64()
            .map_or("infinite (identical)".into(), |p| format!("{p:.1} dB"))
    );
    assert_eq!(video["max_abs_diff"], 0, "{video}");
}

#[test]
fn a_frame_off_its_time_names_the_episode_frame_and_nearest_time() {
    let Some(python) = python("a_frame_off_its_time", &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, "lerobot-v30-late-video", dir.path());
    let out = dir.path().join("out");
    let failed = dpdata(&["ingest", s(&input), "--out", s(&out)]);
    assert!(!failed.status.success());
    let error = String::from_utf8_lossy(&failed.stderr);
    // Episode 1 starts at 23/15 s; its row says 0.01 s later.
    assert!(
        error.contains("file-000.mp4")
            && error.contains(&format!("episode 1 of `{FRONT}`, frame 0"))
            && error.contains("1.543333 s")
            && error.contains("nearest decoded frame is at 1.533333 s"),
        "{error}"
    );
    assert!(!out.exists(), "nothing is left behind");
    // A wider tolerance takes the frames (LeRobot's tolerance_s).
    let config = dir.path().join("tolerant.toml");
    std::fs::write(&config, "video_tolerance_s = 0.02\n").expect("config");
    let report = ingest_json(&input, Some(&config), &out);
    assert_eq!(report["frames"], 70);
}

#[test]
fn a_missing_or_damaged_video_file_is_an_error_naming_it() {
    let Some(python) = python("a_missing_or_damaged_video_file", &["pyarrow"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let input = make_input(&python, "lerobot-v30", dir.path());
    let file = input.join(format!("videos/{FRONT}/chunk-000/file-001.mp4"));
    let bytes = std::fs::read(&file).expect("video");
    let out = dir.path().join("out");
    for (what, content) in [
        ("missing", None),
        ("truncated", Some(bytes[..bytes.len() / 3].to_vec())),
        ("garbage", Some(vec![0x5a; 4096])),
    ] {
        match &content {
            None => std::fs::remove_file(&file).expect("remove"),
            Some(content) => std::fs::write(&file, content).expect("write"),
        }
        let failed = dpdata(&["ingest", s(&input), "--out", s(&out)]);
        let error = String::from_utf8_lossy(&failed.stderr);
        assert!(!failed.status.success(), "{what}: {error}");
        assert!(
            error.contains("file-001.mp4") && !error.contains("panicked"),
            "{what}: {error}"
        );
        assert!(!out.exists(), "{what}: nothing is left behind");
    }
    // Without the camera in the mapping, the video is not decoded at all.
    let config = state_and_action_config(dir.path());
    let report = ingest_json(&input, Some(&config), &out);
    assert_eq!(report["frames"], 70);
}

#[test]
fn real_g1_av1_camera_decodes_as_pyav_decodes_it() {
    let (Some(fixtures), Some(python)) = (
        fixtures("real_g1_av1_camera"),
        python("real_g1_av1_camera", &["av"]),
    ) else {
        return;
    };
    let root = fixtures.join("lerobot/g1-v2.1");
    let dataset = LeRobotDataset::open(&root).expect("open g1");
    let camera = "observation.images.cam_high";
    assert_eq!(dataset.videos, [camera]);
    let camera_only = dataset.with_features(&[camera.to_string()]);
    // Episode 1 (episode 0's video is not in the fixture).
    let mut frames = Vec::new();
    camera_only
        .read_episode_range(1..2, 0, |episode| -> dpdata_schemas::Result<()> {
            if let dpdata_schemas::Column::Image(pngs) = &episode.columns[0] {
                frames = pngs.clone();
            }
            Ok(())
        })
        .expect("read episode 1");
    assert_eq!(frames.len(), dataset.episodes[1].length);
    let picks = [0, 1, frames.len() / 2, frames.len() - 1];
    let times: Vec<String> = picks
        .iter()
        .map(|i| format!("{}", *i as f64 / 30.0))
        .collect();
    let file = &dataset.episodes[1].videos[0].file;
    let mut args = vec![s(file)];
    args.extend(times.iter().map(String::as_str));
    let theirs = json(&run_python(&python, "video_frames.py", &args));
    for (k, &i) in picks.iter().enumerate() {
        let frame = decode(&frames[i], "g1 frame").expect("png");
        assert_eq!((frame.width, frame.height), (640, 480));
        assert_eq!(
            dpdata_schemas::config::hex(&Sha256::digest(&frame.pixels)),
            theirs[k]["sha256"].as_str().expect("sha"),
            "frame {i} of episode 1"
        );
    }
    // Episode 0's file is missing: the error names it.
    let error = camera_only
        .read_episode_range(0..1, 0, |_| -> dpdata_schemas::Result<()> { Ok(()) })
        .expect_err("episode 0 has no video");
    assert!(error.to_string().contains("episode_000000.mp4"), "{error}");
}

/// The sample task's config with its camera stored as video (`extra` appended to `[output.video]`).
fn video_config(dir: &std::path::Path, extra: &str) -> std::path::PathBuf {
    let preset =
        std::fs::read_to_string(crate::common::root().join("presets/sample.toml")).expect("preset");
    let config = dir.join(format!("video{}.toml", extra.len()));
    std::fs::write(
        &config,
        format!("{preset}\n[output]\nimages = \"video\"\n\n[output.video]\n{extra}\n"),
    )
    .expect("config");
    config
}

#[test]
fn our_video_output_decodes_in_pyav_at_every_frame_time_and_reruns_to_the_same_bytes() {
    let Some(python) = python(
        "our_video_output_decodes_in_pyav",
        &["av", "datasets", "pyarrow"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = dir.path().join("logs");
    crate::common::dpdata_ok(&["sample-data", "--out", s(&logs), "--episodes", "6"]);
    let preset = crate::common::root().join("presets/sample.toml");
    let png = dir.path().join("png");
    ingest_json(&logs, Some(&preset), &png);
    let config = video_config(dir.path(), "");
    let video = dir.path().join("video");
    let report = ingest_json(&logs, Some(&config), &video);
    let frames = report["frames"].as_u64().expect("frames");
    let check = json(&run_python(
        &python,
        "check_video_output.py",
        &[s(&video), s(&png)],
    ));
    let camera = &check["cameras"]["observation.image"];
    assert_eq!(camera["frames"].as_u64(), Some(frames), "{check}");
    assert_eq!(camera["files"], 1, "six short episodes share one file");
    assert_eq!(camera["boundaries"], 5, "{check}");
    assert_eq!(camera["codec"], "av1");
    let psnr = camera["min_psnr_db"].as_f64().expect("lossy");
    println!("AV1 (libsvtav1, crf 30, g 2) 64x64: lowest PSNR against the PNG frames {psnr:.1} dB");
    assert!(psnr > 25.0, "{check}");
    assert_eq!(check["rows"].as_u64(), Some(frames));
    // No camera column in the data parquet; our reader decodes the video back.
    let ours = LeRobotDataset::open(&video).expect("open");
    assert_eq!(ours.videos, ["observation.image"]);
    let mut read = 0;
    ours.read_episodes(0, |episode| -> dpdata_schemas::Result<()> {
        if let dpdata_schemas::Column::Image(pngs) = &episode.columns[1] {
            read += pngs.len();
            let frame = decode(&pngs[0], "frame").expect("png");
            assert_eq!((frame.width, frame.height, frame.channels), (64, 64, 3));
        }
        Ok(())
    })
    .expect("read back");
    assert_eq!(read as u64, frames);
    // The same input and config write the same bytes, videos included.
    let again = dir.path().join("again");
    ingest_json(&logs, Some(&config), &again);
    assert!(crate::common::tree_bytes(&video) == crate::common::tree_bytes(&again));
    // With a size limit of 0 MB every episode gets a file of its own, from 0 s.
    let small = video_config(dir.path(), "file_size_mb = 0");
    let split = dir.path().join("split");
    ingest_json(&logs, Some(&small), &split);
    let check = json(&run_python(
        &python,
        "check_video_output.py",
        &[s(&split), s(&png)],
    ));
    assert_eq!(check["cameras"]["observation.image"]["files"], 6, "{check}");
    assert_eq!(check["cameras"]["observation.image"]["boundaries"], 0);
}
