//! MCAP files, streamed record by record (memory bounded by one chunk): channels, schemas, messages,
//! attachments and metadata. A truncated or damaged file yields every complete record before the
//! damage and is marked truncated; a file that is not MCAP at all is an error.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::{
    indexed_reader::ReadOrder, IndexedReadEvent, IndexedReader, IndexedReaderOptions,
    SummaryReadEvent, SummaryReader, SummaryReaderOptions,
};

use super::mcap_lengths::Damage;
use super::{mcap_chunk, mcap_lengths};
use crate::kind::MCAP_MAGIC as MAGIC;
use crate::message::{Codec, MessageError};
use crate::{Error, Result};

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
    /// The schema, when the channel has one (id 0 means none); shared by the channels that use it.
    pub schema: Option<Arc<McapSchema>>,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
}

impl McapChannel {
    /// The codec of the channel's messages (a bag connection shown as a channel too), or why it
    /// has none.
    pub fn codec(&self) -> std::result::Result<Codec, MessageError> {
        let schema = self
            .schema
            .as_ref()
            .map(|s| (s.name.as_str(), s.encoding.as_str(), s.data.as_slice()));
        Codec::for_channel(&self.message_encoding, schema)
    }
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

impl<'a> RawMessage<'a> {
    fn new(header: &mcap::records::MessageHeader, data: &'a [u8]) -> RawMessage<'a> {
        RawMessage {
            channel_id: header.channel_id,
            sequence: header.sequence,
            log_time_ns: header.log_time,
            publish_time_ns: header.publish_time,
            data,
        }
    }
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
    /// Messages per channel as the summary's statistics declare them, when the read went through the
    /// chunk indexes (which skip the channels nobody asked for).
    pub declared_counts: Option<BTreeMap<u16, u64>>,
}

/// How much larger than the file a record may be once decompressed: zstd and lz4 reach a few
/// hundred on images and point clouds; a length beyond this is damage, refused before it is allocated.
const DECOMPRESSION_RATIO_LIMIT: u64 = 1024;

/// Records of at most this size are allowed in any file, however small (a short log of one large
/// image compressed from zeros).
const SMALL_FILE_RECORD_ALLOWANCE: u64 = 64 << 20;

/// The largest record (or decompressed chunk) a file of `file_len` bytes can honestly hold.
pub fn record_length_limit(file_len: u64) -> usize {
    let limit = file_len
        .saturating_mul(DECOMPRESSION_RATIO_LIMIT)
        .max(SMALL_FILE_RECORD_ALLOWANCE);
    usize::try_from(limit).unwrap_or(usize::MAX)
}

/// An open MCAP file and its size.
struct Opened {
    file: File,
    len: u64,
}

/// Opens `path`, checking it is an MCAP file.
fn open(path: &Path) -> Result<Opened> {
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    if !crate::kind::is_mcap(path) {
        return Err(Error::input(
            path,
            "not an MCAP file (it does not start with the MCAP magic bytes)",
        ));
    }
    let len = file
        .metadata()
        .map_err(|e| Error::input(path, format!("cannot stat: {e}")))?
        .len();
    Ok(Opened { file, len })
}

/// Streams every record of the file (memory bounded by one chunk); `on_message` sees each message with
/// its channel, in file order.
pub fn read(
    path: &Path,
    on_message: impl FnMut(&McapChannel, RawMessage<'_>) -> Result<()>,
) -> Result<McapScan> {
    let Opened { file, len } = open(path)?;
    read_stream(std::io::BufReader::new(file), len, path, on_message)
}

/// Like [`read`], from any byte source of `len` bytes (`path` is the file errors name).
pub fn read_stream(
    mut file: impl Read + Seek,
    len: u64,
    path: &Path,
    on_message: impl FnMut(&McapChannel, RawMessage<'_>) -> Result<()>,
) -> Result<McapScan> {
    let limit = record_length_limit(len);
    // Chunks come out whole and are decompressed here (see `mcap_chunk`).
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(limit)
            .with_emit_chunks(true),
    );
    let mut records = Records {
        scan: McapScan::default(),
        schemas: BTreeMap::new(),
        on_message,
    };
    // Where the next record starts: after the magic, then after each record (opcode, length, data).
    let mut offset = MAGIC.len() as u64;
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
                records.scan.truncated = Some(e.to_string());
                records.salvage_cut_chunk(&mut file, offset, len, limit, path)?;
                break;
            }
        };
        offset += 9 + data.len() as u64;
        if let Err(why) = records.record(opcode, data, limit)? {
            records.scan.truncated = Some(why.to_string());
            break;
        }
    }
    Ok(records.scan)
}

/// The state of one pass over a file's records.
struct Records<F> {
    scan: McapScan,
    schemas: BTreeMap<u16, Arc<McapSchema>>,
    on_message: F,
}

