//! The sample table of an MP4 file's first video track (ISO/IEC 14496-12): where each coded frame
//! lies in the file, its presentation time and whether it is a key frame; what the in-process AV1
//! decoder needs, nothing more. Every count is checked against the box that holds it, and every
//! sample against the file's size, before anything is allocated.
//!
//! A file this reader does not cover (fragmented, an edit list that shifts or cuts the media, a
//! presentation order other than the decoding order) is [`Unsupported`] and goes to FFmpeg.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

/// The largest `moov` box read into memory (its sample tables take 8-16 bytes a frame: 64 MiB is
/// hours of video at 30 fps).
const MAX_MOOV_BYTES: u64 = 64 << 20;

/// Why a file is left to FFmpeg: damaged, or a layout this reader does not cover.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Unsupported(pub(super) String);

type Parsed<T> = std::result::Result<T, Unsupported>;

fn unsupported<T>(why: impl Into<String>) -> Parsed<T> {
    Err(Unsupported(why.into()))
}

/// One coded frame (an AV1 temporal unit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Sample {
    /// Its first byte in the file.
    pub(super) offset: u64,
    /// Its length in bytes.
    pub(super) size: u32,
    /// Its presentation time, in the track's timescale.
    pub(super) pts: i64,
    /// A key frame, where decoding may start.
    pub(super) sync: bool,
}

/// The first video track.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Track {
    /// The sample entry's four-character code (`av01`, `avc1`, ...).
    pub(super) codec: [u8; 4],
    /// The sample entry's width and height.
    pub(super) size: (u32, u32),
    /// Time units a second.
    pub(super) timescale: u32,
    /// The codec configuration box's body (`av1C` for AV1), empty when there is none.
    pub(super) config: Vec<u8>,
    /// The samples in decoding order, which is also presentation order.
    pub(super) samples: Vec<Sample>,
}

/// Reads the first video track of the MP4 file `file`.
pub(super) fn read_track(file: &mut File) -> Parsed<Track> {
    let len = file
        .metadata()
        .map_err(|e| Unsupported(e.to_string()))?
        .len();
    let moov = read_moov(file, len)?;
    for (kind, body) in boxes(&moov)? {
        if kind == *b"trak" {
            if let Some(track) = video_track(body, len)? {
                return Ok(track);
            }
        }
    }
    unsupported("no video track")
}

/// The body of the file's `moov` box, found by walking the top-level boxes.
fn read_moov(file: &mut File, len: u64) -> Parsed<Vec<u8>> {
    let io = |e: std::io::Error| Unsupported(e.to_string());
    let mut at = 0u64;
    let mut moov = None;
    while at < len {
        file.seek(SeekFrom::Start(at)).map_err(io)?;
        let mut header = [0u8; 16];
        let short = len - at < 16;
        let read = if short { 8 } else { 16 };
        file.read_exact(&mut header[..read]).map_err(io)?;
        let (kind, header_len, size) = box_header(&header[..read], len - at)?;
        match &kind {
            b"moof" => return unsupported("a fragmented MP4 (moof)"),
            b"moov" if moov.is_some() => return unsupported("two moov boxes"),
            b"moov" => {
                let body = size - header_len;
                if body > MAX_MOOV_BYTES {
                    return unsupported(format!("a moov box of {body} bytes"));
                }
                file.seek(SeekFrom::Start(at + header_len)).map_err(io)?;
                let mut bytes = vec![0u8; body as usize];
                file.read_exact(&mut bytes).map_err(io)?;
                moov = Some(bytes);
            }
            _ => {}
        }
        at += size;
    }
    moov.ok_or_else(|| Unsupported("no moov box".into()))
}

