//! Times embedding the instructions of a file (one per line) with a frozen encoder in one process,
//! the weights loaded before the clock starts (the median of 3 passes), and prints JSON; with
//! `--out FILE` it also writes the vectors (little-endian f32, row after row) for the comparison
//! with the numpy reference that `bench/text.py` runs beside it.
//!
//! `cargo bench -p dpdata-text --bench embed -- --encoder minilm --texts FILE [--out FILE]`

use std::time::Instant;

use dpdata_text::{EncoderKind, TextEncoder};

/// The dpdata binary's allocator (its candle tensors allocate on every layer).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let kind = EncoderKind::from_name(&flag("--encoder").unwrap_or_else(|| "minilm".into()))?;
    let path = flag("--texts").ok_or("--texts FILE (one instruction per line) is needed")?;
    let texts: Vec<String> = std::fs::read_to_string(&path)?
        .lines()
        .map(str::to_string)
        .collect();
    let started = Instant::now();
    let encoder = TextEncoder::open(kind)?;
    let load_s = started.elapsed().as_secs_f64();
    let mut times = Vec::new();
    let mut embedded = Vec::new();
    for _ in 0..3 {
        let start = Instant::now();
        embedded = encoder.embed_all(&texts)?;
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    if let Some(out) = flag("--out") {
        let bytes: Vec<u8> = embedded
            .iter()
            .flat_map(|e| e.vector.iter().flat_map(|v| v.to_le_bytes()))
            .collect();
        std::fs::write(out, bytes)?;
    }
    println!(
        "{{\"encoder\": \"{}\", \"texts\": {}, \"threads\": {}, \"load_s\": {load_s:.5}, \"embed_s\": {:.5}}}",
        kind.id(),
        texts.len(),
        rayon::current_num_threads(),
        times[1]
    );
    Ok(())
}
