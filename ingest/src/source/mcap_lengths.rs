//! The lengths inside MCAP records, checked before the `mcap` crate parses them: it allocates a
//! string or byte field by the length the file declares (a 4 GiB string in a 40-byte record), so every
//! length prefix must fit in the bytes its record has.

/// One field of a record, in wire order.
#[derive(Clone, Copy)]
enum Field {
    /// Fixed-size bytes (integers, a CRC).
    Fixed(usize),
    /// A u32 length, then that many bytes (strings, `Schema.data`).
    Bytes32,
    /// A u64 length, then that many bytes (`Attachment.data`).
    Bytes64,
    /// A u32 byte length, then string -> string entries.
    StringMap,
    /// A u32 byte length, then fixed-size entries.
    FixedMap(usize),
    /// Everything left (`Message.data`).
    Rest,
}

use Field::{Bytes32, Bytes64, Fixed, FixedMap, Rest, StringMap};

/// The record a length belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordAt {
    /// A record of this opcode.
    Opcode(u8),
    /// A record of the summary section (or of a chunk), before its opcode is known to be good.
    Summary,
    /// The header of a chunk record.
    ChunkHeader,
}

impl std::fmt::Display for RecordAt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecordAt::Opcode(opcode) => write!(f, "record with opcode {opcode:#04x}"),
            RecordAt::Summary => f.write_str("summary record"),
            RecordAt::ChunkHeader => f.write_str("chunk header"),
        }
    }
}

/// Why an MCAP file cannot be read past a point: every record before it was taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Damage {
    /// The record ends inside a length prefix.
    #[error("{0}: the record ends inside a length")]
    CutLength(RecordAt),
    /// A length that does not fit in memory's address width.
    #[error("{0}: a length past usize")]
    HugeLength(RecordAt),
    /// A length prefix that runs past the bytes its record has.
    #[error("{record}: a length of {length} bytes where the record has {left} left")]
    LengthPastEnd {
        /// The record.
        record: RecordAt,
        /// The length it declares.
        length: usize,
        /// The bytes it has left.
        left: usize,
    },
    /// A map whose byte length is not a whole number of entries.
    #[error("{record}: a map of {bytes} bytes in {entry}-byte entries")]
    MapEntries {
        /// The record.
        record: RecordAt,
        /// The map's byte length.
        bytes: usize,
        /// The size of one entry.
        entry: usize,
    },
    /// A record whose lengths fit but whose contents the `mcap` crate refuses.
    #[error("record with opcode {opcode:#04x}: {reason}")]
    Unparsed {
        /// The record's opcode.
        opcode: u8,
        /// The parser's message.
        reason: String,
    },
    /// A chunk record too short for its header.
    #[error("the chunk record ends inside its header")]
    ChunkHeader,
    /// A chunk's compression name that is not text.
    #[error("the chunk's compression name is not UTF-8")]
    CompressionName,
    /// A chunk compression dpdata does not read.
    #[error("chunk compression `{0}` is not supported (zstd, lz4 or none)")]
    Compression(String),
    /// A chunk declaring more uncompressed bytes than the file could hold.
    #[error(
        "a chunk declares {declared} bytes uncompressed, more than the {limit} this file can hold"
    )]
    ChunkTooLarge {
        /// The uncompressed size it declares.
        declared: usize,
        /// The most this file can decompress to.
        limit: usize,
    },
    /// A chunk record inside a chunk, which the spec does not allow.
    #[error("a chunk record inside a chunk")]
    NestedChunk,
    /// Damage found among a chunk's records.
    #[error("inside a chunk: {0}")]
    InChunk(Box<Damage>),
    /// A chunk that gives fewer records than it declares (its prefix was taken).
    #[error("{0}")]
    ChunkCut(ChunkCut),
}

/// How a chunk falls short of what it declares.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChunkCut {
    /// The file ends inside the chunk's compressed bytes.
    #[error("the chunk is cut after {available} of its {declared} compressed bytes")]
    Compressed {
        /// Compressed bytes present.
        available: usize,
        /// Compressed bytes declared.
        declared: usize,
    },
    /// The compressed bytes stop decompressing.
    #[error("the chunk does not decompress past {at} bytes: {reason}")]
    Decompress {
        /// Bytes decompressed.
        at: usize,
        /// The decompressor's message.
        reason: String,
    },
    /// The chunk decompresses to fewer bytes than it declares.
    #[error("the chunk decompresses to {got} of the {declared} bytes it declares")]
    Short {
        /// Bytes decompressed.
        got: usize,
        /// Bytes declared.
        declared: usize,
    },
}

