//! `dpdata augment` end to end: the sample task mirrored and validated in its simulator (modes 75/25 ->
//! 50/50), erased copies, determinism, bad configs refused before anything is written, and Push-T
//! mirrored across x + y = 512 and replayed in gym-pusht.

use std::path::{Path, PathBuf};

use dpdata_media::images::decode;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use dpdata_schemas::{Column, Episode};

use crate::common::{
    dpdata, dpdata_ok, fixtures, ingest_json, json, pusht_dataset, python, root, run_python, s,
    sample_dataset, tree_bytes,
};

/// `dpdata augment DATASET --out OUT --config CONFIG [extra...] --json`, insisting on success.
pub fn augment_json(
    dataset: &Path,
    out: &Path,
    config: &Path,
    extra: &[&str],
) -> serde_json::Value {
    let mut args = vec![
        "augment",
        s(dataset),
        "--out",
        s(out),
        "--config",
        s(config),
    ];
    args.extend_from_slice(extra);
    args.push("--json");
    json(&dpdata_ok(&args))
}

fn episodes(dataset: &Path) -> Vec<Episode> {
    let data = LeRobotDataset::open(dataset).expect("open");
    let mut all = Vec::new();
    data.read_episodes(0, |e| -> dpdata_schemas::Result<()> {
        all.push(e);
        Ok(())
    })
    .expect("read");
    all
}

fn vector(episode: &Episode, index: usize) -> &[f32] {
    match &episode.columns[index] {
        Column::Vector(v) => v,
        Column::Image(_) => panic!("feature {index} is an image"),
    }
}

fn frames(episode: &Episode, index: usize) -> &[Vec<u8>] {
    match &episode.columns[index] {
        Column::Image(f) => f,
        Column::Vector(_) => panic!("feature {index} is a vector"),
    }
}

/// The sample dataset mirrored by `presets/sample-mirror.toml` with the sample task's validator,
/// shared by the tests below (made once per test process).
pub(crate) struct Mirrored {
    /// The source dataset.
    pub(crate) dataset: PathBuf,
    /// The mirrored one.
    pub(crate) out: PathBuf,
    /// What `augment --json` printed.
    pub(crate) report: serde_json::Value,
}

/// The shared [`Mirrored`] set.
pub(crate) fn mirrored() -> &'static Mirrored {
    static MIRRORED: std::sync::OnceLock<Mirrored> = std::sync::OnceLock::new();
    MIRRORED.get_or_init(|| {
        let dir = crate::common::shared_folder("sample-mirrored");
        let dataset = sample_dataset(&dir);
        let out = dir.join("mirrored");
        let preset = root().join("presets/sample-mirror.toml");
        let report = augment_json(&dataset, &out, &preset, &["--validate", "sample-task"]);
        Mirrored {
            dataset,
            out,
            report,
        }
    })
}

/// The sample task's mirror turns the 3:1 set into 1:1, every mirror validated in the simulator.
#[test]
fn sample_task_mirror_balances_the_modes_and_every_mirror_is_validated() {
    let Mirrored { report, .. } = mirrored();
    let step = &report["steps"][0];
    println!(
        "sample task mirror: {} new, {} validated; involution error {}; modes {} -> {}",
        step["produced"],
        step["validated"],
        step["involution_error"],
        report["modes"]["before"],
        report["modes"]["after"]
    );
    assert_eq!(
        (step["selected"].as_u64(), step["produced"].as_u64()),
        (Some(40), Some(40))
    );
    assert_eq!(
        (step["validated"].as_u64(), step["failed"].as_u64()),
        (Some(40), Some(0))
    );
    assert!(step["involution_error"].as_f64().expect("measured") < 1e-9);
    assert_eq!(report["episodes"], 80);
    let before: Vec<f64> =
        serde_json::from_value(report["modes"]["before"].clone()).expect("shares");
    let after: Vec<f64> = serde_json::from_value(report["modes"]["after"].clone()).expect("shares");
    assert_eq!(before, vec![0.75, 0.25]);
    assert_eq!(after, vec![0.5, 0.5]);
    assert!((report["modes"]["entropy_after"].as_f64().expect("entropy") - 1.0).abs() < 1e-12);
}

