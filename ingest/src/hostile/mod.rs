//! Hostile input: every reader `dpdata` runs on untrusted bytes, as a function of one byte slice, and
//! a seeded mutator. The `cargo fuzz` targets (`fuzz/`) and the smoke run of `make test`
//! (`ingest/tests/hostile.rs`) call these. A reader may refuse any input; it must never panic, hang,
//! or allocate more than the input can justify.

mod folders;

pub use folders::{
    av1_video, config, lerobot, lerobot_check, lerobot_template, zarr, zarr_template, Template,
    AV1_SIDE,
};

use std::collections::BTreeMap;
use std::path::Path;

use dpdata_core::rng::Rng;

use crate::message::definition::{Dialect, Registry};
use crate::message::path::FieldPath;
use crate::message::{Codec, Extractor};
use crate::source::mcap::{self, McapChannel, McapSchema};

/// What a reader made of an input: messages (or values) read and how many decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outcome {
    /// Messages (records, rows) read.
    pub read: u64,
    /// Of those, how many decoded.
    pub decoded: u64,
}

/// The name hostile byte slices are read under (errors name it like a file).
const NAME: &str = "<fuzz input>";

/// An MCAP file: every record, and every message decoded whole (as `dpdata cat` does) by its
/// channel's codec; a file damaged after its first records is refused with the reason.
pub fn mcap(data: &[u8]) -> Result<Outcome, String> {
    let mut outcome = Outcome::default();
    let mut codecs: BTreeMap<u16, Option<Codec>> = BTreeMap::new();
    let scan = mcap::read_stream(
        std::io::Cursor::new(data),
        data.len() as u64,
        Path::new(NAME),
        |channel, message| {
            outcome.read += 1;
            let codec = codecs
                .entry(channel.id)
                .or_insert_with(|| channel.codec().ok());
            if let Some(codec) = codec {
                outcome.decoded += u64::from(codec.decode_json(message.data).is_ok());
            }
            Ok(())
        },
    )
    .map_err(|e| e.to_string())?;
    match scan.truncated {
        Some(why) => Err(why),
        None => Ok(outcome),
    }
}

/// Splits `[u32 LE length][head][tail]`; a short input gives an empty head.
fn split_prefixed(data: &[u8]) -> (&[u8], &[u8]) {
    let Some((length, rest)) = data.split_first_chunk::<4>() else {
        return (&[], data);
    };
    rest.split_at((u32::from_le_bytes(*length) as usize).min(rest.len()))
}

/// A ROS message with its schema: `[dialect byte: even ROS 2 CDR, odd ROS 1][u32 LE length][the
/// definition text][the payload]`, decoded whole and through the first field's path.
pub fn ros_message(data: &[u8]) -> Result<Outcome, String> {
    let Some((&dialect, rest)) = data.split_first() else {
        return Err("empty input".into());
    };
    let (definition, payload) = split_prefixed(rest);
    let (encoding, schema_encoding) = if dialect.is_multiple_of(2) {
        ("cdr", "ros2msg")
    } else {
        ("ros1", "ros1msg")
    };
    let codec = Codec::for_channel(
        encoding,
        Some(("fuzz_msgs/msg/Root", schema_encoding, definition)),
    )
    .map_err(|e| e.to_string())?;
    decode_with_paths(codec, payload)
}

/// Decodes `payload` whole and through a path to every root field, counting what decoded.
fn decode_with_paths(codec: Codec, payload: &[u8]) -> Result<Outcome, String> {
    let whole = codec.decode_json(payload);
    let paths: Vec<FieldPath> = match &codec {
        Codec::Ros { registry, .. } => registry
            .root_def()
            .fields
            .iter()
            .filter_map(|f| FieldPath::parse(&f.name).ok())
            .collect(),
        Codec::Json => Vec::new(),
    };
    let mut decoded = u64::from(whole.is_ok());
    for path in paths {
        // A path to a string field is refused when compiled; the others must extract or fail cleanly.
        if let Ok(extractor) = Extractor::new(codec.clone(), vec![path]) {
            decoded += u64::from(extractor.extract(payload).is_ok());
        }
    }
    Ok(Outcome { read: 1, decoded })
}