/// A box header at the start of `bytes`, with `room` bytes left in its parent: its type, the
/// header's length and the box's whole size (checked to fit the parent).
fn box_header(bytes: &[u8], room: u64) -> Parsed<([u8; 4], u64, u64)> {
    if bytes.len() < 8 {
        return unsupported("a box header cut short");
    }
    let kind = [bytes[4], bytes[5], bytes[6], bytes[7]];
    let (header_len, size) = match be32(bytes, 0)? {
        0 => (8, room),
        1 => (16, be64(bytes, 8)?),
        size => (8, u64::from(size)),
    };
    if size < header_len || size > room {
        return unsupported(format!(
            "box {} of {size} bytes in {room}",
            String::from_utf8_lossy(&kind)
        ));
    }
    Ok((kind, header_len, size))
}

/// The child boxes of a box body: each one's type and body.
fn boxes(mut body: &[u8]) -> Parsed<Vec<([u8; 4], &[u8])>> {
    let mut out = Vec::new();
    while !body.is_empty() {
        let (kind, header_len, size) = box_header(body, body.len() as u64)?;
        out.push((kind, &body[header_len as usize..size as usize]));
        body = &body[size as usize..];
    }
    Ok(out)
}

/// The first child box of type `kind`.
fn child<'a>(body: &'a [u8], kind: &[u8; 4]) -> Parsed<Option<&'a [u8]>> {
    Ok(boxes(body)?
        .into_iter()
        .find(|(k, _)| k == kind)
        .map(|(_, b)| b))
}

/// The first child box of type `kind`, required.
fn need<'a>(body: &'a [u8], kind: &[u8; 4]) -> Parsed<&'a [u8]> {
    child(body, kind)?
        .ok_or_else(|| Unsupported(format!("no {} box", String::from_utf8_lossy(kind))))
}

fn be16(bytes: &[u8], at: usize) -> Parsed<u16> {
    bytes
        .get(at..at + 2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .ok_or_else(|| Unsupported("a box cut short".into()))
}

fn be32(bytes: &[u8], at: usize) -> Parsed<u32> {
    bytes
        .get(at..at + 4)
        .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
        .ok_or_else(|| Unsupported("a box cut short".into()))
}

fn be64(bytes: &[u8], at: usize) -> Parsed<u64> {
    Ok((u64::from(be32(bytes, at)?) << 32) | u64::from(be32(bytes, at + 4)?))
}

/// The entries of a full box holding `count` (at byte 4) records of `width` bytes from byte 8,
/// the count checked against the box's length.
fn table<'a>(body: &'a [u8], width: usize, name: &str) -> Parsed<(usize, &'a [u8])> {
    let count = be32(body, 4)? as usize;
    let entries = body.get(8..).unwrap_or_default();
    if count > entries.len() / width {
        return unsupported(format!("{name} holds {count} entries, its box fewer"));
    }
    Ok((count, &entries[..count * width]))
}

/// The track in `trak` when it is a video track.
fn video_track(trak: &[u8], file_len: u64) -> Parsed<Option<Track>> {
    let mdia = need(trak, b"mdia")?;
    let hdlr = need(mdia, b"hdlr")?;
    if hdlr.get(8..12) != Some(b"vide") {
        return Ok(None);
    }
    if let Some(edts) = child(trak, b"edts")? {
        check_edit_list(need(edts, b"elst")?)?;
    }
    let mdhd = need(mdia, b"mdhd")?;
    let timescale = match mdhd.first() {
        Some(0) => be32(mdhd, 12)?,
        Some(1) => be32(mdhd, 20)?,
        _ => return unsupported("an mdhd box of an unknown version"),
    };
    if timescale == 0 {
        return unsupported("a timescale of 0");
    }
    let stbl = need(need(mdia, b"minf")?, b"stbl")?;
    let entry = sample_entry(need(stbl, b"stsd")?)?;
    Ok(Some(Track {
        codec: entry.codec,
        size: entry.size,
        timescale,
        config: entry.config,
        samples: samples(stbl, file_len)?,
    }))
}

