//! The episode table (polars): `dpdata episodes --where` and `dpdata select` against the same filter
//! written with pyarrow, bad predicates, the subset read back by HF `datasets`, and an augment step
//! choosing its episodes with `where`.

use std::path::{Path, PathBuf};

use dpdata_schemas::manifest::Manifest;

use crate::augment::augment_json;
use crate::common::{dpdata, dpdata_ok, json, python, root, run_python, s};

/// 40 sample-task demos 75/25 and their 40 validated mirrors (the augment tests' shared
/// [`crate::augment::mirrored`]) with their modes (`presets/sample-modes.toml`); made once per test
/// process and only read.
fn labelled_dataset() -> &'static Path {
    static LABELLED: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    LABELLED.get_or_init(|| {
        let mirrored = crate::common::shared_folder("labelled-dataset").join("mirrored");
        crate::common::copy_tree(&crate::augment::mirrored().out, &mirrored);
        dpdata_ok(&[
            "modes",
            s(&mirrored),
            "--rule",
            s(&root().join("presets/sample-modes.toml")),
        ]);
        mirrored
    })
}

fn indices(value: &serde_json::Value) -> Vec<u64> {
    value
        .as_array()
        .expect("list")
        .iter()
        .map(|v| v.as_u64().expect("index"))
        .collect()
}

/// The episode table of a labelled, mirrored set: lineage, parents, modes and state ranges.
#[test]
fn the_episode_table_holds_lineage_modes_and_ranges() {
    let dataset = labelled_dataset();
    let all = json(&dpdata_ok(&["episodes", s(dataset), "--json"]));
    let rows = all["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 80);
    assert_eq!(rows[0]["lineage"], "original");
    assert_eq!(rows[40]["lineage"], "mirror");
    assert_eq!(rows[40]["parent"], 0);
    assert_eq!(rows[40]["validated"], true);
    assert_eq!(rows[3]["mode_name"], "right", "demo 3 goes right");
    assert_eq!(rows[43]["mode_name"], "left", "its mirror goes left");
    // Demo 0 passes left of the obstacle (x = 0.5, radius 0.16) with 0.09-0.13 to spare, demo 3 right.
    let x_min = rows[0]["state_min_0"].as_f64().expect("state range");
    assert!(x_min > 0.15 && x_min < 0.25, "{x_min}");
    let x_max = rows[3]["state_max_0"].as_f64().expect("state range");
    assert!(x_max > 0.75 && x_max < 0.85, "{x_max}");
}

/// `episodes --where` and `select` give the episodes pyarrow's filter of the same predicate gives,
/// and the subset reads back in HF `datasets` with each episode's row unchanged.
#[test]
fn episodes_and_select_match_the_same_filter_in_pyarrow_and_the_subset_reads_back() {
    let Some(python) = python(
        "episodes_and_select_match_pyarrow",
        &["datasets", "pyarrow"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = labelled_dataset();
    let all = json(&dpdata_ok(&["episodes", s(dataset), "--json"]));
    let rows = all["rows"].as_array().expect("rows");
    let mut lengths: Vec<u64> = rows
        .iter()
        .map(|r| r["length"].as_u64().expect("length"))
        .collect();
    lengths.sort_unstable();
    let median = lengths[40];
    let predicate = format!("mode = 1 AND length > {median}");
    let ours = json(&dpdata_ok(&[
        "episodes",
        s(dataset),
        "--where",
        &predicate,
        "--json",
    ]));
    let ours: Vec<u64> = ours["rows"]
        .as_array()
        .expect("rows")
        .iter()
        .map(|r| r["episode_index"].as_u64().expect("index"))
        .collect();
    let theirs = indices(&json(&run_python(
        &python,
        "filter_episodes.py",
        &[s(dataset), "1", &median.to_string()],
    )));
    println!(
        "`{predicate}`: {} episodes, pyarrow {}",
        ours.len(),
        theirs.len()
    );
    assert_eq!(ours, theirs);
    assert!(!ours.is_empty() && ours.len() < 40, "{ours:?}");

    let subset = dir.path().join("subset");
    let selected = json(&dpdata_ok(&[
        "select",
        s(dataset),
        "--where",
        &predicate,
        "--out",
        s(&subset),
        "--json",
    ]));
    assert_eq!(indices(&selected["episodes"]), theirs);
    let checked = json(&run_python(
        &python,
        "check_dataset.py",
        &[s(&subset), s(&subset)],
    ));
    assert_eq!(checked["ok"], true, "{checked}");
    let manifest = Manifest::of_dataset(&subset).expect("manifest");
    assert_eq!(manifest.episodes.len(), theirs.len());
    let sub = json(&dpdata_ok(&["episodes", s(&subset), "--json"]));
    for (row, old) in sub["rows"].as_array().expect("rows").iter().zip(&theirs) {
        let source = &rows[*old as usize];
        for key in [
            "length",
            "mode",
            "lineage",
            "task",
            "source_episode",
            "state_max_1",
        ] {
            assert_eq!(row[key], source[key], "{key} of old episode {old}");
        }
    }
}

/// A bad predicate names the column and lists the columns; a predicate nothing matches writes
/// nothing.
#[test]
fn a_bad_predicate_names_the_column_and_an_empty_selection_writes_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = labelled_dataset();
    let out = dpdata(&["episodes", s(dataset), "--where", "lenght > 3"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("lenght") && err.contains("the columns are: episode_index, length"),
        "{err}"
    );
    let out = dpdata(&[
        "select",
        s(dataset),
        "--where",
        "mode = 7",
        "--out",
        s(&dir.path().join("none")),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no episode matches"));
    assert!(!dir.path().join("none").exists());
}

#[test]
fn an_augment_step_takes_its_episodes_from_a_where_predicate() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = labelled_dataset();
    let config = dir.path().join("erase.toml");
    std::fs::write(
        &config,
        "seed = 1\n[[steps]]\nkind = \"erase\"\nwhere = \"mode = 1 AND lineage = 'original'\"\np = 1.0\n",
    )
    .expect("write");
    let out = dir.path().join("erased");
    let report = augment_json(dataset, &out, &config, &[]);
    assert_eq!(
        report["steps"][0]["selected"], 10,
        "the 10 original right demos: {report}"
    );
    let manifest = Manifest::of_dataset(&out).expect("manifest");
    let parents: Vec<usize> = manifest
        .episodes
        .iter()
        .filter(|e| e.lineage.kind == "erase")
        .map(|e| e.lineage.parent.expect("parent"))
        .collect();
    assert_eq!(parents, vec![3, 7, 11, 15, 19, 23, 27, 31, 35, 39]);
    std::fs::write(
        &config,
        "[[steps]]\nkind = \"erase\"\nwhere = \"mood = 1\"\n",
    )
    .expect("write");
    let failed = dpdata(&[
        "augment",
        s(dataset),
        "--out",
        s(&dir.path().join("x")),
        "--config",
        s(&config),
    ]);
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(!failed.status.success());
    assert!(err.contains("steps[0]") && err.contains("mood"), "{err}");
}