impl<F: FnMut(&McapChannel, RawMessage<'_>) -> Result<()>> Records<F> {
    /// Takes one record (a chunk: every record inside it); `Ok(Err(why))` when the file is damaged
    /// there, so reading stops.
    fn record(
        &mut self,
        opcode: u8,
        data: &[u8],
        limit: usize,
    ) -> Result<std::result::Result<(), Damage>> {
        if opcode == CHUNK {
            let chunk = match mcap_chunk::decompress(data, limit) {
                Ok(chunk) => chunk,
                Err(why) => return Ok(Err(why)),
            };
            return self.chunk(&chunk);
        }
        if let Err(why) = mcap_lengths::check(opcode, data) {
            return Ok(Err(why));
        }
        let record = match mcap::parse_record(opcode, data) {
            Ok(record) => record,
            Err(e) => {
                return Ok(Err(Damage::Unparsed {
                    opcode,
                    reason: e.to_string(),
                }))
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
                self.schemas.insert(schema.id, Arc::new(schema));
            }
            Record::Channel(channel) => {
                let schema = self.schemas.get(&channel.schema_id).cloned();
                self.scan.channels.insert(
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
            Record::Message { header, data } => match self.scan.channels.get(&header.channel_id) {
                Some(channel) => (self.on_message)(channel, RawMessage::new(&header, &data))?,
                None => self.scan.orphan_messages += 1,
            },
            Record::Attachment { header, data, .. } => self.scan.attachments.push(AttachmentInfo {
                name: header.name,
                media_type: header.media_type,
                log_time_ns: header.log_time,
                size: data.len(),
            }),
            Record::Metadata(m) => self.scan.metadata.push((m.name, m.metadata)),
            // The summary section is read on to the end magic, so damage there is reported too.
            _ => {}
        }
        Ok(Ok(()))
    }

    /// Takes every complete record of a decompressed chunk; a cut chunk's last partial record ends it.
    fn chunk(
        &mut self,
        chunk: &mcap_chunk::ChunkRecords,
    ) -> Result<std::result::Result<(), Damage>> {
        for record in mcap_lengths::records(&chunk.records) {
            let why = match record {
                // The spec allows no chunk in a chunk; refusing one keeps this recursion one deep.
                Ok((CHUNK, _)) => Damage::NestedChunk,
                Ok((opcode, data)) => match self.record(opcode, data, usize::MAX)? {
                    Ok(()) => continue,
                    Err(why) => why,
                },
                Err(_) if chunk.cut.is_some() => break,
                Err(why) => why,
            };
            return Ok(Err(Damage::InChunk(Box::new(why))));
        }
        Ok(chunk
            .cut
            .clone()
            .map_or(Ok(()), |cut| Err(Damage::ChunkCut(cut))))
    }

    /// After the reader stopped at `offset`: when a chunk starts there, cut short, its records that
    /// still decompress are taken, and the truncation says so.
    fn salvage_cut_chunk(
        &mut self,
        file: &mut (impl Read + Seek),
        offset: u64,
        len: u64,
        limit: usize,
        path: &Path,
    ) -> Result<()> {
        if len.saturating_sub(offset) <= 9 {
            return Ok(());
        }
        let mut tail = Vec::new();
        file.seek(SeekFrom::Start(offset))
            .and_then(|_| file.by_ref().take(len - offset).read_to_end(&mut tail))
            .map_err(|e| Error::input(path, format!("read failed: {e}")))?;
        if tail[0] != CHUNK {
            return Ok(());
        }
        let before = self.scan.channels.len();
        let chunk = match mcap_chunk::decompress(&tail[9..], limit) {
            Ok(chunk) => chunk,
            Err(_) => return Ok(()),
        };
        let outcome = self.chunk(&chunk)?;
        let why = outcome.err().map(|e| e.to_string()).unwrap_or_default();
        self.scan.truncated = Some(format!(
            "the file is cut inside the chunk at byte {offset}: the messages its first {} decompressed bytes hold were read{} ({why})",
            chunk.records.len(),
            if self.scan.channels.len() > before { ", with the channels declared there" } else { "" }
        ));
        Ok(())
    }
}

/// The opcode of a chunk record.
const CHUNK: u8 = 0x06;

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

/// Reads the summary section through seeks (the data section is not touched); `None` when the file
/// has no summary or it cannot be read (a truncated file has no footer).
fn read_summary(file: &mut File, len: u64) -> Option<mcap::Summary> {
    summary_lengths_fit(file, len)?;
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(len)
            .with_record_length_limit(record_length_limit(len)),
    );
    while let Some(event) = reader.next_event() {
        match event.ok()? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n)).ok()?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let position = file.seek(to).ok()?;
                reader.notify_seeked(position);
            }
        }
    }
    reader.finish()
}

/// The footer record and the end magic: the last bytes of a complete file.
const FOOTER_AND_MAGIC: u64 = 1 + 8 + 20 + 8;

