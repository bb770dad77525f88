//! ROS message definitions (`ros2msg` and `ros1msg` schema text): the top-level type first, then
//! each dependency after a line of `=` and `MSG: pkg/Type`, parsed into a registry of structs.

use std::collections::BTreeMap;

/// A primitive type of the ROS interface language.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Primitive {
    /// `bool`, one byte.
    Bool,
    /// `int8` (and ROS 1 `byte`).
    I8,
    /// `uint8`, `char`, and ROS 2 `byte`.
    U8,
    /// `int16`.
    I16,
    /// `uint16`.
    U16,
    /// `int32`.
    I32,
    /// `uint32`.
    U32,
    /// `int64`.
    I64,
    /// `uint64`.
    U64,
    /// `float32`.
    F32,
    /// `float64`.
    F64,
    /// `string` (optionally bounded, the bound is not enforced).
    String,
    /// `wstring`.
    WString,
    /// ROS 1 `time`: uint32 secs, uint32 nsecs.
    Time,
    /// ROS 1 `duration`: int32 secs, int32 nsecs.
    Duration,
}

impl Primitive {
    fn parse(name: &str, ros1: bool) -> Option<Primitive> {
        let base = name.split("<=").next().unwrap_or(name);
        Some(match base {
            "bool" => Primitive::Bool,
            "int8" => Primitive::I8,
            "byte" if ros1 => Primitive::I8,
            "uint8" | "char" | "byte" => Primitive::U8,
            "int16" => Primitive::I16,
            "uint16" => Primitive::U16,
            "int32" => Primitive::I32,
            "uint32" => Primitive::U32,
            "int64" => Primitive::I64,
            "uint64" => Primitive::U64,
            "float32" => Primitive::F32,
            "float64" => Primitive::F64,
            "string" => Primitive::String,
            "wstring" => Primitive::WString,
            "time" if ros1 => Primitive::Time,
            "duration" if ros1 => Primitive::Duration,
            _ => return None,
        })
    }

    /// Size in bytes of a fixed-size primitive (strings are `None`).
    pub fn size(self) -> Option<usize> {
        Some(match self {
            Primitive::Bool | Primitive::I8 | Primitive::U8 => 1,
            Primitive::I16 | Primitive::U16 => 2,
            Primitive::I32 | Primitive::U32 | Primitive::F32 => 4,
            Primitive::I64 | Primitive::U64 | Primitive::F64 => 8,
            Primitive::Time | Primitive::Duration => 8,
            Primitive::String | Primitive::WString => return None,
        })
    }

    /// Whether values of this type are numbers (or booleans) a feature can hold.
    pub fn is_numeric(self) -> bool {
        !matches!(self, Primitive::String | Primitive::WString)
    }
}

/// The element type of a field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BaseType {
    /// A primitive.
    Primitive(Primitive),
    /// Another message, by its normalized name (`pkg/Type`).
    Message(String),
}

/// Whether a field is a single value or an array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arity {
    /// One value.
    Single,
    /// `T[N]`: exactly N values, no count on the wire.
    Fixed(usize),
    /// `T[]` or `T[<=N]`: a count, then the values.
    Sequence,
}

/// One field of a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: String,
    /// Element type.
    pub base: BaseType,
    /// Single value or array.
    pub arity: Arity,
}

/// A message type: its fields in wire order (constants dropped).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageDef {
    /// Normalized name (`pkg/Type`).
    pub name: String,
    /// Fields in order.
    pub fields: Vec<Field>,
}

impl MessageDef {
    /// The index of the field called `name`.
    pub fn field_index(&self, name: &str) -> Option<usize> {
        self.fields.iter().position(|f| f.name == name)
    }
}

/// Which dialect a definition is written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dialect {
    /// ROS 2 `.msg` (`ros2msg`).
    Ros2,
    /// ROS 1 `.msg` (`ros1msg`): `byte` is signed, `time`/`duration` are primitives, `Header` means
    /// `std_msgs/Header`.
    Ros1,
}

/// How deep message types may nest (`std_msgs/Header` in `geometry_msgs/PoseStamped` is depth 3);
/// deeper definitions are refused, so no walk over a type recurses further than this.
pub const MAX_DEPTH: usize = 64;

/// What a registry knows about each type it reaches from the root, computed once at parse time so no
/// later walk is exponential in the definition (a type used twice by each of 40 nested types).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeFacts {
    /// The fewest bytes a value of this type takes on the wire (saturating; alignment not counted).
    /// Zero only for types with no bytes at all (ROS 1 empty messages).
    pub min_size: usize,
    /// Whether every leaf is a number (or a boolean, time, duration).
    pub numeric: bool,
}