/// Accepts an edit list that presents the media as it is: one edit from media time 0 at rate 1.
fn check_edit_list(elst: &[u8]) -> Parsed<()> {
    let version = elst.first().copied().unwrap_or(0);
    let width = if version == 1 { 20 } else { 12 };
    let (count, entries) = table(elst, width, "elst")?;
    let media_time = match version {
        1 => be64(entries, 8).map(|t| t as i64)?,
        _ => be32(entries, 4).map(|t| i64::from(t as i32))?,
    };
    let rate = be16(entries, width - 4)?;
    if count != 1 || media_time != 0 || rate != 1 {
        return unsupported("an edit list that shifts or cuts the media");
    }
    Ok(())
}

/// What a sample entry says of a track's frames.
struct SampleEntry {
    codec: [u8; 4],
    size: (u32, u32),
    config: Vec<u8>,
}

/// The first sample entry of `stsd`: its type, width and height, and its codec configuration box.
fn sample_entry(stsd: &[u8]) -> Parsed<SampleEntry> {
    if be32(stsd, 4)? != 1 {
        return unsupported("a track with several sample entries");
    }
    let (kind, entry) = boxes(stsd.get(8..).unwrap_or_default())?
        .into_iter()
        .next()
        .ok_or_else(|| Unsupported("an empty stsd box".into()))?;
    // A visual sample entry: 6 reserved bytes, the data reference index, 16 bytes, then the size;
    // its child boxes start after 78 bytes.
    let size = (u32::from(be16(entry, 24)?), u32::from(be16(entry, 26)?));
    let children = entry.get(78..).unwrap_or_default();
    let config = match &kind {
        b"av01" => need(children, b"av1C")?.to_vec(),
        _ => Vec::new(),
    };
    Ok(SampleEntry {
        codec: kind,
        size,
        config,
    })
}

/// The samples of `stbl` in decoding order, each inside a file of `file_len` bytes.
fn samples(stbl: &[u8], file_len: u64) -> Parsed<Vec<Sample>> {
    let stsz = need(stbl, b"stsz")?;
    let uniform = be32(stsz, 4)?;
    let count = be32(stsz, 8)? as usize;
    let sizes: Vec<u32> = if uniform == 0 {
        let entries = stsz.get(12..).unwrap_or_default();
        if count > entries.len() / 4 {
            return unsupported(format!("stsz holds {count} sizes, its box fewer"));
        }
        entries[..count * 4]
            .chunks_exact(4)
            .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    } else {
        if count as u64 > file_len / u64::from(uniform) {
            return unsupported(format!("{count} samples of {uniform} bytes"));
        }
        vec![uniform; count]
    };

    let deltas = runs(need(stbl, b"stts")?, count, "stts")?;
    let offsets = match child(stbl, b"ctts")? {
        Some(ctts) => Some(runs(ctts, count, "ctts")?),
        None => None,
    };
    let sync = match child(stbl, b"stss")? {
        Some(stss) => {
            let (n, entries) = table(stss, 4, "stss")?;
            let mut sync = vec![false; count];
            for i in 0..n {
                let number = be32(entries, i * 4)? as usize;
                match number.checked_sub(1).and_then(|i| sync.get_mut(i)) {
                    Some(s) => *s = true,
                    None => return unsupported(format!("stss names sample {number} of {count}")),
                }
            }
            sync
        }
        None => vec![true; count],
    };
    let chunks = chunk_offsets(stbl)?;
    let (runs_n, stsc) = table(need(stbl, b"stsc")?, 12, "stsc")?;

    let mut out = Vec::with_capacity(count);
    let mut dts = 0i64;
    let mut run = 0;
    for (chunk, &start) in chunks.iter().enumerate() {
        let number = chunk as u64 + 1;
        while run + 1 < runs_n && u64::from(be32(stsc, (run + 1) * 12)?) <= number {
            run += 1;
        }
        if runs_n == 0 || u64::from(be32(stsc, run * 12)?) > number {
            return unsupported(format!("stsc does not cover chunk {number}"));
        }
        let per_chunk = be32(stsc, run * 12 + 4)? as usize;
        let mut offset = start;
        for _ in 0..per_chunk.min(count - out.len()) {
            let index = out.len();
            let size = sizes[index];
            if offset.saturating_add(u64::from(size)) > file_len {
                return unsupported(format!("sample {index} lies past the end of the file"));
            }
            let pts = dts + offsets.as_ref().map_or(0, |o| i64::from(o[index] as i32));
            if out.last().is_some_and(|s: &Sample| s.pts >= pts) {
                return unsupported("frames presented out of decoding order");
            }
            out.push(Sample {
                offset,
                size,
                pts,
                sync: sync[index],
            });
            offset += u64::from(size);
            dts += i64::from(deltas[index]);
        }
        if out.len() == count {
            break;
        }
    }
    if out.len() < count {
        return unsupported(format!("its chunks hold {} of {count} samples", out.len()));
    }
    Ok(out)
}

