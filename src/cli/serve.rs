//! `dpdata serve`: a JSON-lines policy server on stdin/stdout for any control loop or simulator.
//!
//! Request (one line): `{"obs": [[...], [...]]}` with the last To raw observation rows, oldest first,
//! each `obs_dim` values in the run's feature order, or `{"observation": [{"observation.state": [...]},
//! ...]}` keyed by feature name; optional `"seed"` and `"id"`. Fewer than To rows are padded by
//! repeating the oldest. Reply: `{"id": ..., "actions": [[...] x Ta]}` in absolute units, or
//! `{"id": ..., "error": "..."}`; the server keeps going after a bad request.
//!
//! A request line may hold at most 16 MiB; a longer one is answered with an error and skipped.
//!
//! An image-conditioned run takes the `observation` form, each step also holding every camera the
//! run looks through by its feature name: `{"png": "<base64 PNG>"}` or `{"shape": [H, W, C],
//! "bytes": "<base64 HWC uint8>"}`, the size the camera's frames had in the training data.
//!
//! A run trained with instructions (`--text-encoder`) follows the request's `"task": "..."`, or
//! `--task` when the request names none; a new instruction is embedded once and kept until another
//! comes.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use base64::Engine;
use dpdata_schemas::images;
use dpdata_train::run::CameraInput;
use dpdata_train::Policy;
use serde_json::{json, Value};

use super::embed::Instructor;
use super::inference::InferenceArgs;

/// Arguments of `dpdata serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder written by `dpdata train`.
    pub run: PathBuf,
    #[command(flatten)]
    pub inference: InferenceArgs,
    /// Seed of the first request's noise (request i uses seed + i unless it names one).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The instruction of requests that name none (runs trained with --text-encoder).
    #[arg(long)]
    pub task: Option<String>,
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

/// One camera frame of a request (`what` names it in errors), as HWC bytes of the camera's size.
fn frame(camera: &CameraInput, value: &Value, what: &str) -> Result<Vec<u8>, String> {
    let base64 = |key: &str| -> Result<Vec<u8>, String> {
        let text = value
            .get(key)
            .and_then(Value::as_str)
            .ok_or_else(|| format!("{what}.{key} must be a base64 string"))?;
        base64::engine::general_purpose::STANDARD
            .decode(text)
            .map_err(|e| format!("{what}.{key}: not base64 ({e})"))
    };
    let [h, w, c] = camera.frame;
    let (pixels, shape) = if value.get("png").is_some() {
        let decoded = images::decode(&base64("png")?, what).map_err(|e| e.to_string())?;
        let shape = [decoded.height, decoded.width, decoded.channels].map(|v| v as usize);
        (decoded.pixels, shape)
    } else if value.get("bytes").is_some() {
        let shape: Vec<usize> = value
            .get("shape")
            .and_then(Value::as_array)
            .map(|s| {
                s.iter()
                    .filter_map(Value::as_u64)
                    .map(|v| v as usize)
                    .collect()
            })
            .unwrap_or_default();
        let shape: [usize; 3] = shape
            .try_into()
            .map_err(|_| format!("{what}.shape must be [height, width, channels]"))?;
        if shape != camera.frame {
            return Err(format!(
                "{what} is {}x{}x{}, camera `{}` was trained on {h}x{w}x{c} frames",
                shape[0], shape[1], shape[2], camera.name
            ));
        }
        let pixels = base64("bytes")?;
        if pixels.len() != shape.iter().product::<usize>() {
            return Err(format!(
                "{what}.bytes holds {} bytes, its shape {shape:?} needs {}",
                pixels.len(),
                shape.iter().product::<usize>()
            ));
        }
        (pixels, shape)
    } else {
        return Err(format!(
            "{what} must be {{\"png\": base64}} or {{\"shape\": [H, W, C], \"bytes\": base64}}"
        ));
    };
    if shape != camera.frame {
        return Err(format!(
            "{what} is {}x{}x{}, camera `{}` was trained on {h}x{w}x{c} frames",
            shape[0], shape[1], shape[2], camera.name
        ));
    }
    Ok(pixels)
}

