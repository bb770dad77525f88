//! `dpdata cat`: every message of an MCAP file decoded to JSON, one line each, in file order.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use dpdata_ingest::message::Codec;
use dpdata_ingest::source::mcap;
use serde_json::json;

/// Prints the messages of `path` (only `topics` when given, at most `limit`) as JSON lines; a message
/// that cannot be decoded gets an `error` instead of a `message`. Counts per topic go to stderr.
pub fn run(path: &Path, topics: &[String], limit: Option<usize>) -> anyhow::Result<()> {
    let mut codecs: BTreeMap<u16, Result<Codec, String>> = BTreeMap::new();
    let mut counts: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut printed = 0usize;
    let scan = mcap::read(path, |channel, message| {
        if (!topics.is_empty() && !topics.contains(&channel.topic))
            || limit.is_some_and(|l| printed >= l)
        {
            return Ok(());
        }
        let codec = codecs.entry(channel.id).or_insert_with(|| {
            let schema = channel
                .schema
                .as_ref()
                .map(|s| (s.name.as_str(), s.encoding.as_str(), s.data.as_slice()));
            Codec::for_channel(&channel.message_encoding, schema)
        });
        let decoded = codec
            .as_ref()
            .map_err(Clone::clone)
            .and_then(|c| c.decode_json(message.data));
        let count = counts.entry(channel.topic.clone()).or_default();
        let mut line = json!({
            "topic": channel.topic,
            "log_time": message.log_time_ns,
            "type": channel.schema.as_ref().map(|s| s.name.clone()),
        });
        match decoded {
            Ok(value) => {
                count.0 += 1;
                line["message"] = value;
            }
            Err(error) => {
                count.1 += 1;
                line["error"] = error.into();
            }
        }
        printed += 1;
        writeln!(out, "{line}").map_err(|e| dpdata_ingest::Error::input(path, e.to_string()))
    })?;
    out.flush()?;
    for (topic, (ok, failed)) in &counts {
        eprintln!("{topic}: {ok} decoded, {failed} not decoded");
    }
    if let Some(why) = scan.truncated {
        eprintln!("truncated: {why}");
    }
    Ok(())
}
