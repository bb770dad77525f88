//! Behaviour modes end to end: `dpdata modes` (k-means and a rule) on a 90/10 sample task, the
//! `balance` augment step (mirror, perturb, reweight) with every synthetic episode validated, the
//! chunk table's weights, policies trained on the balanced sets, and Push-T perturbations replayed in
//! gym-pusht.

use std::path::{Path, PathBuf};

use dpdata_schemas::chunk::table::read_chunk_rows;
use dpdata_schemas::manifest::Manifest;

use crate::augment::augment_json;
use crate::common::{
    dpdata, dpdata_ok, fixtures, ingest_json, json, pusht_dataset, python, root, run_python, s,
};
use crate::train::{single_threaded, SMALL_2000};

/// 40 sample-task demos, 90 % left (`--left-share 0.9`), ingested with `presets/sample.toml`:
/// `dir/dataset-90`, a copy of the one ingest the tests share (the test may change its copy).
fn imbalanced_dataset(dir: &Path) -> PathBuf {
    static SHARED: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let shared = SHARED.get_or_init(|| {
        let folder = crate::common::shared_folder("imbalanced-dataset");
        let logs = folder.join("logs-90");
        dpdata_ok(&["sample-data", "--out", s(&logs), "--left-share", "0.9"]);
        let out = folder.join("dataset-90");
        ingest_json(&logs, Some(&root().join("presets/sample.toml")), &out);
        out
    });
    let out = dir.join("dataset-90");
    crate::common::copy_tree(shared, &out);
    out
}

/// The demos `sample-data --left-share 0.9` sends right: where `floor(0.1 (i + 1))` steps up.
fn rights() -> Vec<usize> {
    vec![9, 19, 29, 39]
}

