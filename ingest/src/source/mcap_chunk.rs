//! MCAP chunk records decompressed here rather than inside the `mcap` crate's reader: the records
//! inside are then checked like every other record (see `mcap_lengths`), and a chunk cut short (a
//! recorder killed, a full disk) still gives the records its compressed prefix decompresses to.

use std::io::Read;

use super::mcap_lengths::{length, skip, ChunkCut, Damage, RecordAt};

/// A chunk's records, decompressed.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkRecords {
    /// The records (opcode, length, data, ...) the chunk holds, or the prefix that could be recovered.
    pub records: Vec<u8>,
    /// Why the records are only a prefix of what the chunk declares, when they are.
    pub cut: Option<ChunkCut>,
}

/// Decompresses the body of a chunk record (`data`, which may stop short of the length it declares),
/// refusing a declared uncompressed size over `limit`.
pub fn decompress(data: &[u8], limit: usize) -> Result<ChunkRecords, Damage> {
    let short = |_| Damage::ChunkHeader;
    let what = RecordAt::ChunkHeader;
    let mut header = data;
    skip(&mut header, 16, what).map_err(short)?; // start and end time
    let uncompressed = length(&mut header, 8, what).map_err(short)?;
    skip(&mut header, 4, what).map_err(short)?; // uncompressed CRC
    let name_length = length(&mut header, 4, what).map_err(short)?;
    let name = skip(&mut header, name_length, what).map_err(short)?;
    let compression = std::str::from_utf8(name).map_err(|_| Damage::CompressionName)?;
    let declared = length(&mut header, 8, what).map_err(short)?;
    let body = header;
    if uncompressed > limit {
        return Err(Damage::ChunkTooLarge {
            declared: uncompressed,
            limit,
        });
    }
    let size = uncompressed;
    let available = body.len().min(declared);
    let compressed = &body[..available];
    let mut cut = (declared > available).then_some(ChunkCut::Compressed {
        available,
        declared,
    });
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
        other => return Err(Damage::Compression(other.to_string())),
    };
    if let Err(e) = decoded {
        cut.get_or_insert_with(|| ChunkCut::Decompress {
            at: records.len(),
            reason: e.to_string(),
        });
    }
    if cut.is_none() && records.len() < size {
        cut = Some(ChunkCut::Short {
            got: records.len(),
            declared: size,
        });
    }
    Ok(ChunkRecords { records, cut })
}