/// The layout of each record type the `mcap` crate parses with lengths inside (MCAP spec, v0).
fn layout(opcode: u8) -> &'static [Field] {
    match opcode {
        0x01 => &[Bytes32, Bytes32],
        0x03 => &[Fixed(2), Bytes32, Bytes32, Bytes32],
        0x04 => &[Fixed(4), Bytes32, Bytes32, StringMap],
        0x05 => &[Fixed(22), Rest],
        0x07 => &[Fixed(2), FixedMap(16)],
        0x08 => &[Fixed(32), FixedMap(10), Fixed(8), Bytes32, Fixed(16)],
        0x09 => &[Fixed(16), Bytes32, Bytes32, Bytes64, Fixed(4)],
        0x0A => &[Fixed(40), Bytes32, Bytes32],
        0x0B => &[Fixed(42), FixedMap(10)],
        0x0C => &[Bytes32, StringMap],
        0x0D => &[Fixed(16), Bytes32],
        _ => &[Rest],
    }
}

/// Takes a little-endian length of `width` bytes off `data`.
pub(super) fn length(data: &mut &[u8], width: usize, what: RecordAt) -> Result<usize, Damage> {
    if data.len() < width {
        return Err(Damage::CutLength(what));
    }
    let (head, rest) = data.split_at(width);
    *data = rest;
    let mut bytes = [0u8; 8];
    bytes[..width].copy_from_slice(head);
    usize::try_from(u64::from_le_bytes(bytes)).map_err(|_| Damage::HugeLength(what))
}

/// Takes `n` bytes off `data`, or says the length lies.
pub(super) fn skip<'a>(data: &mut &'a [u8], n: usize, what: RecordAt) -> Result<&'a [u8], Damage> {
    if n > data.len() {
        return Err(Damage::LengthPastEnd {
            record: what,
            length: n,
            left: data.len(),
        });
    }
    let (head, rest) = data.split_at(n);
    *data = rest;
    Ok(head)
}

/// Checks every length inside a record of type `opcode` against the record's size.
pub fn check(opcode: u8, mut data: &[u8]) -> Result<(), Damage> {
    let what = RecordAt::Opcode(opcode);
    for field in layout(opcode) {
        match *field {
            Fixed(n) => {
                skip(&mut data, n, what)?;
            }
            Bytes32 | Bytes64 => {
                let n = length(
                    &mut data,
                    if matches!(field, Bytes32) { 4 } else { 8 },
                    what,
                )?;
                skip(&mut data, n, what)?;
            }
            FixedMap(entry) => {
                let n = length(&mut data, 4, what)?;
                let entries = skip(&mut data, n, what)?;
                if entries.len() % entry != 0 {
                    return Err(Damage::MapEntries {
                        record: what,
                        bytes: n,
                        entry,
                    });
                }
            }
            StringMap => {
                let n = length(&mut data, 4, what)?;
                let mut entries = skip(&mut data, n, what)?;
                while !entries.is_empty() {
                    for _ in 0..2 {
                        let n = length(&mut entries, 4, what)?;
                        skip(&mut entries, n, what)?;
                    }
                }
            }
            Rest => return Ok(()),
        }
    }
    Ok(())
}

/// The opcode and data of each record in `section`, ending with an error at the first whose length
/// runs past it.
pub fn records(section: &[u8]) -> impl Iterator<Item = Result<(u8, &[u8]), Damage>> {
    let mut rest = section;
    std::iter::from_fn(move || {
        let (&opcode, mut tail) = rest.split_first()?;
        let record = length(&mut tail, 8, RecordAt::Summary)
            .and_then(|n| skip(&mut tail, n, RecordAt::Summary))
            .map(|data| (opcode, data));
        rest = if record.is_ok() { tail } else { &[] };
        Some(record)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_longer_than_its_record_is_refused() {
        // Header: profile "ros2", library "x".
        let good = [&4u32.to_le_bytes()[..], b"ros2", &1u32.to_le_bytes(), b"x"].concat();
        assert!(check(0x01, &good).is_ok());
        let lying = [&0x1402_b900u32.to_le_bytes()[..], b"ros2"].concat();
        let error = check(0x01, &lying).expect_err("lying");
        assert!(error.to_string().contains("335722752"), "{error}");
        // Metadata: name "m", then a map whose value claims 1 GiB.
        let map = [
            &1u32.to_le_bytes()[..],
            b"k",
            &(1u32 << 30).to_le_bytes(),
            b"v",
        ]
        .concat();
        let metadata = [
            &1u32.to_le_bytes()[..],
            b"m",
            &(map.len() as u32).to_le_bytes(),
            &map,
        ]
        .concat();
        assert!(check(0x0C, &metadata)
            .expect_err("map")
            .to_string()
            .contains("bytes"));
    }

    #[test]
    fn records_of_a_section_stop_at_a_lying_length() {
        let section = [
            &[0x0Du8][..],
            &20u64.to_le_bytes(),
            &[0; 16],
            &0u32.to_le_bytes(),
            &[0x0B],
            &u64::MAX.to_le_bytes(),
        ]
        .concat();
        let records: Vec<_> = records(&section).collect();
        assert_eq!(records.len(), 2);
        assert!(records[0]
            .as_ref()
            .is_ok_and(|(op, d)| *op == 0x0D && d.len() == 20));
        assert!(records[1].is_err());
    }
}