/// Each camera's last To frames, oldest first (fewer steps padded by repeating the oldest), from a
/// request's `observation` steps.
fn camera_frames(policy: &Policy, request: &Value) -> Result<Vec<Vec<u8>>, String> {
    if policy.cameras().is_empty() {
        return Ok(Vec::new());
    }
    let steps = request
        .get("observation")
        .and_then(Value::as_array)
        .filter(|steps| !steps.is_empty())
        .ok_or("this run looks through cameras: send `observation` objects with its frames")?;
    let to = policy.run.spec.obs_horizon;
    let recent = &steps[steps.len().saturating_sub(to)..];
    policy
        .cameras()
        .iter()
        .map(|camera| {
            let mut frames = Vec::new();
            for (i, step) in recent.iter().enumerate() {
                let value = step
                    .get(&camera.name)
                    .ok_or_else(|| format!("observation[{i}] has no `{}`", camera.name))?;
                frames.push(frame(
                    camera,
                    value,
                    &format!("observation[{i}].{}", camera.name),
                )?);
            }
            let mut stacked = Vec::new();
            policy
                .stack_frames(&frames, &mut stacked)
                .map_err(|e| e.to_string())?;
            Ok(stacked)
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

fn answer(
    (policy, instructor): (&mut Policy, &mut Instructor),
    args: &Args,
    line: &str,
    index: u64,
) -> Value {
    let request: Value = match serde_json::from_str(line) {
        Ok(v) => v,
        Err(e) => return json!({ "error": format!("not JSON: {e}") }),
    };
    let id = request.get("id").cloned().unwrap_or(Value::Null);
    let task = match request.get("task") {
        None | Some(Value::Null) => args.task.as_deref(),
        Some(Value::String(task)) => Some(task.as_str()),
        Some(_) => return json!({ "id": id, "error": "`task` is not a string" }),
    };
    if let Err(e) = instructor.follow(policy, task) {
        return json!({ "id": id, "error": e.to_string() });
    }
    let policy = &*policy;
    let seed = request
        .get("seed")
        .and_then(Value::as_u64)
        .unwrap_or(args.seed.wrapping_add(index));
    let inference = args.inference.resolve(policy);
    let result = observation_rows(policy, &request).and_then(|rows| {
        let obs = policy.normalize_history(&rows).map_err(|e| e.to_string())?;
        let frames = camera_frames(policy, &request)?;
        let chunk = policy
            .sample(&obs, &frames, 1, inference, seed)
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
    let mut policy = Policy::load(&args.run)?;
    let mut instructor = Instructor::for_policy(&policy)?;
    instructor.follow(&mut policy, args.task.as_deref())?;
    let spec = &policy.run.spec;
    eprintln!(
        "serving {}: send the last {} observations ({}) per line, get {} actions back",
        args.run.display(),
        spec.obs_horizon,
        spec.obs_features
            .iter()
            .map(|p| format!("{} [{}]", p.name, p.dim))
            .chain(policy.cameras().iter().map(|c| {
                let [h, w, ch] = c.frame;
                format!("{} [{h}x{w}x{ch} image]", c.name)
            }))
            .collect::<Vec<_>>()
            .join(", "),
        policy.action_horizon()
    );
    let mut stdin = std::io::stdin().lock();
    let mut stdout = std::io::stdout().lock();
    let mut line = Vec::new();
    let mut index = 0u64;
    while let Some(whole) = next_line(&mut stdin, &mut line)? {
        // Line i's default seed is seed + i, blank lines counted.
        let at = index;
        index += 1;
        let reply = if whole {
            let text = String::from_utf8_lossy(&line);
            if text.trim().is_empty() {
                continue;
            }
            answer((&mut policy, &mut instructor), &args, &text, at)
        } else {
            json!({ "error": format!(
                "request line over {MAX_REQUEST_BYTES} bytes (send camera frames as base64 PNG)"
            ) })
        };
        writeln!(stdout, "{reply}")?;
        stdout.flush()?;
    }
    Ok(())
}

/// The longest request line `serve` reads (16 MiB): its JSON values, and so every array a request
/// can make the server allocate, are bounded by it.
const MAX_REQUEST_BYTES: usize = 16 << 20;

/// Reads the next line of `input` into `line`: `None` at the end, `Some(false)` for a line over
/// [`MAX_REQUEST_BYTES`] (whose rest is skipped, never held), `Some(true)` otherwise.
fn next_line(input: &mut impl BufRead, line: &mut Vec<u8>) -> std::io::Result<Option<bool>> {
    line.clear();
    let read =
        std::io::Read::take(&mut *input, MAX_REQUEST_BYTES as u64 + 1).read_until(b'\n', line)?;
    if read == 0 {
        return Ok(None);
    }
    if line.last() == Some(&b'\n') || line.len() <= MAX_REQUEST_BYTES {
        return Ok(Some(true));
    }
    input.skip_until(b'\n')?;
    line.clear();
    Ok(Some(false))
}
