//! The two wire formats a ROS message comes in: ROS 2 CDR (XCDR1, aligned from after the 4-byte
//! encapsulation header, either endianness) and ROS 1 (little-endian, packed). Every length read from
//! the message is checked against the bytes left, so a hostile count cannot allocate.

/// The encoding of a message payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireFormat {
    /// ROS 2 CDR (MCAP message encoding `cdr`).
    Cdr,
    /// ROS 1 serialization (MCAP message encoding `ros1`).
    Ros1,
}

/// A position in a message payload.
#[derive(Debug, Clone)]
pub struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
    /// Offset alignment is counted from (after the CDR header).
    origin: usize,
    big_endian: bool,
    aligned: bool,
    /// CDR strings carry their terminating NUL in the length.
    nul_terminated: bool,
}

/// Why a message's bytes do not decode; a field's error says which field (`Type.field: ...`, outermost
/// first).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Fewer than the 4 bytes of a CDR header.
    #[error("{len} bytes is too short for a CDR header")]
    ShortHeader {
        /// The message's size.
        len: usize,
    },
    /// A CDR representation other than plain CDR (XCDR1, XCDR2, ...).
    #[error("unsupported CDR encapsulation {0:02x} {1:02x} (only plain CDR, 00 00 or 00 01, is supported)")]
    Encapsulation(u8, u8),
    /// Bytes after the last field, more than CDR's final padding.
    #[error("{left} bytes left after the last field (message size mismatch)")]
    TrailingBytes {
        /// Bytes left.
        left: usize,
    },
    /// A read past the end.
    #[error("needs {needed} bytes at offset {offset} but {left} are left")]
    Short {
        /// Bytes the read needs.
        needed: usize,
        /// Where it starts.
        offset: usize,
        /// Bytes left.
        left: usize,
    },
    /// A sequence count that the bytes left cannot hold.
    #[error("a sequence claims {count} elements but only {left} bytes are left")]
    SequenceCount {
        /// The count read.
        count: usize,
        /// Bytes left.
        left: usize,
    },
    /// A fixed array (declared by the schema) that the bytes left cannot hold.
    #[error(
        "a fixed array of {count} elements needs at least {needed} bytes but only {left} are left"
    )]
    FixedArray {
        /// Elements declared.
        count: usize,
        /// Bytes they need at least.
        needed: usize,
        /// Bytes left.
        left: usize,
    },
    /// An array whose byte size overflows.
    #[error("an array of {count} elements of {size} bytes")]
    ArrayTooLarge {
        /// Elements.
        count: usize,
        /// Bytes per element.
        size: usize,
    },
    /// A field of a type the definition does not define.
    #[error("unknown type {0}")]
    UnknownType(String),
    /// The error inside one field (`Type.field`).
    #[error("{field}: {error}")]
    InField {
        /// `Type.field`.
        field: String,
        /// What went wrong inside it.
        error: Box<WireError>,
    },
}

macro_rules! read_number {
    ($name:ident, $ty:ty) => {
        #[doc = concat!("Reads an aligned `", stringify!($ty), "`.")]
        pub fn $name(&mut self) -> Result<$ty, WireError> {
            const SIZE: usize = std::mem::size_of::<$ty>();
            self.align(SIZE);
            let mut bytes = [0u8; SIZE];
            bytes.copy_from_slice(self.take(SIZE)?);
            Ok(if self.big_endian {
                <$ty>::from_be_bytes(bytes)
            } else {
                <$ty>::from_le_bytes(bytes)
            })
        }
    };
}

impl<'a> Cursor<'a> {
    /// A cursor at the first field of `data` in `format` (for CDR: after checking the header).
    pub fn new(data: &'a [u8], format: WireFormat) -> Result<Cursor<'a>, WireError> {
        match format {
            WireFormat::Ros1 => Ok(Cursor {
                data,
                pos: 0,
                origin: 0,
                big_endian: false,
                aligned: false,
                nul_terminated: false,
            }),
            WireFormat::Cdr => {
                let header = data
                    .get(..4)
                    .ok_or(WireError::ShortHeader { len: data.len() })?;
                let big_endian = match (header[0], header[1]) {
                    (0, 0) => true,
                    (0, 1) => false,
                    (a, b) => return Err(WireError::Encapsulation(a, b)),
                };
                Ok(Cursor {
                    data,
                    pos: 4,
                    origin: 4,
                    big_endian,
                    aligned: true,
                    nul_terminated: true,
                })
            }
        }
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    /// Checks the message ends here (CDR allows up to 3 bytes of final padding).
    pub fn finish(&self) -> Result<(), WireError> {
        let slack = if self.aligned { 3 } else { 0 };
        if self.remaining() > slack {
            return Err(WireError::TrailingBytes {
                left: self.remaining(),
            });
        }
        Ok(())
    }

    /// Skips padding up to a multiple of `size` (CDR only).
    pub fn align(&mut self, size: usize) {
        if self.aligned && size > 1 {
            let offset = self.pos - self.origin;
            let pad = (size - offset % size) % size;
            self.pos = (self.pos + pad).min(self.data.len().max(self.pos));
        }
    }

    /// The next `n` bytes.
    pub fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        if n > self.remaining() {
            return Err(WireError::Short {
                needed: n,
                offset: self.pos,
                left: self.remaining(),
            });
        }
        let bytes = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    read_number!(read_u16, u16);
    read_number!(read_i16, i16);
    read_number!(read_u32, u32);
    read_number!(read_i32, i32);
    read_number!(read_u64, u64);
    read_number!(read_i64, i64);
    read_number!(read_f32, f32);
    read_number!(read_f64, f64);

    /// Reads one byte.
    pub fn read_u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take(1)?[0])
    }