/// All message types of one schema, the root first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Registry {
    /// The top-level type's normalized name.
    pub root: String,
    /// Every type by normalized name.
    pub types: BTreeMap<String, MessageDef>,
    /// Facts about every type reachable from the root.
    facts: BTreeMap<String, TypeFacts>,
}

/// `pkg/msg/Type` and `pkg/Type` both become `pkg/Type`.
pub fn normalize_type_name(name: &str) -> String {
    let parts: Vec<&str> = name.trim().split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", ty] => format!("{pkg}/{ty}"),
        _ => name.trim().to_string(),
    }
}

fn package_of(name: &str) -> &str {
    name.split('/').next().unwrap_or("")
}

/// A definition that could not be parsed or resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DefinitionError(pub String);

impl std::fmt::Display for DefinitionError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Registry {
    /// Parses schema text for the type called `root` (as the schema record names it).
    pub fn parse(root: &str, text: &str, dialect: Dialect) -> Result<Registry, DefinitionError> {
        let ros1 = dialect == Dialect::Ros1;
        let root = normalize_type_name(root);
        let mut blocks: Vec<(String, Vec<&str>)> = vec![(root.clone(), Vec::new())];
        let mut lines = text.lines();
        while let Some(line) = lines.next() {
            let trimmed = line.trim();
            if trimmed.len() >= 3 && trimmed.chars().all(|c| c == '=') {
                // The separator is followed by `MSG: pkg/Type` (blank lines allowed in between).
                let header = lines.by_ref().map(str::trim).find(|l| !l.is_empty());
                match header.and_then(|h| h.strip_prefix("MSG:")) {
                    Some(name) => blocks.push((normalize_type_name(name), Vec::new())),
                    None => {
                        return Err(DefinitionError(format!(
                            "a `===` separator is not followed by `MSG: <type>` (found {header:?})"
                        )))
                    }
                }
                continue;
            }
            if trimmed == "---" {
                return Err(DefinitionError(
                    "the definition contains `---` (a service or action, not a message)".into(),
                ));
            }
            if let Some((_, body)) = blocks.last_mut() {
                body.push(line);
            }
        }
        let mut types = BTreeMap::new();
        for (name, body) in &blocks {
            let fields = body
                .iter()
                .filter_map(|line| parse_field(line, ros1).transpose())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| DefinitionError(format!("type {name}: {e}")))?;
            let mut fields = fields;
            if fields.is_empty() && !ros1 {
                // rosidl gives an empty ROS 2 message one byte (CDR cannot encode an empty struct).
                fields.push(Field {
                    name: "structure_needs_at_least_one_member".into(),
                    base: BaseType::Primitive(Primitive::U8),
                    arity: Arity::Single,
                });
            }
            types.entry(name.clone()).or_insert(MessageDef {
                name: name.clone(),
                fields,
            });
        }
        let mut registry = Registry {
            root,
            types,
            facts: BTreeMap::new(),
        };
        registry.resolve(dialect)?;
        let root = registry.root.clone();
        registry.analyze(&root, &mut Vec::new())?;
        Ok(registry)
    }

    /// The root type.
    pub fn root_def(&self) -> &MessageDef {
        &self.types[&self.root]
    }

    /// A type by normalized name.
    pub fn get(&self, name: &str) -> Option<&MessageDef> {
        self.types.get(name)
    }

    /// The facts about a type reachable from the root.
    pub fn facts(&self, name: &str) -> Option<TypeFacts> {
        self.facts.get(name).copied()
    }

    /// The fewest bytes one element of `base` takes on the wire.
    pub fn min_size(&self, base: &BaseType) -> usize {
        match base {
            BaseType::Primitive(p) => p.size().unwrap_or(4),
            BaseType::Message(name) => self.facts(name).map_or(0, |f| f.min_size),
        }
    }

    /// Whether every leaf under `base` is a number.
    pub fn is_numeric(&self, base: &BaseType) -> bool {
        match base {
            BaseType::Primitive(p) => p.is_numeric(),
            BaseType::Message(name) => self.facts(name).is_some_and(|f| f.numeric),
        }
    }

    /// Rewrites every message field type to the full name of a type in the registry.
    fn resolve(&mut self, dialect: Dialect) -> Result<(), DefinitionError> {
        // Sets and an index by short name, so resolving n types is n log n, not n^2.
        let known: std::collections::BTreeSet<String> = self.types.keys().cloned().collect();
        let mut by_short: BTreeMap<&str, Vec<&String>> = BTreeMap::new();
        for full in &known {
            by_short
                .entry(full.rsplit('/').next().unwrap_or(full))
                .or_default()
                .push(full);
        }
        let lookup = |owner: &str, name: &str| -> Option<String> {
            if name.contains('/') {
                let full = normalize_type_name(name);
                // Old ROS 1 bags define the header as `MSG: roslib/Header`.
                if full == "std_msgs/Header" && !known.contains(&full) {
                    let legacy = "roslib/Header".to_string();
                    return known.contains(&legacy).then_some(legacy);
                }
                return known.contains(&full).then_some(full);
            }
            let local = format!("{}/{name}", package_of(owner));
            if known.contains(&local) {
                return Some(local);
            }
            if name == "Header" && known.contains("std_msgs/Header") {
                return Some("std_msgs/Header".into());
            }
            match by_short.get(name).map(Vec::as_slice) {
                Some([only]) => Some((*only).clone()),
                _ => None,
            }
        };
        let mut resolved = BTreeMap::new();
        for (owner, def) in &self.types {
            let mut def = def.clone();
            for field in &mut def.fields {
                if let BaseType::Message(name) = &field.base {
                    let full = lookup(owner, name).ok_or_else(|| {
                        DefinitionError(format!(
                            "type {owner}: field `{}` has type `{name}`, which the definition does not include{}",
                            field.name,
                            if dialect == Dialect::Ros1 && name.contains("roslib") { " (legacy roslib/Header)" } else { "" }
                        ))
                    })?;
                    field.base = BaseType::Message(full);
                }
            }
            resolved.insert(owner.clone(), def);
        }
        self.types = resolved;
        Ok(())
    }

    /// Computes the facts of `name` and every type under it, each type once (memoized), refusing
    /// cycles, nesting deeper than [`MAX_DEPTH`] and arrays of types with no bytes (whose counts
    /// no message size could bound). `chain` is
    /// the path of types from the root; the recursion is never deeper than [`MAX_DEPTH`].
    fn analyze(
        &mut self,
        name: &str,
        chain: &mut Vec<String>,
    ) -> Result<TypeFacts, DefinitionError> {
        if let Some(facts) = self.facts(name) {
            return Ok(facts);
        }
        if chain.iter().any(|s| s == name) {
            return Err(DefinitionError(format!(
                "type {name} contains itself ({} -> {name})",
                chain.join(" -> ")
            )));
        }
        if chain.len() >= MAX_DEPTH {
            return Err(DefinitionError(format!(
                "types nest more than {MAX_DEPTH} deep: {} -> ... -> {} -> {name}",
                chain[..3].join(" -> "),
                chain[chain.len() - 3..].join(" -> ")
            )));
        }
        chain.push(name.to_string());
        let fields = self.types[name].fields.clone();
        let mut facts = TypeFacts {
            min_size: 0,
            numeric: true,
        };
        for field in &fields {
            let element = match &field.base {
                BaseType::Primitive(p) => TypeFacts {
                    min_size: p.size().unwrap_or(4),
                    numeric: p.is_numeric(),
                },
                BaseType::Message(child) => self.analyze(child, chain)?,
            };
            let size = match field.arity {
                Arity::Single => element.min_size,
                Arity::Fixed(n) if n > 0 && element.min_size == 0 => {
                    return Err(DefinitionError(format!(
                        "type {name}: field `{}` is an array of a type with no bytes",
                        field.name
                    )))
                }
                Arity::Sequence if element.min_size == 0 => {
                    return Err(DefinitionError(format!(
                        "type {name}: field `{}` is an array of a type with no bytes",
                        field.name
                    )))
                }
                Arity::Fixed(n) => n.saturating_mul(element.min_size),
                Arity::Sequence => 4,
            };
            facts.min_size = facts.min_size.saturating_add(size);
            facts.numeric &= element.numeric;
        }
        chain.pop();
        self.facts.insert(name.to_string(), facts);
        Ok(facts)
    }
}