/// The mirrored episodes: x -> 1 - x for states and targets, images flipped, lineage recorded,
/// stats recomputed.
#[test]
fn mirrored_episodes_reflect_states_and_images_and_record_their_lineage() {
    let Mirrored { dataset, out, .. } = mirrored();
    let source = episodes(dataset);
    let mirrored = episodes(out);
    assert_eq!(mirrored.len(), 80);
    let data = LeRobotDataset::open(out).expect("open");
    let (state, image) = (
        data.spec.feature_index("observation.state").expect("state"),
        data.spec.feature_index("observation.image").expect("image"),
    );
    for (parent, child) in source.iter().zip(&mirrored[40..]) {
        assert_eq!(parent.length, child.length);
        for (p, c) in vector(parent, state)
            .chunks(2)
            .zip(vector(child, state).chunks(2))
        {
            assert!(
                (c[0] - (1.0 - p[0])).abs() < 1e-6 && c[1] == p[1],
                "{p:?} -> {c:?}"
            );
        }
        let (p, c) = (
            decode(&frames(parent, image)[0], "parent").expect("png"),
            decode(&frames(child, image)[0], "child").expect("png"),
        );
        let n = p.width as usize;
        for row in 0..p.height as usize {
            for col in 0..n {
                let (a, b) = ((row * n + col) * 3, (row * n + n - 1 - col) * 3);
                assert_eq!(p.pixels[a..a + 3], c.pixels[b..b + 3]);
            }
        }
    }
    let manifest = Manifest::of_dataset(out).expect("manifest");
    let lineage = manifest.lineage(41).expect("lineage");
    assert_eq!(
        (lineage.kind.as_str(), lineage.parent, lineage.validated),
        ("mirror", Some(1), Some(true))
    );
    assert_eq!(manifest.lineage(1).expect("original").kind, "original");
    assert_eq!(manifest.episodes[41].origin, manifest.episodes[1].origin);
    assert!(manifest.augment.is_some());
    // Stats are recomputed over the mirrored set, not carried over: x now spans both sides evenly.
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("meta/stats.json")).expect("stats"))
            .expect("json");
    let mean_x = stats["observation.state"]["mean"][0]
        .as_f64()
        .expect("mean");
    assert!((mean_x - 0.5).abs() < 1e-3, "mean x {mean_x}");
    let inspected = dpdata_ok(&["inspect", s(out)]);
    assert!(
        inspected
            .contains("lineage: 40 mirror (40 validated, 0 failed, 0 not checked), 40 original"),
        "{inspected}"
    );
}

/// `viz coverage` tells the originals from the mirrors and shows the modes before and after.
#[test]
fn viz_coverage_tells_the_mirrors_from_the_originals() {
    let Mirrored { out, .. } = mirrored();
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("coverage.rrd");
    let coverage = json(&dpdata_ok(&[
        "viz",
        "coverage",
        s(out),
        "--save",
        s(&rrd),
        "--json",
    ]));
    let augmented = &coverage["coverage"]["augmented"];
    assert_eq!(
        (
            augmented["originals"].as_u64(),
            augmented["by_kind"]["mirror"].as_u64()
        ),
        (Some(40), Some(40))
    );
    assert_eq!(augmented["shares_before"], serde_json::json!([0.75, 0.25]));
    let shares: Vec<f64> = coverage["coverage"]["modes"]
        .as_array()
        .expect("modes")
        .iter()
        .map(|m| m["share"].as_f64().expect("share"))
        .collect();
    assert_eq!(shares, vec![0.5, 0.5]);
}

/// LeRobot's reader (HF `datasets`) takes the mirrored dataset.
#[test]
fn the_mirrored_dataset_reads_in_lerobots_reader() {
    let Some(python) = python(
        "the_mirrored_dataset_reads_in_lerobots_reader",
        &["datasets", "pyarrow"],
    ) else {
        return;
    };
    let Mirrored { out, .. } = mirrored();
    run_python(&python, "check_dataset.py", &[s(out), s(out)]);
}

fn erase_config(dir: &Path) -> PathBuf {
    let config = dir.join("erase.toml");
    std::fs::write(
        &config,
        "seed = 7\n[[steps]]\nkind = \"erase\"\nepisodes = \"0-3\"\ncopies = 2\np = 0.5\nscale = [0.005, 0.05]\nratio = [0.5, 2.0]\nvalue = [255, 0, 255]\n",
    )
    .expect("write");
    config
}