/// A balance config with these generators (the sample task's mirror for `mirror`). The perturbations
/// move the start by up to 0.06 without time-warp: policies trained on 4 right demos time-warped
/// 0.85-1.15 (with a mid-path bump of 0.02) reached the goal in 86 % of the rollouts, warped 0.9-1.1
/// from starts moved 0.04 in 80 %, unwarped from starts moved 0.04 in 90 %, 0.06 in 92 %.
fn balance_config(dir: &Path, name: &str, generators: &str) -> PathBuf {
    let text = format!(
        r#"seed = 0
[[steps]]
kind = "balance"
generators = [{generators}]
rule = {{ feature = "observation.state", dim = 0, at = {{ dim = 1, nearest = 0.5 }}, thresholds = [0.5], names = ["left", "right"] }}
perturb = {{ speed = [1.0, 1.0], jitter = 0.06 }}

[steps.mirror]
plane = {{ normal = [1, 0], offset = 0.5 }}
points = [
  {{ feature = "observation.state", dims = [0, 1] }},
  {{ feature = "action", dims = [0, 1] }},
]
images = {{ "observation.image" = "flip_h" }}
"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).expect("write config");
    path
}

fn balance(dataset: &Path, out: &Path, config: &Path) -> serde_json::Value {
    augment_json(dataset, out, config, &["--validate", "sample-task"])
}

fn floats(value: &serde_json::Value) -> Vec<f64> {
    value
        .as_array()
        .expect("array")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect()
}

#[test]
fn modes_find_both_ways_of_a_90_10_sample_task_by_kmeans_and_by_rule() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = imbalanced_dataset(dir.path());
    let kmeans = json(&dpdata_ok(&["modes", s(&dataset), "--json"]));
    assert_eq!(kmeans["modes"], 2, "{kmeans}");
    let labels = |report: &serde_json::Value| -> Vec<usize> {
        report["episodes"]
            .as_array()
            .expect("episodes")
            .iter()
            .map(|e| e["mode"].as_u64().expect("mode") as usize)
            .collect()
    };
    let truth: Vec<usize> = (0..40)
        .map(|i| usize::from(rights().contains(&i)))
        .collect();
    assert_eq!(
        labels(&kmeans),
        truth,
        "k-means: mode 0 is the larger, left"
    );
    assert_eq!(floats(&kmeans["shares"]), vec![0.9, 0.1]);
    let entropy = kmeans["entropy"].as_f64().expect("entropy");
    assert!(
        (entropy - 0.468_996).abs() < 1e-5,
        "H / log 2 of 0.9/0.1: {entropy}"
    );
    // The labels are in the dataset, read back with the reference reader.
    let modes_file = dataset.join("dpdata/modes.parquet");
    assert!(modes_file.is_file());
    let rule = root().join("presets/sample-modes.toml");
    let text = dpdata_ok(&["modes", s(&dataset), "--rule", s(&rule)]);
    println!("{text}");
    assert!(
        text.contains("mode 1 (right): 4 episodes, 10.0 %"),
        "{text}"
    );
    let by_rule = json(&dpdata_ok(&[
        "modes",
        s(&dataset),
        "--rule",
        s(&rule),
        "--json",
    ]));
    assert_eq!(labels(&by_rule), truth);
    assert_eq!(by_rule["names"], serde_json::json!(["left", "right"]));
    // A bad rule names the file and the key.
    let bad = dir.path().join("bad-rule.toml");
    std::fs::write(
        &bad,
        "feature = \"observation.state\"\ndim = 0\nat = { fraction = 2.0 }\nthresholds = [0.5]\n",
    )
    .expect("write");
    let out = dpdata(&["modes", s(&dataset), "--rule", s(&bad)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("bad-rule.toml") && err.contains("`at` takes"),
        "{err}"
    );
    // Any dims and a fixed count: three modes of x alone.
    let kept = json(&dpdata_ok(&[
        "modes",
        s(&dataset),
        "--dims",
        "observation.state:0",
        "--k",
        "3",
        "--json",
    ]));
    assert_eq!(kept["modes"], 3, "{kept}");
}

/// Balance by mirrors: the 90/10 set becomes 50/50, every new episode a validated mirror of a left
/// demo into the right mode; `viz coverage` shows the modes, the new episodes apart.
#[test]
fn balance_brings_a_90_10_set_to_50_50_by_validated_mirrors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = imbalanced_dataset(dir.path());
    let mirrored = dir.path().join("balanced-mirror");
    let config = balance_config(
        dir.path(),
        "mirror",
        "\"mirror\", \"perturb\", \"reweight\"",
    );
    let report = balance(&dataset, &mirrored, &config);
    let step = &report["steps"][0]["balance"];
    println!("balance with mirror: {step}");
    assert_eq!(floats(&step["before"]), vec![0.9, 0.1]);
    assert_eq!(floats(&step["after"]), vec![0.5, 0.5], "{step}");
    assert_eq!(step["generators"][0]["kept"], 32);
    assert_eq!(step["generators"][1]["kept"], 0, "mirrors filled the mode");
    assert!((step["entropy_after"].as_f64().expect("entropy") - 1.0).abs() < 1e-12);
    let manifest = Manifest::of_dataset(&mirrored).expect("manifest");
    let synthetic: Vec<_> = manifest
        .episodes
        .iter()
        .filter(|e| e.lineage.kind != "original")
        .collect();
    assert_eq!(synthetic.len(), 32);
    for e in &synthetic {
        assert_eq!(e.lineage.kind, "mirror");
        assert_eq!(
            e.lineage.validated,
            Some(true),
            "episode {}",
            e.episode_index
        );
        let parent = e.lineage.parent.expect("parent");
        assert!(
            !rights().contains(&parent),
            "a left demo mirrored into the right mode"
        );
        assert_eq!(
            e.lineage.params.as_ref().expect("params")["balance"]["mode_name"],
            "right"
        );
    }
    // The output carries its modes (36 + 36), which `viz coverage` shows, the new episodes apart.
    let rrd = dir.path().join("coverage.rrd");
    let coverage = json(&dpdata_ok(&[
        "viz",
        "coverage",
        s(&mirrored),
        "--save",
        s(&rrd),
        "--json",
    ]));
    let coverage = &coverage["coverage"];
    assert_eq!(
        coverage["labelled_by"], "dpdata/modes.parquet",
        "{coverage}"
    );
    assert_eq!(
        floats(&coverage["augmented"]["shares_before"]),
        vec![0.9, 0.1]
    );
    if let Some(python) = python("balanced_coverage_recording", &["pyarrow", "rerun"]) {
        let view = json(&run_python(&python, "check_rrd.py", &["lineage", s(&rrd)]));
        assert_eq!(
            (view["grey"].as_u64(), view["colored"].as_u64()),
            (Some(40), Some(32)),
            "{view}"
        );
        assert_eq!(floats(&view["before"]), vec![0.9, 0.1]);
        assert_eq!(floats(&view["after"]), vec![0.5, 0.5]);
    }
}

