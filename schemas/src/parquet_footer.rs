//! A parquet file's footer checked before the `parquet` crate parses it: the crate sizes each list
//! of the footer's thrift metadata by the count the list declares, so a damaged or hostile footer
//! that declares a billion row groups in a few bytes would make it allocate gigabytes. Here the
//! footer is walked once (thrift's compact protocol is self-describing) and every list, set and
//! map must declare no more elements than the bytes left could hold (each takes at least one),
//! nested at most [`MAX_DEPTH`] deep.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use crate::{Error, Result};

/// The deepest nesting of structs and lists walked (parquet's own schema nests a handful deep).
const MAX_DEPTH: usize = 64;

/// Checks the footer of the parquet file at `path` (see the module's doc).
pub fn check(path: &Path) -> Result<()> {
    let bad = |message: String| Error::format(path, format!("parquet footer: {message}"));
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
    if size < 12 {
        return Err(bad(format!("{size} bytes is too short for a parquet file")));
    }
    let mut tail = [0u8; 8];
    file.seek(SeekFrom::End(-8))
        .and_then(|_| file.read_exact(&mut tail))
        .map_err(|e| Error::io(path, e))?;
    if &tail[4..] != b"PAR1" {
        return Err(bad("no PAR1 magic at the end (a file cut short?)".into()));
    }
    let length = u64::from(u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]));
    if length + 12 > size {
        return Err(bad(format!(
            "declares {length} bytes of metadata, the file holds {size}"
        )));
    }
    let mut metadata = vec![0u8; length as usize];
    file.seek(SeekFrom::End(-8 - length as i64))
        .and_then(|_| file.read_exact(&mut metadata))
        .map_err(|e| Error::io(path, e))?;
    Walker {
        bytes: &metadata,
        at: 0,
    }
    .skip_struct(0)
    .map_err(bad)
}

struct Walker<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Walker<'_> {
    fn left(&self) -> usize {
        self.bytes.len() - self.at
    }

    fn byte(&mut self) -> std::result::Result<u8, String> {
        let b = *self
            .bytes
            .get(self.at)
            .ok_or_else(|| format!("ends inside a value at byte {}", self.at))?;
        self.at += 1;
        Ok(b)
    }

    fn take(&mut self, n: usize) -> std::result::Result<(), String> {
        if n > self.left() {
            return Err(format!(
                "a value of {n} bytes at byte {}, {} left",
                self.at,
                self.left()
            ));
        }
        self.at += n;
        Ok(())
    }

    fn varint(&mut self) -> std::result::Result<u64, String> {
        let mut value = 0u64;
        for shift in (0..70).step_by(7) {
            let b = self.byte()?;
            value |= u64::from(b & 0x7f) << shift.min(63);
            if b & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(format!("a varint longer than 10 bytes at byte {}", self.at))
    }

    /// A count of elements that each take at least one byte: no more than the bytes left.
    fn count(&mut self, declared: u64, what: &str) -> std::result::Result<usize, String> {
        let left = self.left() as u64;
        if declared > left {
            return Err(format!(
                "a {what} of {declared} elements at byte {} with {left} bytes left",
                self.at
            ));
        }
        Ok(declared as usize)
    }

    fn skip_struct(&mut self, depth: usize) -> std::result::Result<(), String> {
        if depth > MAX_DEPTH {
            return Err(format!("nested more than {MAX_DEPTH} deep"));
        }
        loop {
            let header = self.byte()?;
            if header == 0 {
                return Ok(());
            }
            if header >> 4 == 0 {
                // The field id as a zigzag varint.
                self.varint()?;
            }
            self.skip_value(header & 0x0f, depth)?;
        }
    }

    fn skip_value(&mut self, kind: u8, depth: usize) -> std::result::Result<(), String> {
        match kind {
            // Booleans held in the field header.
            1 | 2 => Ok(()),
            3 => self.take(1),
            4..=6 => self.varint().map(drop),
            7 => self.take(8),
            8 => {
                let n = self.varint()?;
                let n = usize::try_from(n).map_err(|_| format!("a binary of {n} bytes"))?;
                self.take(n)
            }
            9 | 10 => {
                let header = self.byte()?;
                let declared = match header >> 4 {
                    15 => self.varint()?,
                    n => u64::from(n),
                };
                let n = self.count(declared, "list")?;
                for _ in 0..n {
                    self.skip_element(header & 0x0f, depth + 1)?;
                }
                Ok(())
            }
            11 => {
                let n = self.varint()?;
                let n = self.count(n, "map")?;
                if n == 0 {
                    return Ok(());
                }
                let types = self.byte()?;
                for _ in 0..n {
                    self.skip_element(types >> 4, depth + 1)?;
                    self.skip_element(types & 0x0f, depth + 1)?;
                }
                Ok(())
            }
            12 => self.skip_struct(depth + 1),
            // A UUID.
            13 => self.take(16),
            other => Err(format!(
                "an unknown thrift type {other} at byte {}",
                self.at
            )),
        }
    }

    /// A list's element: booleans take a byte each there.
    fn skip_element(&mut self, kind: u8, depth: usize) -> std::result::Result<(), String> {
        match kind {
            1 | 2 => self.take(1),
            other => self.skip_value(other, depth),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file_with_footer(metadata: &[u8]) -> tempfile::NamedTempFile {
        let mut bytes = b"PAR1".to_vec();
        bytes.extend_from_slice(metadata);
        bytes.extend_from_slice(&(metadata.len() as u32).to_le_bytes());
        bytes.extend_from_slice(b"PAR1");
        let file = tempfile::NamedTempFile::new().expect("temp file");
        std::fs::write(file.path(), bytes).expect("write");
        file
    }

    #[test]
    fn a_list_declaring_more_elements_than_bytes_is_refused() {
        // Field 1, a list (type 9) of structs (12) declaring 2^30 elements, then the end.
        let huge = [0x19, 0xfc, 0x80, 0x80, 0x80, 0x80, 0x04, 0x00];
        let error = check(file_with_footer(&huge).path()).expect_err("refused");
        assert!(error.to_string().contains("1073741824 elements"), "{error}");
        // The same list with two empty structs is fine.
        let fine = [0x19, 0x2c, 0x00, 0x00, 0x00];
        check(file_with_footer(&fine).path()).expect("a well-formed footer");
    }

    #[test]
    fn cut_and_deep_footers_are_refused() {
        assert!(check(file_with_footer(&[0x19, 0x2c, 0x00]).path()).is_err());
        let deep: Vec<u8> = std::iter::repeat_n(0x1c, 100).collect();
        let error = check(file_with_footer(&deep).path()).expect_err("refused");
        assert!(error.to_string().contains("deep"), "{error}");
    }
}
