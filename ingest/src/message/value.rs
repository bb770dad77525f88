//! Decoding a message into a dynamic value, driven by its definition: all fields, or only the fields a
//! [`Keep`] mask selects (the others are skipped without allocating).

use super::definition::{Arity, BaseType, Field, MessageDef, Primitive, Registry};
use super::wire::{Cursor, WireError};

/// A decoded value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `bool`.
    Bool(bool),
    /// Signed integers.
    Int(i64),
    /// Unsigned integers.
    UInt(u64),
    /// `float32` (widened exactly) and `float64`.
    Float(f64),
    /// Strings.
    Str(String),
    /// `uint8`/`char`/ROS 2 `byte` arrays, kept as bytes (image data).
    Bytes(Vec<u8>),
    /// `float32`/`float64` arrays.
    Floats(Vec<f64>),
    /// Arrays of anything else.
    List(Vec<Value>),
    /// A message: one value per field, in definition order.
    Struct(Vec<Value>),
    /// A field the mask did not ask for.
    Skipped,
}

/// Which fields to decode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Keep {
    /// The whole value.
    All,
    /// Per field of a message (by index): `None` skips it.
    Fields(Vec<Option<Keep>>),
}

impl Keep {
    /// Adds what `other` keeps to `self`.
    pub fn merge(&mut self, other: &Keep) {
        match (&mut *self, other) {
            (Keep::All, _) => {}
            (_, Keep::All) => *self = Keep::All,
            (Keep::Fields(mine), Keep::Fields(theirs)) => {
                for (m, t) in mine.iter_mut().zip(theirs) {
                    match (m.as_mut(), t) {
                        (_, None) => {}
                        (None, Some(t)) => *m = Some(t.clone()),
                        (Some(m), Some(t)) => m.merge(t),
                    }
                }
            }
        }
    }
}

/// Decodes a whole message of the registry's root type and checks nothing is left over.
pub fn decode_message(
    registry: &Registry,
    cursor: &mut Cursor<'_>,
    keep: &Keep,
) -> Result<Value, WireError> {
    let value = decode_struct(registry, registry.root_def(), cursor, keep)?;
    if *keep == Keep::All {
        cursor.finish()?;
    }
    Ok(value)
}

fn decode_struct(
    registry: &Registry,
    def: &MessageDef,
    cursor: &mut Cursor<'_>,
    keep: &Keep,
) -> Result<Value, WireError> {
    let mut values = Vec::with_capacity(def.fields.len());
    for (index, field) in def.fields.iter().enumerate() {
        let wanted = match keep {
            Keep::All => Some(&Keep::All),
            Keep::Fields(fields) => fields.get(index).and_then(Option::as_ref),
        };
        let value = match wanted {
            Some(keep) => decode_field(registry, field, cursor, keep),
            None => skip_field(registry, field, cursor).map(|()| Value::Skipped),
        }
        .map_err(|e| WireError::InField {
            field: format!("{}.{}", def.name, field.name),
            error: Box::new(e),
        })?;
        values.push(value);
    }
    Ok(Value::Struct(values))
}

/// The number of elements of an array field, checked against the bytes left (every element takes at
/// least one byte: the registry refuses arrays of types with no bytes), so no count read from a
/// message or declared by a schema can allocate more than the message holds.
fn element_count(
    registry: &Registry,
    field: &Field,
    cursor: &mut Cursor<'_>,
) -> Result<Option<usize>, WireError> {
    let min_size = registry.min_size(&field.base).max(1);
    match field.arity {
        Arity::Single => Ok(None),
        Arity::Fixed(n) if n.saturating_mul(min_size) > cursor.remaining() => {
            Err(WireError::FixedArray {
                count: n,
                needed: n.saturating_mul(min_size),
                left: cursor.remaining(),
            })
        }
        Arity::Fixed(n) => Ok(Some(n)),
        Arity::Sequence => cursor.read_count(min_size).map(Some),
    }
}

/// Whether values of `base` take no bytes at all (ROS 1 empty messages): they are not walked.
fn is_empty_type(registry: &Registry, base: &BaseType) -> bool {
    matches!(base, BaseType::Message(_)) && registry.min_size(base) == 0
}