/// A JSON message: `[u32 LE length][a field path][the message]`, decoded whole and through the path.
pub fn json_message(data: &[u8]) -> Result<Outcome, String> {
    let (path, message) = split_prefixed(data);
    let whole = Codec::Json.decode_json(message);
    let mut decoded = u64::from(whole.is_ok());
    let path = std::str::from_utf8(path).map_err(|e| e.to_string())?;
    let path = FieldPath::parse(path).map_err(|e| e.to_string())?;
    let extractor = Extractor::new(Codec::Json, vec![path]).map_err(|e| e.to_string())?;
    decoded += u64::from(extractor.extract(message).is_ok());
    Ok(Outcome { read: 1, decoded })
}

/// A message definition, parsed in both dialects.
pub fn definition(data: &[u8]) -> Result<Outcome, String> {
    let text = std::str::from_utf8(data).map_err(|e| e.to_string())?;
    let mut outcome = Outcome::default();
    for dialect in [Dialect::Ros2, Dialect::Ros1] {
        outcome.read += 1;
        outcome.decoded += u64::from(Registry::parse("fuzz_msgs/Root", text, dialect).is_ok());
    }
    Ok(outcome)
}

/// A batch as the bag bridge hands it over: `[serialization byte: even CDR, odd ROS 1][u32 LE length]
/// [the connection's definition][messages, each `[u32 LE length][payload]`]`, each message decoded by
/// the connection's codec as a bag read decodes it.
pub fn bag_batch(data: &[u8]) -> Result<Outcome, String> {
    let Some((&serialization, rest)) = data.split_first() else {
        return Err("empty input".into());
    };
    let (definition, mut messages) = split_prefixed(rest);
    let ros1 = serialization % 2 == 1;
    let channel = McapChannel {
        id: 1,
        topic: "/fuzz".into(),
        message_encoding: if ros1 { "ros1" } else { "cdr" }.into(),
        schema: Some(std::sync::Arc::new(McapSchema {
            id: 1,
            name: "fuzz_msgs/msg/Root".into(),
            encoding: if ros1 { "ros1msg" } else { "ros2msg" }.into(),
            data: definition.to_vec(),
        })),
        metadata: BTreeMap::new(),
    };
    let codec = channel.codec().map_err(|e| e.to_string())?;
    let mut outcome = Outcome::default();
    while let Some((length, rest)) = messages.split_first_chunk::<4>() {
        let length = (u32::from_le_bytes(*length) as usize).min(rest.len());
        let (payload, next) = rest.split_at(length);
        outcome.read += 1;
        outcome.decoded += u64::from(codec.decode_json(payload).is_ok());
        messages = next;
    }
    Ok(outcome)
}

/// Values a mutation writes over a length or count field: each one a classic way to lie.
const HOSTILE_WORDS: [u64; 8] = [
    u64::MAX,
    1 << 63,
    1 << 62,
    549_755_813_888,
    0xFFFF_FFFF,
    0x7FFF_FFFF,
    0x8000,
    0,
];

