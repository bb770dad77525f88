//! `dpdata embed`: instructions through a frozen text encoder, their cosines (or vectors).

use clap::Args as ClapArgs;
use dpdata_text::{cosine, EncoderKind, TextEncoder};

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
    /// Print one JSON object (the encoder, each instruction's vector and tokens) instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Embeds the instructions; prints the encoder and the cosine of every pair, or everything as JSON.
pub fn run(args: Args) -> anyhow::Result<()> {
    let encoder = TextEncoder::open(EncoderKind::from_name(&args.text_encoder)?)?;
    let embedded = encoder.embed_all(&args.texts)?;
    for (text, e) in args.texts.iter().zip(&embedded) {
        if let Some(count) = e.truncated_from {
            eprintln!(
                "warning: {text:?} has {count} tokens; cut to the encoder's {}",
                e.tokens
            );
        }
    }
    let info = encoder.info();
    if args.json {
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
