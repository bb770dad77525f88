//! `dpdata cat`: every message of an MCAP file (in file order) or a ROS bag (in time order) decoded to
//! JSON, one line each.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use dpdata_ingest::message::{Codec, MessageError};
use dpdata_ingest::{logs, SourceKind};
use serde_json::json;

/// Prints the messages of `path` (only `topics` when given, at most `limit`) as JSON lines; a message
/// that cannot be decoded gets an `error` instead of a `message`. Counts per topic go to stderr; when
/// no message at all could be decoded, that is an error naming the file.
pub fn run(path: &Path, topics: &[String], limit: Option<usize>) -> anyhow::Result<()> {
    // Keyed by topic too: the channel ids of a split bag's files overlap.
    let mut codecs: BTreeMap<(u16, String), Result<Codec, MessageError>> = BTreeMap::new();
    let mut counts: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    let mut out = std::io::BufWriter::new(std::io::stdout());
    let mut printed = 0usize;
    let mut failed: Option<std::io::Error> = None;
    let kind = SourceKind::detect(path)?;
    let read = logs::read_messages(path, kind, &mut |channel, message| {
        if (!topics.is_empty() && !topics.contains(&channel.topic))
            || limit.is_some_and(|l| printed >= l)
            || failed.is_some()
        {
            return;
        }
        let codec = codecs
            .entry((channel.id, channel.topic.clone()))
            .or_insert_with(|| channel.codec());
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
                line["error"] = error.to_string().into();
            }
        }
        printed += 1;
        if let Err(e) = writeln!(out, "{line}") {
            failed = Some(e);
        }
    })?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    out.flush()?;
    for warning in &read.warnings {
        eprintln!("{warning}");
    }
    for (topic, (ok, failed)) in &counts {
        eprintln!("{topic}: {ok} decoded, {failed} not decoded");
    }
    if let Some(why) = read.truncated {
        eprintln!("truncated: {why}");
    }
    let (decoded, undecoded) = counts
        .values()
        .fold((0, 0), |(ok, bad), (o, b)| (ok + o, bad + b));
    anyhow::ensure!(
        decoded > 0 || undecoded == 0,
        "{}: none of its {undecoded} messages could be decoded (each line above says why)",
        path.display()
    );
    Ok(())
}
