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
pub(super) fn length(data: &mut &[u8], width: usize, what: &str) -> Result<usize, String> {
    if data.len() < width {
        return Err(format!("{what}: the record ends inside a length"));
    }
    let (head, rest) = data.split_at(width);
    *data = rest;
    let mut bytes = [0u8; 8];
    bytes[..width].copy_from_slice(head);
    usize::try_from(u64::from_le_bytes(bytes)).map_err(|_| format!("{what}: a length past usize"))
}

/// Takes `n` bytes off `data`, or says the length lies.
pub(super) fn skip<'a>(data: &mut &'a [u8], n: usize, what: &str) -> Result<&'a [u8], String> {
    if n > data.len() {
        return Err(format!(
            "{what}: a length of {n} bytes where the record has {} left",
            data.len()
        ));
    }
    let (head, rest) = data.split_at(n);
    *data = rest;
    Ok(head)
}

/// Checks every length inside a record of type `opcode` against the record's size.
pub fn check(opcode: u8, mut data: &[u8]) -> Result<(), String> {
    let what = format!("record with opcode {opcode:#04x}");
    for field in layout(opcode) {
        match *field {
            Fixed(n) => {
                skip(&mut data, n, &what)?;
            }
            Bytes32 | Bytes64 => {
                let n = length(
                    &mut data,
                    if matches!(field, Bytes32) { 4 } else { 8 },
                    &what,
                )?;
                skip(&mut data, n, &what)?;
            }
            FixedMap(entry) => {
                let n = length(&mut data, 4, &what)?;
                let entries = skip(&mut data, n, &what)?;
                if entries.len() % entry != 0 {
                    return Err(format!(
                        "{what}: a map of {n} bytes in {entry}-byte entries"
                    ));
                }
            }
            StringMap => {
                let n = length(&mut data, 4, &what)?;
                let mut entries = skip(&mut data, n, &what)?;
                while !entries.is_empty() {
                    for _ in 0..2 {
                        let n = length(&mut entries, 4, &what)?;
                        skip(&mut entries, n, &what)?;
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
pub fn records(section: &[u8]) -> impl Iterator<Item = Result<(u8, &[u8]), String>> {
    let mut rest = section;
    std::iter::from_fn(move || {
        let (&opcode, mut tail) = rest.split_first()?;
        let record = length(&mut tail, 8, "summary record")
            .and_then(|n| skip(&mut tail, n, "summary record"))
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
        assert!(error.contains("335722752"), "{error}");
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
        assert!(check(0x0C, &metadata).expect_err("map").contains("bytes"));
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
