//! Decoded values as JSON objects with field names (`dpdata cat`): non-finite floats become the strings
//! `"NaN"`, `"Infinity"` and `"-Infinity"`, byte arrays lists of integers.

use serde_json::{Map, Number, Value as Json};

use super::definition::{BaseType, MessageDef, Primitive, Registry};
use super::value::Value;

fn float(v: f64) -> Json {
    match Number::from_f64(v) {
        Some(n) => Json::Number(n),
        None if v.is_nan() => Json::String("NaN".into()),
        None if v > 0.0 => Json::String("Infinity".into()),
        None => Json::String("-Infinity".into()),
    }
}

/// A message value of type `def` as a JSON object.
pub fn message_to_json(registry: &Registry, def: &MessageDef, value: &Value) -> Json {
    let Value::Struct(values) = value else {
        return Json::Null;
    };
    let mut object = Map::new();
    for (field, value) in def.fields.iter().zip(values) {
        if *value == Value::Skipped {
            continue;
        }
        object.insert(
            field.name.clone(),
            field_to_json(registry, &field.base, value),
        );
    }
    Json::Object(object)
}

fn field_to_json(registry: &Registry, base: &BaseType, value: &Value) -> Json {
    match (base, value) {
        (BaseType::Message(name), Value::Struct(_)) => match registry.get(name) {
            Some(def) => message_to_json(registry, def, value),
            None => Json::Null,
        },
        (BaseType::Primitive(Primitive::Time | Primitive::Duration), Value::Struct(parts)) => {
            let mut object = Map::new();
            for (name, part) in ["sec", "nanosec"].iter().zip(parts) {
                object.insert((*name).into(), field_to_json(registry, base, part));
            }
            Json::Object(object)
        }
        (_, Value::List(items)) => Json::Array(
            items
                .iter()
                .map(|item| field_to_json(registry, base, item))
                .collect(),
        ),
        (_, Value::Bytes(bytes)) => Json::Array(bytes.iter().map(|b| Json::from(*b)).collect()),
        (_, Value::Floats(values)) => Json::Array(values.iter().map(|v| float(*v)).collect()),
        (_, Value::Bool(b)) => Json::Bool(*b),
        (_, Value::Int(i)) => Json::from(*i),
        (_, Value::UInt(u)) => Json::from(*u),
        (_, Value::Float(f)) => float(*f),
        (_, Value::Str(s)) => Json::String(s.clone()),
        (_, Value::Struct(_) | Value::Skipped) => Json::Null,
    }
}
