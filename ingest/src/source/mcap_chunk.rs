//! MCAP chunk records decompressed here rather than inside the `mcap` crate's reader: the records
//! inside are then checked like every other record (see `mcap_lengths`), and a chunk cut short (a
//! recorder killed, a full disk) still gives the records its compressed prefix decompresses to.

use std::io::Read;

use super::mcap_lengths::{length, skip};

/// A chunk's records, decompressed.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkRecords {
    /// The records (opcode, length, data, ...) the chunk holds, or the prefix that could be recovered.
    pub records: Vec<u8>,
    /// Why the records are only a prefix of what the chunk declares, when they are.
    pub cut: Option<String>,
}

/// Decompresses the body of a chunk record (`data`, which may stop short of the length it declares),
/// refusing a declared uncompressed size over `limit`.
pub fn decompress(data: &[u8], limit: usize) -> Result<ChunkRecords, String> {
    let short = |_| "the chunk record ends inside its header".to_string();
    let what = "chunk header";
    let mut header = data;
    skip(&mut header, 16, what).map_err(short)?; // start and end time
    let uncompressed = length(&mut header, 8, what).map_err(short)?;
    skip(&mut header, 4, what).map_err(short)?; // uncompressed CRC
    let name_length = length(&mut header, 4, what).map_err(short)?;
    let name = skip(&mut header, name_length, what).map_err(short)?;
    let compression = std::str::from_utf8(name)
        .map_err(|_| "the chunk's compression name is not UTF-8".to_string())?;
    let declared = length(&mut header, 8, what).map_err(short)?;
    let body = header;
    if uncompressed > limit {
        return Err(format!(
            "a chunk declares {uncompressed} bytes uncompressed, more than the {limit} this file can hold"
        ));
    }
    let size = uncompressed;
    let available = body.len().min(declared);
    let compressed = &body[..available];
    let mut cut = (declared > available)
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
