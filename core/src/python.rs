//! The Python an embedded interpreter (pyo3) uses: which interpreter's packages (`DPDATA_PYTHON`, else
//! the project `.venv`, else `python3`), checked once per package for the embedded Python's version
//! and for the package itself. Used by the rosbags bridge (ingest) and the gym-pusht validator (augment).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};

use pyo3::prelude::*;

/// The interpreter whose packages are used: `DPDATA_PYTHON`, else a `.venv/bin/python` in the current
/// folder or one above it, else `python3`.
pub fn interpreter() -> PathBuf {
    if let Some(python) = std::env::var_os("DPDATA_PYTHON") {
        return PathBuf::from(python);
    }
    let here = std::env::current_dir().unwrap_or_default();
    here.ancestors()
        .map(|dir| dir.join(".venv/bin/python"))
        .find(|p| p.is_file())
        .unwrap_or_else(|| PathBuf::from("python3"))
}

/// A package the embedded Python must import: its module name and the pip requirement that installs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Package {
    /// The module to import (`rosbags`, `gym_pusht`).
    pub module: &'static str,
    /// The pinned requirement (`rosbags==0.11.9`).
    pub requirement: &'static str,
}

/// The `sys.path` of `python`, after checking it has `package` and the embedded Python's version.
fn site_paths(python: &Path, embedded: (u8, u8), package: Package) -> Result<Vec<String>, String> {
    let probe = format!("import json, sys\ntry:\n    import {}\n    ok = True\nexcept ImportError:\n    ok = False\nprint(json.dumps([sys.version_info[0], sys.version_info[1], ok, sys.path]))", package.module);
    let fix = format!(
        "run `make venv`, or `{} -m pip install {}`, or point DPDATA_PYTHON at a Python {}.{} that has it",
        python.display(),
        package.requirement,
        embedded.0,
        embedded.1
    );
    let out = Command::new(python)
        .args(["-c", &probe])
        .output()
        .map_err(|e| format!("cannot run {} ({e}): {fix}", python.display()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let (major, minor, has_package, paths): (u8, u8, bool, Vec<String>) =
        serde_json::from_str(text.trim()).map_err(|_| {
            format!(
                "{} did not answer the probe ({}): {fix}",
                python.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            )
        })?;
    if (major, minor) != embedded {
        return Err(format!(
            "{} is Python {major}.{minor} but dpdata embeds Python {}.{}: {fix}",
            python.display(),
            embedded.0,
            embedded.1
        ));
    }
    if !has_package {
        return Err(format!(
            "the Python at {} has no {}: {fix}",
            python.display(),
            package.module
        ));
    }
    Ok(paths.into_iter().filter(|p| !p.is_empty()).collect())
}

/// Makes the embedded interpreter see the chosen interpreter's packages, after checking it has
/// `package` (once per package and process).
pub fn ready(py: Python<'_>, package: Package) -> Result<(), String> {
    type Probes = Mutex<BTreeMap<&'static str, Result<Vec<String>, String>>>;
    static PROBES: OnceLock<Probes> = OnceLock::new();
    let version = py.version_info();
    let paths = {
        let mut probes = PROBES
            .get_or_init(Default::default)
            .lock()
            .map_err(|_| "the Python probe panicked".to_string())?;
        probes
            .entry(package.module)
            .or_insert_with(|| site_paths(&interpreter(), (version.major, version.minor), package))
            .clone()?
    };
    let add = || -> PyResult<()> {
        let sys_path = py.import("sys")?.getattr("path")?;
        for path in paths.iter().rev() {
            if !sys_path.contains(path)? {
                sys_path.call_method1("insert", (0, path))?;
            }
        }
        Ok(())
    };
    add().map_err(|e| format!("setting up the embedded Python: {e}"))
}