#[test]
fn erased_copies_change_only_a_box_per_image_and_are_byte_identical_per_seed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let config = erase_config(dir.path());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let report = augment_json(&dataset, &a, &config, &[]);
    augment_json(&dataset, &b, &config, &[]);
    assert_eq!(
        tree_bytes(&a),
        tree_bytes(&b),
        "the same seed gives the same bytes"
    );
    let step = &report["steps"][0];
    assert_eq!(
        (step["produced"].as_u64(), report["episodes"].as_u64()),
        (Some(8), Some(48))
    );
    let erase = &step["erase"];
    let (images, erased) = (
        erase["images"].as_u64().expect("n"),
        erase["erased"].as_u64().expect("n"),
    );
    let histogram: Vec<u64> =
        serde_json::from_value(erase["area_histogram"].clone()).expect("bins");
    assert_eq!(histogram.iter().sum::<u64>(), erased);
    let share = erased as f64 / images as f64;
    let se = (0.25 / images as f64).sqrt();
    assert!((share - 0.5).abs() < 3.0 * se, "share {share} of {images}");

    let source = episodes(&dataset);
    let out = episodes(&a);
    let image = LeRobotDataset::open(&a)
        .expect("open")
        .spec
        .feature_index("observation.image")
        .expect("image");
    let mut boxes = 0;
    for (k, child) in out[40..].iter().enumerate() {
        let parent = &source[k / 2];
        assert_eq!(child.columns[0], parent.columns[0], "vectors are kept");
        for (p, c) in frames(parent, image).iter().zip(frames(child, image)) {
            let (p, c) = (decode(p, "p").expect("png"), decode(c, "c").expect("png"));
            let changed: Vec<usize> = (0..p.pixels.len() / 3)
                .filter(|i| p.pixels[i * 3..i * 3 + 3] != c.pixels[i * 3..i * 3 + 3])
                .collect();
            if changed.is_empty() {
                continue;
            }
            boxes += 1;
            let w = p.width as usize;
            let (rows, cols): (Vec<usize>, Vec<usize>) =
                changed.iter().map(|i| (i / w, i % w)).unzip();
            let (r0, r1) = (
                *rows.iter().min().expect("r"),
                *rows.iter().max().expect("r"),
            );
            let (c0, c1) = (
                *cols.iter().min().expect("c"),
                *cols.iter().max().expect("c"),
            );
            let area = ((r1 - r0 + 1) * (c1 - c0 + 1)) as f64 / (p.pixels.len() / 3) as f64;
            assert!(
                area <= 0.05 * 1.25,
                "changed pixels span {area} of the image"
            );
            for row in r0..=r1 {
                for col in c0..=c1 {
                    let i = (row * w + col) * 3;
                    assert!(
                        c.pixels[i..i + 3] == [255, 0, 255] || p.pixels[i..i + 3] == [255, 0, 255]
                    );
                }
            }
        }
    }
    assert!(boxes as u64 <= erased && boxes > 0);
    let manifest = Manifest::of_dataset(&a).expect("manifest");
    let lineage = manifest.lineage(41).expect("lineage");
    assert_eq!(
        (lineage.kind.as_str(), lineage.parent, lineage.validated),
        ("erase", Some(0), None)
    );
    assert!(lineage.seed.is_some());
}