/// A table of (count, value) runs (`stts`, `ctts`) expanded to one value a sample for `count`
/// samples.
fn runs(body: &[u8], count: usize, name: &str) -> Parsed<Vec<u32>> {
    let (n, entries) = table(body, 8, name)?;
    let mut out = Vec::with_capacity(count);
    for i in 0..n {
        let run = be32(entries, i * 8)? as usize;
        let value = be32(entries, i * 8 + 4)?;
        if run > count - out.len() {
            return unsupported(format!("{name} covers more than the {count} samples"));
        }
        out.resize(out.len() + run, value);
    }
    if out.len() < count {
        return unsupported(format!("{name} covers {} of {count} samples", out.len()));
    }
    Ok(out)
}

/// The chunk offsets of `stco` or `co64`.
fn chunk_offsets(stbl: &[u8]) -> Parsed<Vec<u64>> {
    if let Some(stco) = child(stbl, b"stco")? {
        let (n, entries) = table(stco, 4, "stco")?;
        return (0..n)
            .map(|i| be32(entries, i * 4).map(u64::from))
            .collect();
    }
    let (n, entries) = table(need(stbl, b"co64")?, 8, "co64")?;
    (0..n).map(|i| be64(entries, i * 8)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box of `kind` around `body`.
    fn mp4_box(kind: &[u8; 4], body: &[u8]) -> Vec<u8> {
        let mut out = ((body.len() + 8) as u32).to_be_bytes().to_vec();
        out.extend_from_slice(kind);
        out.extend_from_slice(body);
        out
    }

    /// A full box: version and flags 0, then `words` big-endian.
    fn full_box(kind: &[u8; 4], words: &[u32]) -> Vec<u8> {
        let body: Vec<u8> = std::iter::once(0u32)
            .chain(words.iter().copied())
            .flat_map(u32::to_be_bytes)
            .collect();
        mp4_box(kind, &body)
    }

    /// An MP4 file of one AV1 video track whose sample table holds `stbl` (after its stsd), with
    /// `mdat_len` bytes of media.
    fn file_with(stbl: &[Vec<u8>], mdat_len: usize) -> tempfile::NamedTempFile {
        let mut entry = vec![0u8; 78];
        entry[24..26].copy_from_slice(&64u16.to_be_bytes());
        entry[26..28].copy_from_slice(&48u16.to_be_bytes());
        entry.extend(mp4_box(b"av1C", &[0x81, 0, 0x0c, 0]));
        let mut stsd = vec![0, 0, 0, 0, 0, 0, 0, 1];
        stsd.extend(mp4_box(b"av01", &entry));
        let mut table = mp4_box(b"stsd", &stsd);
        table.extend(stbl.concat());
        let mut hdlr = vec![0u8; 8];
        hdlr.extend_from_slice(b"vide");
        hdlr.extend_from_slice(&[0; 13]);
        let mdia = [
            full_box(b"mdhd", &[0, 0, 15360, 0, 0]),
            mp4_box(b"hdlr", &hdlr),
            mp4_box(b"minf", &mp4_box(b"stbl", &table)),
        ]
        .concat();
        let moov = mp4_box(b"moov", &mp4_box(b"trak", &mp4_box(b"mdia", &mdia)));
        let mut bytes = mp4_box(b"ftyp", b"isom\0\0\0\0");
        bytes.extend(mp4_box(b"mdat", &vec![0u8; mdat_len]));
        bytes.extend(moov);
        let file = tempfile::NamedTempFile::new().expect("temp");
        std::fs::write(file.path(), bytes).expect("write");
        file
    }

    fn read(file: &tempfile::NamedTempFile) -> Parsed<Track> {
        read_track(&mut File::open(file.path()).expect("open"))
    }

    /// Three samples in two chunks, one key frame, times from stts: as the boxes say.
    #[test]
    fn a_sample_table_reads_as_its_boxes_say() {
        let file = file_with(
            &[
                full_box(b"stts", &[1, 3, 1024]),
                full_box(b"stss", &[1, 1]),
                full_box(b"stsc", &[2, 1, 2, 1, 2, 1, 1]),
                full_box(b"stsz", &[0, 3, 10, 20, 30]),
                full_box(b"stco", &[2, 48, 100]),
            ],
            200,
        );
        let track = read(&file).expect("track");
        assert_eq!(
            (track.codec, track.size, track.timescale),
            (*b"av01", (64, 48), 15360)
        );
        assert_eq!(track.config, [0x81, 0, 0x0c, 0]);
        let sample = |offset, size, pts, sync| Sample {
            offset,
            size,
            pts,
            sync,
        };
        assert_eq!(
            track.samples,
            [
                sample(48, 10, 0, true),
                sample(58, 20, 1024, false),
                sample(100, 30, 2048, false)
            ]
        );
    }

    /// Counts larger than their boxes, samples past the end of the file, tables that do not
    /// cover the samples: each refused with why, before anything is allocated by their numbers.
    #[test]
    fn tables_that_do_not_fit_are_refused() {
        let stts = full_box(b"stts", &[1, 2, 1024]);
        let stsc = full_box(b"stsc", &[1, 1, 2, 1]);
        let stco = full_box(b"stco", &[1, 48]);
        let cases: [(Vec<Vec<u8>>, &str); 5] = [
            // Four billion samples of one byte in a file of a few hundred.
            (
                vec![
                    stts.clone(),
                    stsc.clone(),
                    full_box(b"stsz", &[1, u32::MAX]),
                    stco.clone(),
                ],
                "samples of 1 bytes",
            ),
            (
                vec![
                    stts.clone(),
                    stsc.clone(),
                    full_box(b"stsz", &[0, 1 << 30, 1]),
                    stco.clone(),
                ],
                "stsz holds",
            ),
            (
                vec![
                    stts.clone(),
                    stsc.clone(),
                    full_box(b"stsz", &[0, 2, 10, 5000]),
                    stco.clone(),
                ],
                "past the end of the file",
            ),
            (
                vec![
                    full_box(b"stts", &[1, 1, 1024]),
                    stsc.clone(),
                    full_box(b"stsz", &[0, 2, 1, 1]),
                    stco.clone(),
                ],
                "stts covers 1 of 2",
            ),
            (
                vec![
                    stts.clone(),
                    full_box(b"stsc", &[1, 1, 1, 1]),
                    full_box(b"stsz", &[0, 2, 1, 1]),
                    stco,
                ],
                "chunks hold 1 of 2",
            ),
        ];
        for (stbl, why) in cases {
            let error = read(&file_with(&stbl, 100)).expect_err(why);
            assert!(error.0.contains(why), "{why}: {error:?}");
        }
    }

    /// Not an MP4 at all, and an MP4 cut before its moov box.
    #[test]
    fn files_without_a_sample_table_are_refused() {
        let garbage = tempfile::NamedTempFile::new().expect("temp");
        std::fs::write(garbage.path(), [0x5a; 4096]).expect("write");
        assert!(read(&garbage).is_err());
        let file = file_with(&[], 100);
        let bytes = std::fs::read(file.path()).expect("read");
        std::fs::write(file.path(), &bytes[..130]).expect("cut");
        assert!(read(&file).is_err());
    }
}
