//! `dpdata config show|check`.

use std::path::Path;

use dpdata_schemas::Config;

/// Loads a config file, or the defaults without one.
pub fn load(file: Option<&Path>) -> anyhow::Result<Config> {
    Ok(match file {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    })
}

/// Prints the resolved config.
pub fn show(file: Option<&Path>) -> anyhow::Result<()> {
    print!("{}", load(file)?.render());
    Ok(())
}

/// Validates a config file.
pub fn check(file: &Path, json: bool) -> anyhow::Result<()> {
    let config = Config::load(file)?;
    if json {
        println!(
            "{}",
            serde_json::json!({ "ok": true, "file": file.display().to_string(), "config_hash": config.hash() })
        );
    } else {
        println!("{}: ok", file.display());
    }
    Ok(())
}