/// `dpdata augment` with `config`, expecting failure: the message, after checking nothing was written.
fn refused(
    dataset: &Path,
    dir: &Path,
    config: &str,
    extra: &[&str],
    env: &[(&str, &str)],
) -> String {
    let file = dir.join("bad.toml");
    std::fs::write(&file, config).expect("write");
    let out = dir.join("never");
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_dpdata"));
    command.args([
        "augment",
        s(dataset),
        "--out",
        s(&out),
        "--config",
        s(&file),
    ]);
    command.args(extra);
    for (k, v) in env {
        command.env(k, v);
    }
    let output = command.output().expect("run");
    assert_eq!(output.status.code(), Some(1), "{config}");
    assert!(!out.exists(), "nothing is written");
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".never"))
        .collect();
    assert!(leftovers.is_empty(), "no staging folder is left");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn bad_steps_name_the_step_key_and_fix_and_write_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    const MIRROR: &str =
        "[[steps]]\nkind = \"mirror\"\nplane = { normal = [1, 0], offset = 0.5 }\n";
    let err = refused(&dataset, dir.path(), &format!("{MIRROR}points = [{{ feature = \"observation.pose\", dims = [0, 1] }}]\nimages = {{ \"observation.image\" = \"flip_h\" }}\n"), &[], &[]);
    assert!(err.contains("steps[0] (mirror), key `points[0].feature`: the dataset has no feature `observation.pose`"), "{err}");
    let err = refused(&dataset, dir.path(), &format!("{MIRROR}points = [{{ feature = \"observation.state\", dims = [1, 2] }}]\nimages = {{ \"observation.image\" = \"flip_h\" }}\n"), &[], &[]);
    assert!(
        err.contains("dim 2 is past the end of `observation.state`"),
        "{err}"
    );
    let err = refused(
        &dataset,
        dir.path(),
        &format!("{MIRROR}points = [{{ feature = \"observation.state\", dims = [0, 1] }}]\n"),
        &[],
        &[],
    );
    assert!(
        err.contains("images.\"observation.image\"") && err.contains("this camera has no map"),
        "{err}"
    );
    let err = refused(
        &dataset,
        dir.path(),
        "[[steps]]\nkind = \"rotate\"\n",
        &[],
        &[],
    );
    assert!(
        err.contains("steps[0].kind") && err.contains("unknown step kind `rotate`"),
        "{err}"
    );
    let err = refused(
        &dataset,
        dir.path(),
        "[[steps]]\nkind = \"erase\"\nepisodes = \"38-45\"\n",
        &[],
        &[],
    );
    assert!(
        err.contains("steps[0] (erase), key `episodes`") && err.contains("has no episode 40"),
        "{err}"
    );
}

/// `--validate pusht` with a Python that lacks gym-pusht says which package to install.
#[test]
fn validating_in_pusht_without_gym_pusht_names_the_package() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let bare = tempfile::tempdir().expect("venv dir");
    let venv = bare.path().join("venv");
    let made = std::process::Command::new("python3")
        .args(["-m", "venv", s(&venv)])
        .output();
    if made.is_ok_and(|o| o.status.success()) {
        let bare_python = venv.join("bin/python");
        let err = refused(
            &dataset,
            dir.path(),
            &std::fs::read_to_string(root().join("presets/sample-mirror.toml")).expect("preset"),
            &["--validate", "pusht"],
            &[("DPDATA_PYTHON", s(&bare_python))],
        );
        assert!(
            err.contains("--validate pusht") && err.contains("gym-pusht==0.1.8"),
            "{err}"
        );
    }
}

/// An erase step on a dataset without a camera is refused, naming the step.
#[test]
fn erasing_a_dataset_without_a_camera_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The sample logs, which sample_dataset puts beside its dataset.
    sample_dataset(dir.path());
    let logs = dir.path().join("logs");
    let no_camera = dir.path().join("no-camera.toml");
    let preset = std::fs::read_to_string(root().join("presets/sample.toml")).expect("preset");
    let cut = preset
        .find("[features.\"observation.image\"]")
        .expect("image table");
    let rest = &preset[cut..];
    let chunks = rest.find("[chunks]").expect("chunks");
    std::fs::write(&no_camera, format!("{}{}", &preset[..cut], &rest[chunks..])).expect("write");
    let vectors = dir.path().join("vectors");
    ingest_json(&logs, Some(&no_camera), &vectors);
    let err = refused(
        &vectors,
        dir.path(),
        "[[steps]]\nkind = \"erase\"\n",
        &[],
        &[],
    );
    assert!(
        err.contains("steps[0] (erase)") && err.contains("no image feature"),
        "{err}"
    );
}

/// An augment never writes over its source.
#[test]
fn an_augment_into_its_own_source_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let same = dpdata(&[
        "augment",
        s(&dataset),
        "--out",
        s(&dataset),
        "--config",
        s(&root().join("presets/sample-mirror.toml")),
        "--overwrite",
    ]);
    assert_eq!(same.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&same.stderr).contains("never edits its source"));
}

#[test]
fn config_show_and_check_know_augment_files() {
    let preset = root().join("presets/pusht-mirror.toml");
    let shown = dpdata_ok(&["config", "show", s(&preset)]);
    assert!(
        shown.contains("anti_transpose") && shown.contains("symmetry_axis"),
        "{shown}"
    );
    let checked = json(&dpdata_ok(&["config", "check", s(&preset), "--json"]));
    assert_eq!(checked["kind"], "augment");
    let defaults = dpdata_ok(&["config", "show", "--augment"]);
    for key in [
        "copies = 1",
        "p = 0.5",
        "scale = [",
        "ratio = [",
        "value = 0",
        "[steps.plane]",
    ] {
        assert!(defaults.contains(key), "{key} in {defaults}");
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[[steps]]\nkind = \"erase\"\nscael = [0.1, 0.2]\n").expect("write");
    let out = dpdata(&["config", "check", s(&bad)]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("steps[0]") && err.contains("did you mean `scale`?"),
        "{err}"
    );
}