/// Checks every length inside the summary section's records (see [`mcap_lengths`]) before the
/// summary reader parses them; `None` when the file has no summary or one lies.
fn summary_lengths_fit(file: &mut File, len: u64) -> Option<()> {
    let footer = len.checked_sub(FOOTER_AND_MAGIC)?;
    let mut start = [0u8; 8];
    file.seek(SeekFrom::Start(footer + 9)).ok()?;
    file.read_exact(&mut start).ok()?;
    let start = u64::from_le_bytes(start);
    if start == 0 || start > footer {
        return None;
    }
    let mut section = vec![0u8; usize::try_from(footer - start).ok()?];
    file.seek(SeekFrom::Start(start)).ok()?;
    file.read_exact(&mut section).ok()?;
    for record in mcap_lengths::records(&section) {
        let (opcode, data) = record.ok()?;
        mcap_lengths::check(opcode, data).ok()?;
    }
    file.seek(SeekFrom::Start(0)).ok()?;
    Some(())
}

/// How an indexed read went.
#[derive(Debug, Clone, PartialEq)]
pub enum IndexedRead {
    /// Every message on the topics, in log-time order.
    Read(McapScan),
    /// The summary cannot serve this read (why); messages may already have been passed on, so the
    /// caller starts over with [`read`].
    Unusable(String),
}

fn channel_of(channel: &mcap::Channel<'_>) -> McapChannel {
    McapChannel {
        id: channel.id,
        topic: channel.topic.clone(),
        message_encoding: channel.message_encoding.clone(),
        schema: channel.schema.as_ref().map(|s| {
            Arc::new(McapSchema {
                id: s.id,
                name: s.name.clone(),
                encoding: s.encoding.clone(),
                data: s.data.to_vec(),
            })
        }),
        metadata: channel.metadata.clone(),
    }
}

/// Streams the messages on `topics` in log-time order through the summary's chunk indexes, reading only
/// the chunks that hold them (memory bounded by the chunks that overlap in time). The summary is used
/// only when it is complete: statistics with per-channel counts, every indexed channel declared, and
/// the count read back equal to the count declared.
pub fn read_indexed(
    path: &Path,
    topics: &[&str],
    mut on_message: impl FnMut(&McapChannel, RawMessage<'_>) -> Result<()>,
) -> Result<IndexedRead> {
    let Opened { mut file, len } = open(path)?;
    let unusable = |why: String| Ok(IndexedRead::Unusable(why));
    let Some(summary) = read_summary(&mut file, len) else {
        return unusable("no readable summary section".into());
    };
    let Some(stats) = &summary.stats else {
        return unusable("the summary has no statistics".into());
    };
    if summary.chunk_indexes.is_empty() || stats.channel_message_counts.is_empty() {
        return unusable("the summary has no chunk indexes or no per-channel counts".into());
    }
    let undeclared = summary
        .chunk_indexes
        .iter()
        .flat_map(|c| c.message_index_offsets.keys())
        .find(|id| !summary.channels.contains_key(id));
    if let Some(id) = undeclared {
        return unusable(format!(
            "a chunk index lists channel {id}, which the summary does not declare"
        ));
    }
    let channels: BTreeMap<u16, McapChannel> = summary
        .channels
        .iter()
        .map(|(id, c)| (*id, channel_of(c)))
        .collect();
    let wanted: BTreeSet<u16> = channels
        .values()
        .filter(|c| topics.contains(&c.topic.as_str()))
        .map(|c| c.id)
        .collect();
    let expected: u64 = wanted
        .iter()
        .map(|id| stats.channel_message_counts.get(id).copied().unwrap_or(0))
        .sum();
    let options = IndexedReaderOptions::new()
        .with_order(ReadOrder::LogTime)
        .include_topics(topics.iter().map(|t| t.to_string()))
        .with_record_length_limit(record_length_limit(len));
    let mut reader = match IndexedReader::new_with_options(&summary, options) {
        Ok(reader) => reader,
        Err(e) => return unusable(format!("chunk indexes: {e}")),
    };
    let mut chunk = Vec::new();
    let mut yielded = 0u64;
    while let Some(event) = reader.next_event() {
        let request = match event {
            Err(e) => return unusable(format!("indexed read: {e}")),
            Ok(IndexedReadEvent::ReadChunkRequest { offset, length }) => (offset, length),
            Ok(IndexedReadEvent::Message { header, data }) => {
                let Some(channel) = channels.get(&header.channel_id) else {
                    return unusable(format!(
                        "a message on undeclared channel {}",
                        header.channel_id
                    ));
                };
                yielded += 1;
                on_message(channel, RawMessage::new(&header, data))?;
                continue;
            }
        };
        let (offset, length) = request;
        if offset.saturating_add(length as u64) > len {
            return unusable(format!(
                "a chunk index points at {length} bytes from offset {offset}, past the end of the file ({len} bytes)"
            ));
        }
        chunk.resize(length, 0);
        let read = file
            .seek(SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(&mut chunk));
        if let Err(e) = read {
            return unusable(format!("reading the chunk at {offset}: {e}"));
        }
        if let Err(e) = reader.insert_chunk_record_data(offset, &chunk) {
            return unusable(format!("the chunk at {offset}: {e}"));
        }
    }
    if yielded != expected {
        return unusable(format!(
            "the chunk indexes gave {yielded} messages where the statistics declare {expected}"
        ));
    }
    Ok(IndexedRead::Read(McapScan {
        channels,
        declared_counts: Some(stats.channel_message_counts.clone()),
        ..McapScan::default()
    }))
}
