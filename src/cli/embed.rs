//! `dpdata embed`: instructions through a frozen text encoder, their cosines (or vectors).

use std::sync::Arc;

use clap::Args as ClapArgs;
use dpdata_text::{cosine, EncoderKind, TextEncoder};
use dpdata_train::training::instruction::{Embed, TextSettings, TABLE_ID};
use dpdata_train::Policy;

/// `dpdata embed` arguments.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The instructions.
    #[arg(required = true)]
    pub texts: Vec<String>,
    /// The encoder: `minilm` (all-MiniLM-L6-v2, 384-d) or `wordllama` (256-d); installed by
    /// `make text-encoders`, or found in DPDATA_TEXT_ENCODER.
    #[arg(long, default_value = "minilm")]
    pub text_encoder: String,
}

/// A `dpdata-text` encoder as the trainer and the policy embed instructions with; an instruction
/// over the encoder's token limit is cut with a warning, as sentence-transformers cuts it.
pub struct Encoder(TextEncoder);

impl std::fmt::Debug for Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Encoder({})", self.0.kind().id())
    }
}

impl Embed for Encoder {
    fn settings(&self) -> TextSettings {
        let info = self.0.info();
        TextSettings {
            encoder: info.id,
            sha256: info.sha256,
            dim: info.dim,
        }
    }

    fn embed(&self, texts: &[String]) -> dpdata_train::Result<Vec<Vec<f32>>> {
        texts
            .iter()
            .map(|text| {
                let e = self
                    .0
                    .embed(text)
                    .map_err(|e| dpdata_train::Error::Instruction {
                        task: text.clone(),
                        reason: e.to_string(),
                    })?;
                warn_if_cut(text, &e);
                Ok(e.vector)
            })
            .collect()
    }
}

fn warn_if_cut(text: &str, e: &dpdata_text::Embedding) {
    if let Some(count) = e.truncated_from {
        eprintln!(
            "warning: {text:?} has {count} tokens; cut to the encoder's {}",
            e.tokens
        );
    }
}

/// The encoder `--text-encoder NAME` names (`minilm`, `wordllama`), opened, or `None` with the
/// settings of the learned table (`table`).
pub fn open_encoder(name: &str) -> anyhow::Result<(TextSettings, Option<Arc<dyn Embed>>)> {
    if name == TABLE_ID {
        return Ok((TextSettings::table(), None));
    }
    let encoder = Encoder(TextEncoder::open(EncoderKind::from_name(name)?)?);
    Ok((encoder.settings(), Some(Arc::new(encoder))))
}

/// The encoder a run reads its instructions with (none for a run without them or a `table` run).
pub fn run_encoder(text: Option<&TextSettings>) -> anyhow::Result<Option<Arc<dyn Embed>>> {
    match text {
        Some(text) if !text.is_table() => Ok(open_encoder(&text.encoder)?.1),
        _ => Ok(None),
    }
}

/// The instruction a policy follows, set by its text and embedded again only when it changes.
pub struct Instructor {
    embedder: Option<Arc<dyn Embed>>,
    current: Option<String>,
}

impl Instructor {
    /// The instructor of `policy`, with the run's encoder opened (none for a run without
    /// instructions, or a `table` run).
    pub fn for_policy(policy: &Policy) -> anyhow::Result<Instructor> {
        Ok(Instructor {
            embedder: run_encoder(policy.text())?,
            current: None,
        })
    }

    /// Makes `policy` follow `task` (none: the instruction it follows stays).
    pub fn follow(&mut self, policy: &mut Policy, task: Option<&str>) -> dpdata_train::Result<()> {
        let Some(task) = task else { return Ok(()) };
        if self.current.as_deref() == Some(task) {
            return Ok(());
        }
        policy.instruct(task, self.embedder.as_deref())?;
        self.current = Some(task.to_string());
        Ok(())
    }
}

/// Embeds the instructions; prints the encoder and the cosine of every pair, or everything as JSON.
pub fn run(args: Args, json: bool) -> anyhow::Result<()> {
    let encoder = TextEncoder::open(EncoderKind::from_name(&args.text_encoder)?)?;
    let embedded = encoder.embed_all(&args.texts)?;
    for (text, e) in args.texts.iter().zip(&embedded) {
        warn_if_cut(text, e);
    }
    let info = encoder.info();
    if json {
        let items: Vec<_> = args
            .texts
            .iter()
            .zip(&embedded)
            .map(|(text, e)| {
                serde_json::json!({
                    "text": text,
                    "tokens": e.tokens,
                    "truncated_from": e.truncated_from,
                    "vector": e.vector,
                })
            })
            .collect();
        let report = serde_json::json!({
            "encoder": { "id": info.id, "sha256": info.sha256, "dim": info.dim },
            "instructions": items,
        });
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "{} ({}-d, weights sha256 {})",
        info.id, info.dim, info.sha256
    );
    for (i, a) in embedded.iter().enumerate() {
        for (j, b) in embedded.iter().enumerate().skip(i + 1) {
            println!(
                "{:.4}  {:?} / {:?}",
                cosine(&a.vector, &b.vector),
                args.texts[i],
                args.texts[j]
            );
        }
    }
    Ok(())
}