/// Balance by perturbed copies and weights: the rows drawn are within 40/60, every new episode a
/// validated perturbation of a right demo, and the chunk table's weights give each mode its share.
#[test]
fn balance_brings_a_90_10_set_within_40_60_by_perturb_and_weights() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = imbalanced_dataset(dir.path());
    let perturbed = dir.path().join("balanced-perturb");
    let config = balance_config(dir.path(), "perturb", "\"perturb\", \"reweight\"");
    let report = balance(&dataset, &perturbed, &config);
    let step = &report["steps"][0]["balance"];
    println!("balance by perturb + reweight: {step}");
    let generator = &step["generators"][0];
    let tried = generator["tried"].as_u64().expect("tried");
    let kept = generator["kept"].as_u64().expect("kept");
    println!(
        "perturb: {kept} of {tried} perturbed right demos kept ({} failed validation, {} left the mode)",
        generator["failed"], generator["mislabelled"]
    );
    let sampled = floats(&step["sampled"]);
    assert!((0.4..=0.6).contains(&sampled[1]), "rows drawn {sampled:?}");
    let manifest = Manifest::of_dataset(&perturbed).expect("manifest");
    for e in manifest
        .episodes
        .iter()
        .filter(|e| e.lineage.kind != "original")
    {
        assert_eq!(e.lineage.kind, "perturb");
        assert_eq!(e.lineage.validated, Some(true));
        assert!(rights().contains(&e.lineage.parent.expect("parent")));
    }
    // The weights in the chunk table give each mode its drawn share.
    let rows = read_chunk_rows(&perturbed.join("dpdata/chunks/file-000.parquet")).expect("rows");
    assert_eq!(rows.weight.len(), rows.len(), "a weight per row");
    let modes = json(&dpdata_ok(&[
        "modes",
        s(&perturbed),
        "--rule",
        s(&root().join("presets/sample-modes.toml")),
        "--json",
    ]));
    let mode_of: Vec<u64> = modes["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| e["mode"].as_u64().expect("mode"))
        .collect();
    let mut per_mode = [0.0f64; 2];
    for (e, w) in rows.episode_index.iter().zip(&rows.weight) {
        per_mode[mode_of[*e as usize] as usize] += f64::from(*w);
    }
    let right = per_mode[1] / (per_mode[0] + per_mode[1]);
    assert!(
        (right - sampled[1]).abs() < 1e-4,
        "weights give {right}, report {sampled:?}"
    );
}

fn train_small(dataset: &Path, run: &Path) {
    let mut args = vec!["train", s(dataset), "--out", s(run), "--json"];
    args.extend(SMALL_2000);
    single_threaded(&args);
}

