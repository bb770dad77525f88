//! MCAP chunk records decompressed here rather than inside the `mcap` crate's reader: the records
//! inside are then checked like every other record (see `mcap_lengths`), and a chunk cut short (a
//! recorder killed, a full disk) still gives the records its compressed prefix decompresses to.

use std::io::Read;

/// The bytes before a chunk's compression name: start and end time, uncompressed size and CRC.
const FIXED_HEADER: usize = 8 + 8 + 8 + 4;

/// A chunk's records, decompressed.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkRecords {
    /// The records (opcode, length, data, ...) the chunk holds, or the prefix that could be recovered.
    pub records: Vec<u8>,
    /// Why the records are only a prefix of what the chunk declares, when they are.
    pub cut: Option<String>,
}

fn u64_at(data: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(data.get(at..at + 8)?.try_into().ok()?))
}

/// Decompresses the body of a chunk record (`data`, which may stop short of the length it declares),
/// refusing a declared uncompressed size over `limit`.
pub fn decompress(data: &[u8], limit: usize) -> Result<ChunkRecords, String> {
    let short = || "the chunk record ends inside its header".to_string();
    let uncompressed = u64_at(data, 16).ok_or_else(short)?;
    let name_length = data
        .get(FIXED_HEADER..FIXED_HEADER + 4)
        .and_then(|b| b.try_into().ok())
        .map(u32::from_le_bytes)
        .ok_or_else(short)? as usize;
    let name_end = (FIXED_HEADER + 4)
        .checked_add(name_length)
        .filter(|&end| end <= data.len())
        .ok_or_else(short)?;
    let compression = std::str::from_utf8(&data[FIXED_HEADER + 4..name_end])
        .map_err(|_| "the chunk's compression name is not UTF-8".to_string())?;
    let declared = u64_at(data, name_end).ok_or_else(short)?;
    let body = &data[name_end + 8..];
    let size = usize::try_from(uncompressed)
        .ok()
        .filter(|&s| s <= limit)
        .ok_or_else(|| {
            format!("a chunk declares {uncompressed} bytes uncompressed, more than the {limit} this file can hold")
        })?;
    let available = body
        .len()
        .min(usize::try_from(declared).unwrap_or(usize::MAX));
    let compressed = &body[..available];
    let mut cut = (declared > available as u64)
        .then(|| format!("the chunk is cut after {available} of its {declared} compressed bytes"));
    let mut records = Vec::new();
    let decoded = match compression {
        "" => {
            records.extend_from_slice(&compressed[..compressed.len().min(size)]);
            Ok(())
        }
        "zstd" => zstd::stream::read::Decoder::with_buffer(compressed)
            .and_then(|d| d.take(size as u64).read_to_end(&mut records))
            .map(|_| ()),
        "lz4" => lz4::Decoder::new(compressed)
            .and_then(|d| d.take(size as u64).read_to_end(&mut records))
            .map(|_| ()),
        other => {
            return Err(format!(
                "chunk compression `{other}` is not supported (zstd, lz4 or none)"
            ))
        }
    };
    if let Err(e) = decoded {
        cut.get_or_insert_with(|| {
            format!(
                "the chunk does not decompress past {} bytes: {e}",
                records.len()
            )
        });
    }
    if cut.is_none() && records.len() < size {
        cut = Some(format!(
            "the chunk decompresses to {} of the {size} bytes it declares",
            records.len()
        ));
    }
    Ok(ChunkRecords { records, cut })
}
