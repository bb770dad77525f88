//! An image column's encoded frames, held in memory or spilled to a scratch file beside the output.
//!
//! An ingest of a long camera recording spills each frame as it is encoded ([`FrameSpill`]), so its
//! episodes wait to be written holding a place per frame instead of the frame; the writer reads them
//! back a row group at a time ([`Frames`]). The scratch file has no name: it goes when its last
//! handle does, also when the process dies.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::{Error, Result};

/// Where one frame lies in a spill file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRef {
    offset: u64,
    len: usize,
}

impl FrameRef {
    /// Its encoded size in bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds no bytes.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// A scratch file being filled with encoded frames.
pub struct FrameSpill {
    folder: PathBuf,
    file: BufWriter<File>,
    written: u64,
}

impl FrameSpill {
    /// An empty spill in `folder` (a folder on the output's disk, not a RAM-backed `/tmp`).
    pub fn create_in(folder: &Path) -> Result<FrameSpill> {
        let file = tempfile::tempfile_in(folder).map_err(|e| Error::io(folder, e))?;
        Ok(FrameSpill {
            folder: folder.to_path_buf(),
            file: BufWriter::with_capacity(1 << 20, file),
            written: 0,
        })
    }

    /// Appends one frame; gives its place.
    pub fn push(&mut self, bytes: &[u8]) -> Result<FrameRef> {
        self.file
            .write_all(bytes)
            .map_err(|e| Error::io(&self.folder, e))?;
        let place = FrameRef {
            offset: self.written,
            len: bytes.len(),
        };
        self.written += bytes.len() as u64;
        Ok(place)
    }

    /// Ends the writing; the frames can be read from then on.
    pub fn finish(self) -> Result<Arc<SpilledFrames>> {
        let folder = self.folder;
        let file = self
            .file
            .into_inner()
            .map_err(|e| Error::io(&folder, e.into_error()))?;
        Ok(Arc::new(SpilledFrames { folder, file }))
    }
}

/// A finished spill, read by place from any thread.
#[derive(Debug)]
pub struct SpilledFrames {
    folder: PathBuf,
    file: File,
}

impl SpilledFrames {
    /// Reads the frame at `place` into `out` (replacing what it held).
    pub fn read_into(&self, place: FrameRef, out: &mut Vec<u8>) -> Result<()> {
        out.resize(place.len, 0);
        self.file
            .read_exact_at(out, place.offset)
            .map_err(|e| Error::io(&self.folder, e))
    }
}

/// The frames of one image column of one episode, wherever they are.
#[derive(Debug, Clone, Copy)]
pub enum Frames<'a> {
    /// Encoded frames in memory.
    Held(&'a [Vec<u8>]),
    /// Places in a spill file.
    Spilled(&'a SpilledFrames, &'a [FrameRef]),
}

impl Frames<'_> {
    /// Frames.
    pub fn len(&self) -> usize {
        match self {
            Frames::Held(frames) => frames.len(),
            Frames::Spilled(_, places) => places.len(),
        }
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The encoded size of frame `i` in bytes (0 past the end).
    pub fn byte_len(&self, i: usize) -> usize {
        match self {
            Frames::Held(frames) => frames.get(i).map_or(0, Vec::len),
            Frames::Spilled(_, places) => places.get(i).map_or(0, FrameRef::len),
        }
    }

    /// Hands frame `i`'s bytes to `f`; a spilled frame is read into `scratch` first.
    pub fn with<T>(
        &self,
        i: usize,
        scratch: &mut Vec<u8>,
        f: impl FnOnce(&[u8]) -> Result<T>,
    ) -> Result<T> {
        let missing = || Error::invalid("frames", format!("no frame {i} of {}", self.len()));
        match self {
            Frames::Held(frames) => f(frames.get(i).ok_or_else(missing)?),
            Frames::Spilled(store, places) => {
                store.read_into(*places.get(i).ok_or_else(missing)?, scratch)?;
                f(scratch)
            }
        }
    }

    /// Frames `range` as owned bytes, in order.
    pub fn to_vecs(&self, range: std::ops::Range<usize>) -> Result<Vec<Vec<u8>>> {
        range
            .map(|i| {
                let mut bytes = Vec::new();
                self.with(i, &mut bytes, |b| Ok(b.to_vec()))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spilled_frames_read_back_as_written_and_leave_no_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut spill = FrameSpill::create_in(dir.path()).expect("spill");
        let frames: Vec<Vec<u8>> = (0..50u8).map(|i| vec![i; 1000 + i as usize * 37]).collect();
        let places: Vec<FrameRef> = frames
            .iter()
            .map(|f| spill.push(f).expect("push"))
            .collect();
        let store = spill.finish().expect("finish");
        // An unnamed file: nothing in the folder.
        assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
        let spilled = Frames::Spilled(&store, &places);
        let held = Frames::Held(&frames);
        assert_eq!(spilled.len(), 50);
        assert_eq!(spilled.byte_len(49), 1000 + 49 * 37);
        assert_eq!(spilled.to_vecs(0..50).expect("read"), frames);
        assert_eq!(held.to_vecs(10..12).expect("read"), frames[10..12].to_vec());
        let missing = spilled
            .with(50, &mut Vec::new(), |b| Ok(b.len()))
            .expect_err("past the end");
        assert!(
            missing.to_string().contains("no frame 50 of 50"),
            "{missing}"
        );
    }
}