/// Right samples of 64 at the task's start state, and the goal rate of 50 rollouts, both sampled
/// by DDPM-100 (diffusion_policy's sampler). By DDIM-16 the perturb-balanced run's rate depends on
/// the CPU's matrix kernels: 92 % with OpenBLAS's Haswell kernels, 84 % with its SkylakeX ones
/// (collisions in the common left mode), where DDPM-100 reaches 100 % with either (augment/NOTES.md).
fn closed_loop(run: &Path) -> (u64, f64) {
    let at_start = json(&dpdata_ok(&[
        "sample",
        s(run),
        "--obs",
        "[[0.5, 0.12]]",
        "--n",
        "64",
        "--sample-task",
        "--ddpm",
        "--json",
    ]));
    let right = at_start["sample_task"]["right"].as_u64().expect("right");
    let evaluation = single_threaded(&["eval", s(run), "--episodes", "50", "--ddpm", "--json"]);
    let rate = evaluation["evaluation"]["success_rate"]
        .as_f64()
        .expect("rate");
    (right, rate)
}

#[test]
fn policies_trained_on_balanced_sets_sample_the_rare_mode_and_reach_the_goal() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = imbalanced_dataset(dir.path());
    let mut results = Vec::new();
    for (name, generators) in [
        ("plain", ""),
        ("mirror", "\"mirror\", \"perturb\", \"reweight\""),
        ("perturb", "\"perturb\", \"reweight\""),
    ] {
        let data = if generators.is_empty() {
            dataset.clone()
        } else {
            let out = dir.path().join(format!("balanced-{name}"));
            balance(
                &dataset,
                &out,
                &balance_config(dir.path(), name, generators),
            );
            out
        };
        let run = dir.path().join(format!("run-{name}"));
        train_small(&data, &run);
        let (right, rate) = closed_loop(&run);
        println!("{name}: {right}/64 samples at the start state go right (the rare mode), {:.0}% of 50 rollouts reach the goal", rate * 100.0);
        results.push((name, right, rate));
    }
    for (name, right, rate) in &results[1..] {
        assert!(
            *right >= 20,
            "{name}: {right}/64 right (plain run: {})",
            results[0].1
        );
        assert!(*rate >= 0.9, "{name}: success {rate}");
    }
}

#[test]
fn pusht_perturbations_are_kept_only_when_gym_pusht_validates_them() {
    let (Some(fixtures), Some(_python)) = (
        fixtures("pusht_perturbations_validate_in_gym_pusht"),
        python("pusht_perturbations_validate_in_gym_pusht", &["gym_pusht"]),
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = pusht_dataset(&fixtures, dir.path());
    let config = dir.path().join("perturb.toml");
    std::fs::write(
        &config,
        "seed = 0\n[[steps]]\nkind = \"perturb\"\nepisodes = \"0-19\"\ncopies = 2\nspeed = [0.9, 1.1]\njitter = 2.0\n",
    )
    .expect("write");
    let out = dir.path().join("perturbed");
    let report = augment_json(&dataset, &out, &config, &["--validate", "pusht"]);
    let step = &report["steps"][0];
    let (produced, validated) = (
        step["produced"].as_u64().expect("produced"),
        step["validated"].as_u64().expect("validated"),
    );
    println!(
        "Push-T perturb (speed 0.9-1.1, jitter 2 px) of episodes 0-19, 2 copies: {validated}/{produced} validated in gym-pusht ({:.0}%)",
        100.0 * validated as f64 / produced as f64
    );
    assert_eq!(produced, 40);
    assert_eq!(step["dropped"].as_u64(), Some(produced - validated));
    let manifest = Manifest::of_dataset(&out).expect("manifest");
    let new: Vec<_> = manifest
        .episodes
        .iter()
        .filter(|e| e.lineage.kind != "original")
        .collect();
    assert_eq!(
        new.len() as u64,
        validated,
        "no unvalidated episode written"
    );
    assert!(new
        .iter()
        .all(|e| e.lineage.kind == "perturb" && e.lineage.validated == Some(true)));
}