/// One seeded mutation of `seed` (1 to 4 edits: bit flips, a word overwritten with a hostile
/// length, a truncation, inserted or deleted bytes, a range spliced in from `donor`, a range
/// repeated). The same seed bytes, donor and generator state give the same bytes.
pub fn mutate(seed: &[u8], donor: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut data = seed.to_vec();
    let edits = 1 + rng.next_u64() % 4;
    for _ in 0..edits {
        let len = data.len();
        let at = |rng: &mut Rng| (rng.next_u64() % (len as u64 + 1)) as usize;
        match rng.next_u64() % 7 {
            0 if len > 0 => {
                for _ in 0..1 + rng.next_u64() % 8 {
                    let i = (rng.next_u64() % len as u64) as usize;
                    data[i] ^= 1 << (rng.next_u64() % 8);
                }
            }
            1 if len >= 8 => {
                let i = (rng.next_u64() % (len as u64 - 7)) as usize;
                let word = HOSTILE_WORDS[(rng.next_u64() % HOSTILE_WORDS.len() as u64) as usize];
                let width = if rng.next_u64().is_multiple_of(2) {
                    8
                } else {
                    4
                };
                data[i..i + width].copy_from_slice(&word.to_le_bytes()[..width]);
            }
            2 => data.truncate(at(rng)),
            3 => {
                let i = at(rng);
                let count = 1 + rng.next_u64() % 16;
                let bytes: Vec<u8> = (0..count).map(|_| rng.next_u64() as u8).collect();
                data.splice(i..i, bytes);
            }
            4 if len > 0 => {
                let i = at(rng).min(len - 1);
                let end = (i + 1 + (rng.next_u64() % 64) as usize).min(len);
                data.drain(i..end);
            }
            5 if !donor.is_empty() => {
                let from = (rng.next_u64() % donor.len() as u64) as usize;
                let end = (from + 1 + (rng.next_u64() % 256) as usize).min(donor.len());
                let i = at(rng);
                data.splice(i..i, donor[from..end].iter().copied());
            }
            6 if len > 0 => {
                let from = at(rng).min(len - 1);
                let end = (from + 1 + (rng.next_u64() % 64) as usize).min(len);
                let copy = data[from..end].to_vec();
                let i = at(rng);
                data.splice(i..i, copy);
            }
            _ => data.push(rng.next_u64() as u8),
        }
    }
    data
}

/// Builds a [`ros_message`] or [`bag_batch`] input: `tag`, then the definition, then `payload`.
pub fn with_definition(tag: u8, definition: &str, payload: &[u8]) -> Vec<u8> {
    let mut data = vec![tag];
    data.extend(prefixed(definition.as_bytes()));
    data.extend(payload);
    data
}

/// `bytes` after its length as a u32 LE (the framing [`json_message`] and [`bag_batch`] read).
pub fn prefixed(bytes: &[u8]) -> Vec<u8> {
    let length = u32::try_from(bytes.len()).unwrap_or(u32::MAX);
    let mut data = length.to_le_bytes().to_vec();
    data.extend(&bytes[..length as usize]);
    data
}

/// Definitions that once made a walk over the types exponential, unbounded or too deep, or declare
/// arrays no message can hold: `(name, definition text)`.
pub fn hostile_definitions() -> Vec<(&'static str, String)> {
    let diamond = {
        let mut text = String::from("fuzz_msgs/T0 a\nfuzz_msgs/T0 b\n");
        for level in 0..40 {
            text.push_str(&format!(
                "===\nMSG: fuzz_msgs/T{level}\nfuzz_msgs/T{next} a\nfuzz_msgs/T{next} b\n",
                next = level + 1
            ));
        }
        text.push_str("===\nMSG: fuzz_msgs/T40\nfloat64 x\n");
        text
    };
    let chain = {
        let mut text = String::from("fuzz_msgs/C0 next\n");
        for level in 0..20_000 {
            text.push_str(&format!(
                "===\nMSG: fuzz_msgs/C{level}\nfuzz_msgs/C{} next\n",
                level + 1
            ));
        }
        text.push_str("===\nMSG: fuzz_msgs/C20000\nfloat64 x\n");
        text
    };
    vec![
        ("diamond of 40 levels", diamond),
        ("chain of 20000 types", chain),
        (
            "huge fixed array",
            "float64[4611686018427387904] x\n".into(),
        ),
        (
            "huge fixed array of messages",
            "fuzz_msgs/P[2305843009213693952] p\n===\nMSG: fuzz_msgs/P\nfloat64 x\nfloat64 y\n"
                .into(),
        ),
        (
            "sequence and string",
            "float64[] x\nstring s\nuint8[] b\n".into(),
        ),
        (
            "fixed array of an empty type",
            "fuzz_msgs/E[1000000000000] e\n===\nMSG: fuzz_msgs/E\n".into(),
        ),
    ]
}
