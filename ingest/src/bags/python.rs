//! The Python the bridge embeds: which interpreter's packages it uses (`DPDATA_PYTHON`, else the project
//! `.venv`, else `python3`), checked once for the right version and for rosbags.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use pyo3::prelude::*;

/// The pinned rosbags version the bridge is tested with.
pub const ROSBAGS: &str = "rosbags==0.11.9";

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

/// The `sys.path` of `python`, after checking it has rosbags and the embedded Python's version.
fn site_paths(python: &Path, embedded: (u8, u8)) -> Result<Vec<String>, String> {
    let probe = "import json, sys\ntry:\n    import rosbags\n    ok = True\nexcept ImportError:\n    ok = False\nprint(json.dumps([sys.version_info[0], sys.version_info[1], ok, sys.path]))";
    let fix = format!("run `make venv`, or `{} -m pip install {ROSBAGS}`, or point DPDATA_PYTHON at a Python {}.{} that has it", python.display(), embedded.0, embedded.1);
    let out = Command::new(python)
        .args(["-c", probe])
        .output()
        .map_err(|e| format!("cannot run {} ({e}): {fix}", python.display()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let (major, minor, has_rosbags, paths): (u8, u8, bool, Vec<String>) =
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
    if !has_rosbags {
        return Err(format!(
            "the Python at {} has no rosbags: {fix}",
            python.display()
        ));
    }
    Ok(paths.into_iter().filter(|p| !p.is_empty()).collect())
}

/// Makes the embedded interpreter see the chosen interpreter's packages (once per process).
pub fn ready(py: Python<'_>) -> Result<(), String> {
    static READY: OnceLock<Result<Vec<String>, String>> = OnceLock::new();
    let version = py.version_info();
    let paths = READY.get_or_init(|| site_paths(&interpreter(), (version.major, version.minor)));
    let paths = paths.as_ref().map_err(Clone::clone)?;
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
