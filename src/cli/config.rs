//! `dpdata config show|check`: a dpdata.toml (ingest) or an augment file (one with `[[steps]]`).

use std::path::Path;

use dpdata_augment::config::{
    is_augment_config, BalanceConfig, EraseConfig, Generator, MirrorConfig, PerturbConfig,
    PlaneConfig, StepConfig,
};
use dpdata_augment::AugmentConfig;
use dpdata_modes::episodes::ModeRule;
use dpdata_schemas::Config;

fn is_augment_file(path: &Path) -> bool {
    std::fs::read_to_string(path).is_ok_and(|text| is_augment_config(&text))
}

/// Whether the file is a `dpdata modes --rule` file (it has `thresholds`).
fn is_mode_rule_file(path: &Path) -> bool {
    std::fs::read_to_string(path).is_ok_and(|text| {
        toml::from_str::<toml::Table>(&text).is_ok_and(|t| t.contains_key("thresholds"))
    })
}

/// An augment config with one step of each kind at its defaults (the mirror's plane is required:
/// shown as the line x = 0).
fn augment_defaults() -> AugmentConfig {
    AugmentConfig {
        seed: 0,
        steps: vec![
            StepConfig::Mirror(MirrorConfig {
                episodes: None,
                filter: None,
                plane: PlaneConfig {
                    normal: vec![1.0, 0.0],
                    offset: 0.0,
                },
                points: Vec::new(),
                directions: Vec::new(),
                angles: Vec::new(),
                quaternions: Vec::new(),
                swaps: Vec::new(),
                negate: Vec::new(),
                rigid_bodies: Vec::new(),
                images: Default::default(),
                words: Default::default(),
            }),
            StepConfig::Erase(EraseConfig::default()),
            StepConfig::Perturb(PerturbConfig::default()),
            StepConfig::Balance(Box::new(BalanceConfig {
                path: None,
                k: Some("auto".into()),
                rule: None,
                target: Vec::new(),
                generators: vec![Generator::Perturb, Generator::Reweight],
                mirror: None,
                perturb: PerturbConfig::default(),
                tries: 4,
                keep_unvalidated: false,
            })),
        ],
    }
}

/// Prints the resolved config.
pub fn show(file: Option<&Path>, augment: bool) -> anyhow::Result<()> {
    match file {
        Some(path) if is_augment_file(path) => print!("{}", AugmentConfig::load(path)?.render()),
        None if augment => print!("{}", augment_defaults().render()),
        _ => print!(
            "{}",
            dpdata_datasets::requests::ingest_config(file)?.render()
        ),
    }
    Ok(())
}

/// Prints `dpdata train`'s defaults of each preset, as TOML tables a train config may take.
pub fn show_train() -> anyhow::Result<()> {
    use clap::ValueEnum;
    use dpdata_train::training::recipe::Recipe;
    println!("# dpdata train's defaults by preset: a flag or a key of --config replaces each");
    for preset in super::train::PresetArg::value_variants() {
        let name = preset.to_possible_value().map(|v| v.get_name().to_string());
        let recipe = Recipe::of((*preset).into());
        println!(
            "\n[{}]\nlr = {:e}\nwarmup = {}\nbatch_size = {}",
            name.unwrap_or_default(),
            recipe.lr,
            recipe.warmup,
            recipe.batch_size
        );
    }
    Ok(())
}

/// Validates a config file.
pub fn check(file: &Path, input: Option<&Path>, json: bool) -> anyhow::Result<()> {
    if is_mode_rule_file(file) {
        let rule = ModeRule::read(file)?;
        if json {
            println!(
                "{}",
                serde_json::json!({ "ok": true, "file": file.display().to_string(), "kind": "modes", "modes": rule.count() })
            );
        } else {
            println!("{}: ok (mode rule, {} modes)", file.display(), rule.count());
        }
        return Ok(());
    }
    let (kind, hash, against) = if is_augment_file(file) {
        if input.is_some() {
            anyhow::bail!(
                "--input checks a dpdata.toml against an input; {} is an augment config",
                file.display()
            );
        }
        ("augment", AugmentConfig::load(file)?.hash(), None)
    } else {
        let config = Config::load(file)?;
        let against = input
            .map(|path| dpdata_ingest::check_input(path, None, &config))
            .transpose()?;
        ("ingest", config.hash(), against)
    };
    if json {
        println!(
            "{}",
            serde_json::json!({ "ok": true, "file": file.display().to_string(), "kind": kind, "config_hash": hash, "input": against })
        );
    } else {
        println!("{}: ok ({kind} config)", file.display());
        if let Some(input) = against {
            let episodes = input.episodes.map_or(
                format!(
                    "{} files; episodes are cut as the logs are read",
                    input.files
                ),
                |e| {
                    format!(
                        "{} episodes, the longest {} frames: {} chunk rows",
                        e.count, e.longest, e.chunk_rows
                    )
                },
            );
            println!(
                "  {} ({}): {}; {episodes}",
                input.path,
                input.kind,
                input.features.join(", ")
            );
        }
    }
    Ok(())
}
