//! The crates' layers (ARCHITECTURE.md), read from `cargo metadata`: a crate may depend only on
//! crates of a lower layer, never on one beside it or above it, and every dpdata crate has a layer.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::common::root;

/// Every dpdata crate and its layer: 0 the foundation (utilities, frames and videos), 1 the
/// dataset format and the simulated tasks, 2 behaviour modes, 3 the pipeline's stages and the
/// instruction encoders, 4 the jobs over whole datasets that use several of those, 5 the binary.
const LAYERS: [(&str, u8); 12] = [
    ("dpdata-core", 0),
    ("dpdata-media", 0),
    ("dpdata-schemas", 1),
    ("dpdata-tasks", 1),
    ("dpdata-modes", 2),
    ("dpdata-text", 3),
    ("dpdata-ingest", 3),
    ("dpdata-augment", 3),
    ("dpdata-train", 3),
    ("dpdata-viz", 3),
    ("dpdata-datasets", 4),
    ("dpdata", 5),
];

/// The layer of a dpdata crate, if the table names it.
fn layer(package: &str) -> Option<u8> {
    LAYERS
        .iter()
        .find(|(name, _)| *name == package)
        .map(|(_, layer)| *layer)
}

/// Every dependency of a workspace package on a dpdata crate that the rule does not allow, as
/// `from (layer) -> to (layer)`; a dpdata package without a layer is reported too.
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
        let Some(at) = layer(from) else {
            out.push(format!("{from}: a crate without a layer"));
            continue;
        };
        for to in targets {
            match layer(to) {
                Some(below) if below < at => {}
                Some(other) => out.push(format!("{from} ({at}) -> {to} ({other})")),
                None => out.push(format!("{from} -> {to}: a crate without a layer")),
            }
        }
    }
    out
}

#[test]
fn crates_depend_on_lower_layers_only() {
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
    let mut listed: Vec<&str> = LAYERS.iter().map(|(name, _)| *name).collect();
    let mut found = names.clone();
    listed.sort_unstable();
    found.sort_unstable();
    assert_eq!(found, listed, "every workspace crate has a layer");
    assert_eq!(violations(&metadata), Vec::<String>::new());
    // The rule fails when broken: the trainer reading ingest's crate (beside it), the format
    // reading viz (above it) and the tasks reading the format (beside them).
    let mut broken = metadata.clone();
    for package in broken["packages"].as_array_mut().expect("packages") {
        let extra = match package["name"].as_str() {
            Some("dpdata-train") => "dpdata-ingest",
            Some("dpdata-schemas") => "dpdata-viz",
            Some("dpdata-tasks") => "dpdata-schemas",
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
            "dpdata-schemas (1) -> dpdata-viz (3)",
            "dpdata-tasks (1) -> dpdata-schemas (1)",
            "dpdata-train (3) -> dpdata-ingest (3)",
        ]
    );
}

/// `tests/import_circles.py` run on `root`: its exit status and what it printed.
fn import_circles(root: &std::path::Path) -> (bool, String) {
    let script = crate::common::root().join("tests/import_circles.py");
    let output = std::process::Command::new("python3")
        .arg(script)
        .arg(root)
        .output()
        .expect("run python3 tests/import_circles.py");
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
    )
}

#[test]
fn no_crate_has_an_import_circle() {
    let (ok, printed) = import_circles(&root());
    assert!(ok, "{printed}");
    // Every crate of the table was read.
    let all = format!("no import circle in {} crates", LAYERS.len());
    assert!(printed.starts_with(&all), "{printed}");
    // The script finds a circle when there is one: a crate whose `a` uses `b` through a
    // re-export and a group, and whose `b` uses `a`, with a test module's use ignored.
    let dir = tempfile::tempdir().expect("tempdir");
    let write = |path: &str, text: &str| {
        let path = dir.path().join(path);
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        std::fs::write(path, text).expect("write");
    };
    write("Cargo.toml", "[workspace]\nmembers = [\"one\"]\n");
    write("src/main.rs", "fn main() {}\n");
    write("one/Cargo.toml", "[package]\nname = \"one\"\n");
    write(
        "one/src/lib.rs",
        "mod a;\nmod b;\nmod c;\npub use b::Thing;\n",
    );
    write("one/src/a.rs", "use crate::{c::Other, Thing};\n");
    write(
        "one/src/b.rs",
        "pub struct Thing;\nfn f() { super::a::g() }\n",
    );
    write(
        "one/src/c.rs",
        "pub struct Other;\n#[cfg(test)]\nmod tests {\n    use crate::a;\n}\n",
    );
    let (ok, printed) = import_circles(dir.path());
    assert!(!ok);
    assert_eq!(printed, "one: a -> b -> a\n");
}