/// Parses one line of a `.msg` body; comments, blank lines and constants give `None`.
fn parse_field(line: &str, ros1: bool) -> Result<Option<Field>, String> {
    let code = match line.find('#') {
        Some(i) => &line[..i],
        None => line,
    };
    let code = code.trim();
    if code.is_empty() {
        return Ok(None);
    }
    let (type_token, rest) = code
        .split_once(char::is_whitespace)
        .ok_or_else(|| format!("line `{code}` has a type but no field name"))?;
    let rest = rest.trim();
    // `TYPE NAME=VALUE` is a constant (a bounded type like `int32[<=5]` holds `=` only in its type).
    if rest.contains('=') {
        return Ok(None);
    }
    let name = rest
        .split_whitespace()
        .next()
        .unwrap_or_default()
        .to_string();
    let (element, arity) = match type_token.split_once('[') {
        Some((element, bracket)) => {
            let inside = bracket
                .strip_suffix(']')
                .ok_or_else(|| format!("type `{type_token}` has an unclosed `[`"))?;
            let arity = if inside.is_empty() || inside.starts_with("<=") {
                Arity::Sequence
            } else {
                Arity::Fixed(
                    inside
                        .parse()
                        .map_err(|_| format!("array size `{inside}` in `{type_token}`"))?,
                )
            };
            (element, arity)
        }
        None => (type_token, Arity::Single),
    };
    let base = match Primitive::parse(element, ros1) {
        Some(primitive) => BaseType::Primitive(primitive),
        None if ros1 && element == "Header" => BaseType::Message("std_msgs/Header".into()),
        None => BaseType::Message(element.to_string()),
    };
    Ok(Some(Field { name, base, arity }))
}

