//! `dpdata serve`: a JSON-lines policy server on stdin/stdout for any control loop or simulator.
//! The protocol (requests, replies, the 16 MiB line bound) is `dpdata_train::eval::protocol`'s; a bad
//! request is answered with an error and the server keeps going.
//!
//! A run trained with instructions (`--text-encoder`) follows the request's `"task": "..."`, or
//! `--task` when the request names none; a new instruction is embedded once and kept until another
//! comes.

use std::io::Write;
use std::path::PathBuf;

use dpdata_train::eval::protocol::{self, Inputs, Request};
use dpdata_train::Policy;
use serde_json::Value;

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

fn answer(
    (policy, instructor): (&mut Policy, &mut Instructor),
    args: &Args,
    line: &str,
    index: u64,
) -> Value {
    let request = match Request::parse(line, &Inputs::of(policy)) {
        Ok(request) => request,
        Err(e) => return protocol::error_reply(&e.id, &e.message),
    };
    let failed = |error: String| protocol::error_reply(&request.id, &error);
    let task = request.task.as_deref().or(args.task.as_deref());
    if let Err(e) = instructor.follow(policy, task) {
        return failed(e.to_string());
    }
    let policy = &*policy;
    let seed = request.seed.unwrap_or(args.seed.wrapping_add(index));
    let inference = args.inference.resolve(policy);
    let actions = policy
        .normalize_history(&request.rows)
        .and_then(|obs| policy.sample(&obs, &request.frames, 1, inference, seed))
        .map(|mut chunks| chunks.pop());
    match actions {
        Ok(Some(chunk)) => {
            let d = policy.action_dim();
            let executed: Vec<Vec<f64>> = policy
                .executed(&chunk)
                .chunks_exact(d)
                .map(<[f64]>::to_vec)
                .collect();
            protocol::actions_reply(&request.id, &executed)
        }
        Ok(None) => failed("no sample".into()),
        Err(e) => failed(e.to_string()),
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
    while let Some(whole) = protocol::next_line(&mut stdin, &mut line)? {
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
            protocol::oversized_reply()
        };
        writeln!(stdout, "{reply}")?;
        stdout.flush()?;
    }
    Ok(())
}