    /// Reads a sequence count and checks that `count` elements of at least `min_size` bytes fit.
    pub fn read_count(&mut self, min_size: usize) -> Result<usize, WireError> {
        let count = self.read_u32()? as usize;
        if count.saturating_mul(min_size) > self.remaining() {
            return Err(WireError::SequenceCount {
                count,
                left: self.remaining(),
            });
        }
        Ok(count)
    }

    /// Reads a string (CDR: length with the NUL; ROS 1: length without).
    pub fn read_string(&mut self) -> Result<String, WireError> {
        let bytes = self.read_string_bytes()?;
        Ok(String::from_utf8_lossy(bytes).into_owned())
    }

    /// Skips a string.
    pub fn skip_string(&mut self) -> Result<(), WireError> {
        self.read_string_bytes().map(|_| ())
    }

    fn read_string_bytes(&mut self) -> Result<&'a [u8], WireError> {
        let length = self.read_count(1)?;
        let bytes = self.take(length)?;
        Ok(match (self.nul_terminated, bytes.split_last()) {
            (true, Some((0, text))) => text,
            _ => bytes,
        })
    }

    /// Reads a wide string: a count of 16-bit units, then the units (a final NUL is dropped).
    pub fn read_wstring(&mut self) -> Result<String, WireError> {
        let units = self.read_count(2)?;
        let mut text = Vec::with_capacity(units);
        for _ in 0..units {
            text.push(self.read_u16()?);
        }
        if text.last() == Some(&0) {
            text.pop();
        }
        Ok(String::from_utf16_lossy(&text))
    }

    /// Reads `count` elements of `size` bytes as one aligned block (for bulk numeric arrays).
    /// Like Fast-CDR, an empty array is not aligned.
    pub fn take_block(&mut self, count: usize, size: usize) -> Result<&'a [u8], WireError> {
        if count == 0 {
            return Ok(&[]);
        }
        self.align(size);
        let bytes = count
            .checked_mul(size)
            .ok_or(WireError::ArrayTooLarge { count, size })?;
        self.take(bytes)
    }

    /// Whether numbers are big-endian.
    pub fn big_endian(&self) -> bool {
        self.big_endian
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_alignment_counts_from_after_the_header() {
        // header | u8 | pad 3 | u32 | f64 at offset 8
        let mut data = vec![0, 1, 0, 0, 7, 0, 0, 0, 5, 0, 0, 0];
        data.extend(2.5f64.to_le_bytes());
        let mut c = Cursor::new(&data, WireFormat::Cdr).expect("header");
        assert_eq!(c.read_u8(), Ok(7));
        assert_eq!(c.read_u32(), Ok(5));
        assert_eq!(c.read_f64(), Ok(2.5));
        assert!(c.finish().is_ok());
    }

    #[test]
    fn big_endian_strings_and_hostile_counts() {
        let mut data = vec![0, 0, 0, 0, 0, 0, 0, 3, b'h', b'i', 0];
        let mut c = Cursor::new(&data, WireFormat::Cdr).expect("header");
        assert_eq!(c.read_string().as_deref(), Ok("hi"));
        data = vec![0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        let mut c = Cursor::new(&data, WireFormat::Cdr).expect("header");
        assert_eq!(
            c.read_count(8),
            Err(WireError::SequenceCount {
                count: 0x7fff_ffff,
                left: 0
            })
        );
        let err = Cursor::new(&[0, 7, 0, 0], WireFormat::Cdr).expect_err("xcdr2");
        assert_eq!(err, WireError::Encapsulation(0, 7));
        assert!(err.to_string().contains("00 07"), "{err}");
    }
}
