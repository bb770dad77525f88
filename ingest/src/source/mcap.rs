//! MCAP files, streamed record by record (memory bounded by one chunk): channels, schemas, messages,
//! attachments and metadata. A truncated or damaged file yields every complete record before the
//! damage and is marked truncated; a file that is not MCAP at all is an error.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader};

use crate::{Error, Result};

/// The magic bytes an MCAP file starts with.
pub const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A schema as the file declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapSchema {
    /// Schema id.
    pub id: u16,
    /// Type name, for example `geometry_msgs/msg/Pose`.
    pub name: String,
    /// `ros2msg`, `ros1msg`, `jsonschema`, ...
    pub encoding: String,
    /// The definition text (or bytes).
    pub data: Vec<u8>,
}

/// A channel (topic) as the file declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapChannel {
    /// Channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// `cdr`, `ros1`, `json`, ...
    pub message_encoding: String,
    /// The schema, when the channel has one (id 0 means none).
    pub schema: Option<McapSchema>,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
}

/// One message record, borrowed from the reader's buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawMessage<'a> {
    /// The channel it was published on.
    pub channel_id: u16,
    /// Publisher sequence number.
    pub sequence: u32,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Publish time, ns.
    pub publish_time_ns: u64,
    /// Serialized payload.
    pub data: &'a [u8],
}

/// An attachment, listed without its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachmentInfo {
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Size in bytes.
    pub size: usize,
}

/// What a pass over an MCAP file saw besides the messages.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct McapScan {
    /// Channels by id.
    pub channels: BTreeMap<u16, McapChannel>,
    /// Attachments in file order.
    pub attachments: Vec<AttachmentInfo>,
    /// Metadata records (name, key-values) in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Messages whose channel was never declared.
    pub orphan_messages: u64,
    /// Why reading stopped early, when the file is truncated or damaged after its first records.
    pub truncated: Option<String>,
}

/// Whether `path` starts with the MCAP magic.
pub fn is_mcap(path: &Path) -> bool {
    let mut head = [0u8; 8];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok()
        && head == MAGIC
}

/// Streams every record of the file (memory bounded by one chunk); `on_message` sees each message with
/// its channel, in file order.
pub fn read(
    path: &Path,
    mut on_message: impl FnMut(&McapChannel, RawMessage<'_>) -> Result<()>,
) -> Result<McapScan> {
    let mut file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    if !is_mcap(path) {
        return Err(Error::input(
            path,
            "not an MCAP file (it does not start with the MCAP magic bytes)",
        ));
    }
    let mut reader = LinearReader::new();
    let mut scan = McapScan::default();
    let mut schemas: BTreeMap<u16, McapSchema> = BTreeMap::new();
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = file
                    .read(reader.insert(need))
                    .map_err(|e| Error::input(path, format!("read failed: {e}")))?;
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(e) => {
                scan.truncated = Some(e.to_string());
                break;
            }
        };
        let record = match mcap::parse_record(opcode, data) {
            Ok(record) => record,
            Err(e) => {
                scan.truncated = Some(format!("record with opcode {opcode:#04x}: {e}"));
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                let schema = McapSchema {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned(),
                };
                schemas.insert(schema.id, schema);
            }
            Record::Channel(channel) => {
                let schema = schemas.get(&channel.schema_id).cloned();
                scan.channels.insert(
                    channel.id,
                    McapChannel {
                        id: channel.id,
                        topic: channel.topic,
                        message_encoding: channel.message_encoding,
                        schema,
                        metadata: channel.metadata,
                    },
                );
            }
            Record::Message { header, data } => match scan.channels.get(&header.channel_id) {
                Some(channel) => on_message(
                    channel,
                    RawMessage {
                        channel_id: header.channel_id,
                        sequence: header.sequence,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: &data,
                    },
                )?,
                None => scan.orphan_messages += 1,
            },
            Record::Attachment { header, data, .. } => scan.attachments.push(AttachmentInfo {
                name: header.name,
                media_type: header.media_type,
                log_time_ns: header.log_time,
                size: data.len(),
            }),
            Record::Metadata(m) => scan.metadata.push((m.name, m.metadata)),
            // The summary section is read on to the end magic, so damage there is reported too.
            _ => {}
        }
    }
    Ok(scan)
}

/// Per-topic counts and times, for `dpdata inspect`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TopicSummary {
    /// Messages read.
    pub messages: u64,
    /// First log time, ns.
    pub first_ns: u64,
    /// Last log time, ns.
    pub last_ns: u64,
}

/// Reads the whole file and summarizes it per channel.
pub fn summarize(path: &Path) -> Result<(McapScan, BTreeMap<u16, TopicSummary>)> {
    let mut topics: BTreeMap<u16, TopicSummary> = BTreeMap::new();
    let scan = read(path, |_, message| {
        let t = topics.entry(message.channel_id).or_insert(TopicSummary {
            first_ns: u64::MAX,
            ..TopicSummary::default()
        });
        t.messages += 1;
        t.first_ns = t.first_ns.min(message.log_time_ns);
        t.last_ns = t.last_ns.max(message.log_time_ns);
        Ok(())
    })?;
    Ok((scan, topics))
}