#[cfg(test)]
mod tests {
    use super::*;

    const POSE_STAMPED: &str = "std_msgs/Header header\nPose pose\n\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n================================================================================\nMSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n================================================================================\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n================================================================================\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

    #[test]
    fn parses_dependencies_defaults_and_relative_names() {
        let registry =
            Registry::parse("geometry_msgs/msg/PoseStamped", POSE_STAMPED, Dialect::Ros2)
                .expect("parse");
        assert_eq!(registry.root, "geometry_msgs/PoseStamped");
        let root = registry.root_def();
        assert_eq!(
            root.fields[1].base,
            BaseType::Message("geometry_msgs/Pose".into())
        );
        let quaternion = registry.get("geometry_msgs/Quaternion").expect("q");
        assert_eq!(quaternion.fields.len(), 4);
        assert_eq!(quaternion.fields[3].name, "w");
    }

    #[test]
    fn constants_bounds_and_arrays() {
        let text = "# comment\nuint8 DEBUG=1\nstring<=10 NAME = \"a=b\"\nint32[<=5] bounded\nstring<=8 label\nfloat64[9] covariance\nbyte[] raw\n";
        let registry = Registry::parse("pkg/msg/T", text, Dialect::Ros2).expect("parse");
        let fields = &registry.root_def().fields;
        assert_eq!(fields.len(), 4, "{fields:?}");
        assert_eq!(fields[0].arity, Arity::Sequence);
        assert_eq!(fields[1].base, BaseType::Primitive(Primitive::String));
        assert_eq!(fields[2].arity, Arity::Fixed(9));
        assert_eq!(fields[3].base, BaseType::Primitive(Primitive::U8));
    }

    #[test]
    fn ros1_header_time_and_signed_byte() {
        let text = "Header header\ntime t\nbyte b\n===\nMSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n";
        let registry = Registry::parse("pkg/T", text, Dialect::Ros1).expect("parse");
        let fields = &registry.root_def().fields;
        assert_eq!(fields[0].base, BaseType::Message("std_msgs/Header".into()));
        assert_eq!(fields[1].base, BaseType::Primitive(Primitive::Time));
        assert_eq!(fields[2].base, BaseType::Primitive(Primitive::I8));
    }

    #[test]
    fn legacy_roslib_header_stands_for_the_header() {
        let text = "Header header\nfloat64[] position\n===\nMSG: roslib/Header\nuint32 seq\ntime stamp\nstring frame_id\n";
        let registry =
            Registry::parse("sensor_msgs/JointState", text, Dialect::Ros1).expect("parse");
        assert_eq!(
            registry.root_def().fields[0].base,
            BaseType::Message("roslib/Header".into())
        );
    }

    #[test]
    fn missing_types_services_and_cycles_are_errors() {
        let err = Registry::parse("pkg/T", "Missing m\n", Dialect::Ros2).expect_err("missing");
        assert!(err.0.contains("`Missing`"), "{err}");
        let err = Registry::parse("pkg/T", "int64 a\n---\nint64 b\n", Dialect::Ros2)
            .expect_err("service");
        assert!(err.0.contains("---"), "{err}");
        let err = Registry::parse("pkg/T", "T inner\n", Dialect::Ros2).expect_err("cycle");
        assert!(err.0.contains("contains itself"), "{err}");
    }
}