#[test]
fn pusht_mirrors_replay_in_gym_pusht_and_match_its_render() {
    let (Some(fixtures), Some(python)) = (
        fixtures("pusht_mirrors_replay_in_gym_pusht"),
        python(
            "pusht_mirrors_replay_in_gym_pusht",
            &["gym_pusht", "pyarrow"],
        ),
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = pusht_dataset(&fixtures, dir.path());
    let preset = std::fs::read_to_string(root().join("presets/pusht-mirror.toml")).expect("preset");
    let first_40 = preset.replace(
        "kind = \"mirror\"\n",
        "kind = \"mirror\"\nepisodes = \"0-39\"\n",
    );
    let config = dir.path().join("mirror.toml");
    std::fs::write(&config, &first_40).expect("write");
    let out = dir.path().join("mirrored");
    let report = augment_json(
        &dataset,
        &out,
        &config,
        &["--validate", "pusht", "--keep-invalid"],
    );
    let step = &report["steps"][0];
    let validated = step["validated"].as_u64().expect("count");
    println!(
        "Push-T mirror of episodes 0-39: {validated}/40 validated in gym-pusht; involution error {}; keypoint fit residual {} px; modes {} -> {}",
        step["involution_error"], step["rigid_fit_residual"], report["modes"]["before"], report["modes"]["after"]
    );
    assert!(validated >= 36, "{validated} of 40 mirrors validated");
    assert!(step["involution_error"].as_f64().expect("measured") < 1e-9);
    assert!(step["rigid_fit_residual"].as_f64().expect("measured") < 0.2);

    // The pivot rule (the block rotated about its centre of gravity (0, 45) when its pose is set) is
    // right only for states restored through gym-pusht's legacy `reset_to_state`; the data's block
    // position is the body origin, so that mirror puts the T up to 90 px off and fails replay.
    let pivoted = first_40.replace("pivot = [0.0, 0.0]", "pivot = [0.0, 45.0]");
    std::fs::write(&config, pivoted).expect("write");
    let wrong = augment_json(
        &dataset,
        &dir.path().join("pivoted"),
        &config,
        &["--validate", "pusht"],
    );
    let wrong_validated = wrong["steps"][0]["validated"].as_u64().expect("count");
    println!("the pivot-rule mirror: {wrong_validated}/40 validated");
    assert!(wrong_validated <= 10, "{wrong_validated}");
    assert_eq!(wrong["episodes"].as_u64(), Some(206 + wrong_validated));

    // The mirrored camera frames agree with gym-pusht's render of the mirrored state. Measured on
    // episodes 0-4 (frames 0 and last): the data against the render of its own states 0.04-0.16 mean
    // |difference| (0-255) and 0.01-0.14% of pixels off by more than 64; the mirrors 0.41-0.56 and
    // 0.42-0.56% (the renderer's antialiasing and resize are not symmetric across the diagonal).
    let ours: serde_json::Value = json(&run_python(
        &python,
        "check_pusht_mirror.py",
        &[s(&out), "206,207,208,209,210"],
    ));
    let theirs: serde_json::Value = json(&run_python(
        &python,
        "check_pusht_mirror.py",
        &[s(&out), "0,1,2,3,4"],
    ));
    for (m, o) in ["206", "207", "208", "209", "210"]
        .iter()
        .zip(["0", "1", "2", "3", "4"])
    {
        let (mm, om) = (
            ours[m]["mean_abs"].as_f64().expect("mean"),
            theirs[o]["mean_abs"].as_f64().expect("mean"),
        );
        let (mf, of) = (
            ours[m]["far_share"].as_f64().expect("far"),
            theirs[o]["far_share"].as_f64().expect("far"),
        );
        println!("episode {o}: render vs data mean |diff| {om:.2}, far pixels {of:.4}; its mirror {mm:.2}, {mf:.4}");
        assert!(mm < 1.0, "mirror {mm} vs original {om}");
        assert!(mf < 0.01, "mirror {mf} vs original {of}");
    }
}