fn decode_field(
    registry: &Registry,
    field: &Field,
    cursor: &mut Cursor<'_>,
    keep: &Keep,
) -> Result<Value, WireError> {
    let Some(count) = element_count(registry, field, cursor)? else {
        return decode_one(registry, &field.base, cursor, keep);
    };
    match &field.base {
        BaseType::Primitive(Primitive::U8) => Ok(Value::Bytes(cursor.take(count)?.to_vec())),
        BaseType::Primitive(Primitive::F64) => {
            let block = cursor.take_block(count, 8)?;
            let big = cursor.big_endian();
            Ok(Value::Floats(
                block
                    .chunks_exact(8)
                    .map(|b| {
                        let bytes: [u8; 8] = b.try_into().unwrap_or_default();
                        if big {
                            f64::from_be_bytes(bytes)
                        } else {
                            f64::from_le_bytes(bytes)
                        }
                    })
                    .collect(),
            ))
        }
        BaseType::Primitive(Primitive::F32) => {
            let block = cursor.take_block(count, 4)?;
            let big = cursor.big_endian();
            Ok(Value::Floats(
                block
                    .chunks_exact(4)
                    .map(|b| {
                        let bytes: [u8; 4] = b.try_into().unwrap_or_default();
                        f64::from(if big {
                            f32::from_be_bytes(bytes)
                        } else {
                            f32::from_le_bytes(bytes)
                        })
                    })
                    .collect(),
            ))
        }
        base => (0..count)
            .map(|_| decode_one(registry, base, cursor, keep))
            .collect::<Result<Vec<_>, _>>()
            .map(Value::List),
    }
}

fn decode_one(
    registry: &Registry,
    base: &BaseType,
    cursor: &mut Cursor<'_>,
    keep: &Keep,
) -> Result<Value, WireError> {
    let primitive = match base {
        BaseType::Message(_) if is_empty_type(registry, base) => {
            return Ok(Value::Struct(Vec::new()))
        }
        BaseType::Message(name) => {
            let def = registry
                .get(name)
                .ok_or_else(|| WireError::UnknownType(name.clone()))?;
            return decode_struct(registry, def, cursor, keep);
        }
        BaseType::Primitive(p) => *p,
    };
    Ok(match primitive {
        Primitive::Bool => Value::Bool(cursor.read_u8()? != 0),
        Primitive::I8 => Value::Int(i64::from(cursor.read_u8()? as i8)),
        Primitive::U8 => Value::UInt(u64::from(cursor.read_u8()?)),
        Primitive::I16 => Value::Int(i64::from(cursor.read_i16()?)),
        Primitive::U16 => Value::UInt(u64::from(cursor.read_u16()?)),
        Primitive::I32 => Value::Int(i64::from(cursor.read_i32()?)),
        Primitive::U32 => Value::UInt(u64::from(cursor.read_u32()?)),
        Primitive::I64 => Value::Int(cursor.read_i64()?),
        Primitive::U64 => Value::UInt(cursor.read_u64()?),
        Primitive::F32 => Value::Float(f64::from(cursor.read_f32()?)),
        Primitive::F64 => Value::Float(cursor.read_f64()?),
        Primitive::String => Value::Str(cursor.read_string()?),
        Primitive::WString => Value::Str(cursor.read_wstring()?),
        Primitive::Time => Value::Struct(vec![
            Value::UInt(u64::from(cursor.read_u32()?)),
            Value::UInt(u64::from(cursor.read_u32()?)),
        ]),
        Primitive::Duration => Value::Struct(vec![
            Value::Int(i64::from(cursor.read_i32()?)),
            Value::Int(i64::from(cursor.read_i32()?)),
        ]),
    })
}

fn skip_field(
    registry: &Registry,
    field: &Field,
    cursor: &mut Cursor<'_>,
) -> Result<(), WireError> {
    if is_empty_type(registry, &field.base) {
        return Ok(());
    }
    let count = element_count(registry, field, cursor)?.unwrap_or(1);
    match &field.base {
        BaseType::Primitive(p) => match p.size() {
            Some(size) => cursor.take_block(count, size).map(|_| ()),
            None => (0..count).try_for_each(|_| match p {
                Primitive::WString => cursor.read_wstring().map(|_| ()),
                _ => cursor.skip_string(),
            }),
        },
        BaseType::Message(name) => {
            let def = registry
                .get(name)
                .ok_or_else(|| WireError::UnknownType(name.clone()))?;
            (0..count).try_for_each(|_| {
                def.fields
                    .iter()
                    .try_for_each(|f| skip_field(registry, f, cursor))
            })
        }
    }
}
