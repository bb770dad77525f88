//! Field paths: which numbers of a message a feature takes.
//!
//! `position`, `pose.position.x`, `pose.orientation` (a struct gives all its numbers in order),
//! `data[0:7]` and `data[3]` (slices and indices of arrays), `transforms[0].transform.translation`,
//! and `position{shoulder,elbow}`: the elements of `position` at the indices those names have in the
//! message's own `name` list (JointState; the order differs between publishers).

use super::definition::{Arity, BaseType, MessageDef, Primitive, Registry};
use super::value::{Keep, Value};
use super::MessageError;

/// How an array field is narrowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Select {
    /// The whole field.
    Whole,
    /// `[i]`.
    Index(usize),
    /// `[a:b]`, either end optional, as in Python.
    Slice(Option<usize>, Option<usize>),
    /// `{a,b}`: by name, through the sibling `name` list.
    Names(Vec<String>),
}

/// One `.`-separated step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Segment {
    /// Field name.
    pub field: String,
    /// Narrowing of an array field.
    pub select: Select,
}

/// A parsed field path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldPath {
    /// The text as written.
    pub text: String,
    /// Its steps.
    pub segments: Vec<Segment>,
}

impl std::fmt::Display for FieldPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl FieldPath {
    /// Parses `a.b[0:3]`, `position{j1,j2}` and the like.
    pub fn parse(text: &str) -> Result<FieldPath, MessageError> {
        let bad = |why: &str| MessageError::PathSyntax {
            path: text.to_string(),
            reason: why.to_string(),
        };
        let mut segments = Vec::new();
        let mut rest = text.trim();
        if rest.is_empty() {
            return Err(bad("empty"));
        }
        loop {
            let end = rest.find(['.', '[', '{']).unwrap_or(rest.len());
            let field = &rest[..end];
            if field.is_empty() || !field.chars().all(|c| c.is_alphanumeric() || c == '_') {
                return Err(bad(&format!("`{field}` is not a field name")));
            }
            rest = &rest[end..];
            let select = if let Some(inner) = rest.strip_prefix('[') {
                let close = inner.find(']').ok_or_else(|| bad("unclosed `[`"))?;
                let body = &inner[..close];
                rest = &inner[close + 1..];
                let number = |s: &str| -> Result<Option<usize>, MessageError> {
                    let s = s.trim();
                    if s.is_empty() {
                        return Ok(None);
                    }
                    s.parse()
                        .map(Some)
                        .map_err(|_| bad(&format!("`{s}` is not an index")))
                };
                match body.split_once(':') {
                    Some((a, b)) => Select::Slice(number(a)?, number(b)?),
                    None => Select::Index(number(body)?.ok_or_else(|| bad("empty `[]`"))?),
                }
            } else if let Some(inner) = rest.strip_prefix('{') {
                let close = inner.find('}').ok_or_else(|| bad("unclosed `{`"))?;
                let names: Vec<String> = inner[..close]
                    .split(',')
                    .map(|n| n.trim().to_string())
                    .collect();
                if names.iter().any(String::is_empty) {
                    return Err(bad("an empty name in `{...}`"));
                }
                rest = &inner[close + 1..];
                Select::Names(names)
            } else {
                Select::Whole
            };
            segments.push(Segment {
                field: field.to_string(),
                select,
            });
            if rest.is_empty() {
                break;
            }
            rest = rest
                .strip_prefix('.')
                .ok_or_else(|| bad(&format!("unexpected `{rest}`")))?;
        }
        Ok(FieldPath {
            text: text.trim().to_string(),
            segments,
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Step {
    field: usize,
    select: Select,
    /// For `{names}`: the index of the sibling `name` field.
    name_field: Option<usize>,
    base: BaseType,
    is_array: bool,
}

/// A path checked against a message definition.
#[derive(Debug, Clone, PartialEq)]
pub struct CompiledPath {
    path: FieldPath,
    steps: Vec<Step>,
    /// The fields decoding must keep for this path.
    pub keep: Keep,
}

fn field_names(def: &MessageDef) -> String {
    def.fields
        .iter()
        .map(|f| f.name.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Checks that every leaf under `base` is a number; names the path otherwise.
fn numeric_leaves(registry: &Registry, base: &BaseType, at: &str) -> Result<(), MessageError> {
    if registry.is_numeric(base) {
        return Ok(());
    }
    let reason = match base {
        BaseType::Primitive(_) => "is a string, not a number".to_string(),
        BaseType::Message(name) => format!("({name}) holds strings, not only numbers"),
    };
    Err(MessageError::PathNotInType {
        path: at.to_string(),
        reason,
    })
}

impl CompiledPath {
    /// Resolves `path` against the root type of `registry`.
    pub fn compile(registry: &Registry, path: &FieldPath) -> Result<CompiledPath, MessageError> {
        let in_type = |reason: String| MessageError::PathNotInType {
            path: path.text.clone(),
            reason,
        };
        let mut def = registry.root_def();
        let mut steps = Vec::new();
        let last = path.segments.len() - 1;
        for (i, segment) in path.segments.iter().enumerate() {
            let field_index = def.field_index(&segment.field).ok_or_else(|| {
                in_type(format!(
                    "{} has no field `{}` (it has {})",
                    def.name,
                    segment.field,
                    field_names(def)
                ))
            })?;
            let field = &def.fields[field_index];
            let is_array = field.arity != Arity::Single;
            if segment.select != Select::Whole && !is_array {
                return Err(in_type(format!(
                    "`{}` is not an array, so it cannot be indexed",
                    segment.field
                )));
            }
            let name_field = match &segment.select {
                Select::Names(_) => {
                    let index = def.field_index("name").filter(|&n| {
                        def.fields[n].base == BaseType::Primitive(Primitive::String)
                            && def.fields[n].arity != Arity::Single
                    });
                    Some(index.ok_or_else(|| {
                        in_type(format!(
                            "selecting by name needs a `string[] name` field next to `{}` in {}",
                            segment.field, def.name
                        ))
                    })?)
                }
                _ => None,
            };
            let element_selected = matches!(segment.select, Select::Index(_));
            match &field.base {
                BaseType::Message(name) if i < last => {
                    if is_array && !element_selected {
                        return Err(in_type(format!(
                            "`{}` is an array; pick one element with `[i]` before `.`",
                            segment.field
                        )));
                    }
                    def = registry
                        .get(name)
                        .ok_or_else(|| in_type(format!("unknown type {name}")))?;
                }
                BaseType::Primitive(_) if i < last => {
                    return Err(in_type(format!(
                        "`{}` is a {} value and has no fields",
                        segment.field,
                        if is_array {
                            "primitive array"
                        } else {
                            "primitive"
                        }
                    )))
                }
                base => numeric_leaves(registry, base, &path.text)?,
            }
            steps.push(Step {
                field: field_index,
                select: segment.select.clone(),
                name_field,
                base: field.base.clone(),
                is_array,
            });
        }
        let keep = Self::keep_for(registry, &steps);
        Ok(CompiledPath {
            path: path.clone(),
            steps,
            keep,
        })
    }

    fn keep_for(registry: &Registry, steps: &[Step]) -> Keep {
        let mut keep = Keep::All;
        let mut def = registry.root_def();
        let mut defs = Vec::new();
        for step in steps {
            defs.push(def);
            if let BaseType::Message(name) = &step.base {
                if let Some(next) = registry.get(name) {
                    def = next;
                }
            }
        }
        for (step, def) in steps.iter().zip(defs).rev() {
            let mut fields = vec![None; def.fields.len()];
            fields[step.field] = Some(keep);
            if let Some(names) = step.name_field {
                fields[names] = Some(Keep::All);
            }
            keep = Keep::Fields(fields);
        }
        keep
    }

    /// The path as written.
    pub fn path(&self) -> &FieldPath {
        &self.path
    }

    /// Appends this path's numbers from a decoded message to `out`; the start of each quaternion
    /// (`geometry_msgs/Quaternion`) among them goes to `quaternions`.
    pub fn extract(
        &self,
        registry: &Registry,
        message: &Value,
        out: &mut Vec<f64>,
        quaternions: &mut Vec<usize>,
    ) -> Result<(), MessageError> {
        let in_message = |reason: String| MessageError::PathNotInMessage {
            path: self.path.text.clone(),
            reason,
        };
        let mut node = message;
        for (i, step) in self.steps.iter().enumerate() {
            let Value::Struct(fields) = node else {
                return Err(in_message(format!("not a message at step {i}")));
            };
            let value = fields
                .get(step.field)
                .ok_or_else(|| in_message("field missing".into()))?;
            if !step.is_array || step.select == Select::Whole {
                node = value;
                continue;
            }
            let len = array_len(value);
            let indices: Vec<usize> = match &step.select {
                Select::Index(index) if *index < len => vec![*index],
                Select::Index(index) => {
                    return Err(in_message(format!(
                        "index {index} is out of range (the array has {len} elements)"
                    )))
                }
                Select::Slice(a, b) => {
                    let (a, b) = (a.unwrap_or(0).min(len), b.unwrap_or(len).min(len));
                    (a..b.max(a)).collect()
                }
                Select::Names(names) => {
                    let list = step.name_field.and_then(|n| fields.get(n));
                    let Some(Value::List(known)) = list else {
                        return Err(in_message("no name list".into()));
                    };
                    names
                        .iter()
                        .map(|name| {
                            known
                                .iter()
                                .position(|k| matches!(k, Value::Str(s) if s == name))
                                .filter(|&at| at < len)
                                .ok_or_else(|| {
                                    let all: Vec<String> = known
                                        .iter()
                                        .filter_map(|k| match k {
                                            Value::Str(s) => Some(s.clone()),
                                            _ => None,
                                        })
                                        .collect();
                                    in_message(format!(
                                        "no `{name}` among the names {all:?} (or no value for it)"
                                    ))
                                })
                        })
                        .collect::<Result<_, _>>()?
                }
                Select::Whole => unreachable!("handled above"),
            };
            if i + 1 < self.steps.len() {
                // Only `[i]` of a message array continues with `.field` (checked when compiling).
                let Value::List(items) = value else {
                    return Err(in_message("not a message array".into()));
                };
                node = &items[indices[0]];
                continue;
            }
            for index in indices {
                flatten_element(registry, &step.base, value, index, out, quaternions)
                    .map_err(|reason| in_message(reason.into()))?;
            }
            return Ok(());
        }
        let base = &self.steps[self.steps.len() - 1].base;
        flatten(registry, base, node, out, quaternions).map_err(|reason| in_message(reason.into()))
    }
}

fn array_len(value: &Value) -> usize {
    match value {
        Value::List(items) => items.len(),
        Value::Bytes(bytes) => bytes.len(),
        Value::Floats(values) => values.len(),
        _ => 0,
    }
}

fn flatten_element(
    registry: &Registry,
    base: &BaseType,
    array: &Value,
    index: usize,
    out: &mut Vec<f64>,
    quaternions: &mut Vec<usize>,
) -> Result<(), &'static str> {
    match array {
        Value::Floats(values) => out.push(values[index]),
        Value::Bytes(bytes) => out.push(f64::from(bytes[index])),
        Value::List(items) => flatten(registry, base, &items[index], out, quaternions)?,
        _ => return Err("not an array"),
    }
    Ok(())
}

/// Every number under `value` in definition order.
fn flatten(
    registry: &Registry,
    base: &BaseType,
    value: &Value,
    out: &mut Vec<f64>,
    quaternions: &mut Vec<usize>,
) -> Result<(), &'static str> {
    match value {
        Value::Bool(b) => out.push(f64::from(u8::from(*b))),
        Value::Int(i) => out.push(*i as f64),
        Value::UInt(u) => out.push(*u as f64),
        Value::Float(f) => out.push(*f),
        Value::Floats(values) => out.extend_from_slice(values),
        Value::Bytes(bytes) => out.extend(bytes.iter().map(|b| f64::from(*b))),
        Value::List(items) => {
            for item in items {
                flatten(registry, base, item, out, quaternions)?;
            }
        }
        Value::Struct(fields) => {
            let def = match base {
                BaseType::Message(name) => registry.get(name),
                BaseType::Primitive(_) => None,
            };
            if let Some(def) = def {
                if def.name.ends_with("/Quaternion") && def.fields.len() == 4 {
                    quaternions.push(out.len());
                }
                for (field, value) in def.fields.iter().zip(fields) {
                    flatten(registry, &field.base, value, out, quaternions)?;
                }
            } else {
                // ROS 1 time and duration: two integers.
                for value in fields {
                    flatten(registry, base, value, out, quaternions)?;
                }
            }
        }
        Value::Str(_) => return Err("a string is not a number"),
        Value::Skipped => return Err("a skipped field"),
    }
    Ok(())
}

/// Appends the numbers `path` selects from a JSON message (objects in key order).
pub fn extract_json(
    path: &FieldPath,
    message: &serde_json::Value,
    out: &mut Vec<f64>,
) -> Result<(), MessageError> {
    use serde_json::Value as Json;
    let in_message = |reason: String| MessageError::PathNotInMessage {
        path: path.text.clone(),
        reason,
    };
    let mut node = message;
    for (i, segment) in path.segments.iter().enumerate() {
        let parent = node;
        node = parent
            .get(&segment.field)
            .ok_or_else(|| in_message(format!("no key `{}`", segment.field)))?;
        if segment.select == Select::Whole {
            continue;
        }
        let items = node
            .as_array()
            .ok_or_else(|| in_message(format!("`{}` is not an array", segment.field)))?;
        let indices: Vec<usize> = match &segment.select {
            Select::Index(index) => vec![*index],
            Select::Slice(a, b) => {
                let (a, b) = (
                    a.unwrap_or(0).min(items.len()),
                    b.unwrap_or(items.len()).min(items.len()),
                );
                (a..b.max(a)).collect()
            }
            Select::Names(names) => {
                let known = parent.get("name").and_then(Json::as_array).ok_or_else(|| {
                    in_message(format!("no `name` list next to `{}`", segment.field))
                })?;
                names
                    .iter()
                    .map(|name| {
                        known
                            .iter()
                            .position(|k| k.as_str() == Some(name))
                            .ok_or_else(|| in_message(format!("no `{name}` in `name`")))
                    })
                    .collect::<Result<_, _>>()?
            }
            Select::Whole => unreachable!("handled above"),
        };
        let picked = |index: usize| {
            items.get(index).ok_or_else(|| {
                in_message(format!(
                    "index {index} is out of range ({} elements)",
                    items.len()
                ))
            })
        };
        if i + 1 < path.segments.len() {
            node = picked(indices[0])?;
            continue;
        }
        for index in indices {
            flatten_json(picked(index)?, out).map_err(|bad| in_message(not_a_number(bad)))?;
        }
        return Ok(());
    }
    flatten_json(node, out).map_err(|bad| in_message(not_a_number(bad)))
}

/// Every number under `value`, or the first value that is not one.
fn flatten_json<'a>(
    value: &'a serde_json::Value,
    out: &mut Vec<f64>,
) -> Result<(), &'a serde_json::Value> {
    use serde_json::Value as Json;
    match value {
        Json::Bool(b) => out.push(f64::from(u8::from(*b))),
        Json::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
        Json::Array(items) => items.iter().try_for_each(|v| flatten_json(v, out))?,
        Json::Object(map) => map.values().try_for_each(|v| flatten_json(v, out))?,
        Json::String(_) | Json::Null => return Err(value),
    }
    Ok(())
}

fn not_a_number(value: &serde_json::Value) -> String {
    match value {
        serde_json::Value::String(s) => format!("the string {s:?} is not a number"),
        other => format!("{other} is not a number"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_documented_forms() {
        let p = FieldPath::parse("position{shoulder, elbow}").expect("names");
        assert_eq!(
            p.segments[0].select,
            Select::Names(vec!["shoulder".into(), "elbow".into()])
        );
        let p = FieldPath::parse("data[0:7]").expect("slice");
        assert_eq!(p.segments[0].select, Select::Slice(Some(0), Some(7)));
        let p = FieldPath::parse("transforms[0].transform.translation").expect("nested");
        assert_eq!(p.segments.len(), 3);
        assert_eq!(p.segments[0].select, Select::Index(0));
        for bad in ["", "a..b", "a[", "a{}", "a[x]", "a]"] {
            assert!(FieldPath::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn json_paths_select_by_key_index_and_name() {
        let message = serde_json::json!({
            "name": ["b", "a"],
            "position": [2.0, 1.0],
            "pose": {"position": {"x": 1, "y": 2, "z": 3}},
            "flag": true
        });
        let mut out = Vec::new();
        for path in ["position{a,b}", "pose.position", "position[1:]", "flag"] {
            extract_json(&FieldPath::parse(path).expect("path"), &message, &mut out)
                .expect("extract");
        }
        assert_eq!(out, vec![1.0, 2.0, 1.0, 2.0, 3.0, 1.0, 1.0]);
        let err = extract_json(
            &FieldPath::parse("position{c}").expect("p"),
            &message,
            &mut out,
        )
        .expect_err("missing");
        assert!(err.to_string().contains("`c`"), "{err}");
    }
}
