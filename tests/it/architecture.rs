//! The crates' one-way dependency rule (ARCHITECTURE.md), read from `cargo metadata`: `schemas`
//! and `text` depend on no dpdata crate; `ingest`, `augment`, `train` and `viz` only on `schemas`;
//! only the `dpdata` binary on them.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::common::root;

/// The dpdata crates each dpdata crate may depend on (any kind of dependency).
fn allowed(package: &str) -> Option<&'static [&'static str]> {
    match package {
        "dpdata-schemas" | "dpdata-text" => Some(&[]),
        "dpdata-ingest" | "dpdata-augment" | "dpdata-train" | "dpdata-viz" => {
            Some(&["dpdata-schemas"])
        }
        "dpdata" => Some(&[
            "dpdata-schemas",
            "dpdata-text",
            "dpdata-ingest",
            "dpdata-augment",
            "dpdata-train",
            "dpdata-viz",
        ]),
        _ => None,
    }
}

/// Every dependency of a workspace package on a dpdata crate that the rule does not allow, as
/// `from -> to`; a dpdata package the rule does not know is reported too.
fn violations(metadata: &Value) -> Vec<String> {
    let mut edges: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for package in metadata["packages"].as_array().into_iter().flatten() {
        let name = package["name"].as_str().unwrap_or_default().to_string();
        let on: Vec<String> = package["dependencies"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|d| d["name"].as_str())
            .filter(|d| d.starts_with("dpdata"))
            .map(str::to_string)
            .collect();
        edges.entry(name).or_default().extend(on);
    }
    let mut out = Vec::new();
    for (from, targets) in &edges {
        match allowed(from) {
            None => out.push(format!("{from}: a crate the dependency rule does not name")),
            Some(ok) => out.extend(
                targets
                    .iter()
                    .filter(|t| !ok.contains(&t.as_str()))
                    .map(|t| format!("{from} -> {t}")),
            ),
        }
    }
    out
}

#[test]
fn crates_depend_one_way() {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root())
        .output()
        .expect("run cargo metadata");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let metadata: Value = serde_json::from_slice(&output.stdout).expect("metadata JSON");
    let names: Vec<&str> = metadata["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .filter_map(|p| p["name"].as_str())
        .collect();
    assert_eq!(names.len(), 7, "{names:?}");
    assert_eq!(violations(&metadata), Vec::<String>::new());
    // The rule fails when broken: the trainer reading ingest's crate, and schemas reading viz.
    let mut broken = metadata.clone();
    for package in broken["packages"].as_array_mut().expect("packages") {
        let extra = match package["name"].as_str() {
            Some("dpdata-train") => "dpdata-ingest",
            Some("dpdata-schemas") => "dpdata-viz",
            _ => continue,
        };
        package["dependencies"]
            .as_array_mut()
            .expect("dependencies")
            .push(serde_json::json!({ "name": extra }));
    }
    assert_eq!(
        violations(&broken),
        vec![
            "dpdata-schemas -> dpdata-viz",
            "dpdata-train -> dpdata-ingest"
        ]
    );
}
