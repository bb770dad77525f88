//! `dpdata serve`: a JSON-lines policy server on stdin/stdout for any control loop or simulator.
//!
//! Request (one line): `{"obs": [[...], [...]]}` with the last To raw observation rows, oldest first,
//! each `obs_dim` values in the run's feature order, or `{"observation": [{"observation.state": [...]},
//! ...]}` keyed by feature name; optional `"seed"` and `"id"`. Fewer than To rows are padded by
//! repeating the oldest. Reply: `{"id": ..., "actions": [[...] x Ta]}` in absolute units, or
//! `{"id": ..., "error": "..."}`; the server keeps going after a bad request.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use dpdata_train::Policy;
use serde_json::{json, Value};

/// Arguments of `dpdata serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder written by `dpdata train`.
    pub run: PathBuf,
    /// Inference steps: DDIM steps for DDPM runs (default 16), iterations for CIDM runs (default 50).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seed of the first request's noise (request i uses seed + i unless it names one).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn numbers(value: &Value, what: &str) -> Result<Vec<f64>, String> {
    value
        .as_array()
        .ok_or_else(|| format!("{what} must be an array of numbers"))?
        .iter()
        .map(|v| {
            v.as_f64()
                .ok_or_else(|| format!("{what} holds a non-number: {v}"))
        })
        .collect()
}

fn observation_rows(policy: &Policy, request: &Value) -> Result<Vec<Vec<f64>>, String> {
    if let Some(rows) = request.get("obs") {
        let rows = rows.as_array().ok_or("`obs` must be an array of rows")?;
        return rows
            .iter()
            .enumerate()
            .map(|(i, r)| numbers(r, &format!("obs[{i}]")))
            .collect();
    }
    let Some(steps) = request.get("observation").and_then(Value::as_array) else {
        return Err("a request needs `obs` (rows) or `observation` (objects by feature)".into());
    };
    steps
        .iter()
        .enumerate()
        .map(|(i, step)| {
            let mut row = Vec::with_capacity(policy.run.spec.obs_dim);
            for part in &policy.run.spec.obs_features {
                let value = step
                    .get(&part.name)
                    .ok_or_else(|| format!("observation[{i}] has no `{}`", part.name))?;
                row.extend(numbers(value, &format!("observation[{i}].{}", part.name))?);
            }
            Ok(row)
        })
        .collect()
}

fn answer(policy: &Policy, args: &Args, line: &str, index: u64) -> Value {
    let request: Value = match serde_json::from_str(line) {
        Ok(v) => v,
        Err(e) => return json!({ "error": format!("not JSON: {e}") }),
    };
    let id = request.get("id").cloned().unwrap_or(Value::Null);
    let seed = request
        .get("seed")
        .and_then(Value::as_u64)
        .unwrap_or(args.seed.wrapping_add(index));
    let inference = policy.inference(false, args.steps);
    let result = observation_rows(policy, &request).and_then(|rows| {
        let obs = policy.normalize_history(&rows).map_err(|e| e.to_string())?;
        let chunk = policy
            .sample(&obs, 1, inference, seed)
            .map_err(|e| e.to_string())?
            .pop()
            .ok_or("no sample")?;
        let d = policy.action_dim();
        Ok(policy
            .executed(&chunk)
            .chunks_exact(d)
            .map(<[f64]>::to_vec)
            .collect::<Vec<_>>())
    });
    match result {
        Ok(actions) => json!({ "id": id, "actions": actions }),
        Err(error) => json!({ "id": id, "error": error }),
    }
}

/// Runs `dpdata serve` until stdin closes.
pub fn run(args: Args) -> anyhow::Result<()> {
    let policy = Policy::load(&args.run)?;
    let spec = &policy.run.spec;
    eprintln!(
        "serving {}: send the last {} observations ({}) per line, get {} actions back",
        args.run.display(),
        spec.obs_horizon,
        spec.obs_features
            .iter()
            .map(|p| format!("{} [{}]", p.name, p.dim))
            .collect::<Vec<_>>()
            .join(", "),
        policy.action_horizon()
    );
    let stdin = std::io::stdin();
    let mut stdout = std::io::stdout().lock();
    for (index, line) in stdin.lock().lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let reply = answer(&policy, &args, &line, index as u64);
        writeln!(stdout, "{reply}")?;
        stdout.flush()?;
    }
    Ok(())
}
