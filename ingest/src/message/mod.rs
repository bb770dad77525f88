//! Message decoding driven by the definition a log carries: ROS 2 CDR (`ros2msg`), ROS 1 (`ros1msg`)
//! and JSON (`jsonschema` or schemaless), compiled once per channel.

pub mod definition;
mod error;
pub mod image;
pub mod path;
pub mod to_json;
pub mod value;
pub mod wire;

pub use error::MessageError;

use definition::{Dialect, Registry};
use path::{CompiledPath, FieldPath};
use value::Keep;
use wire::{Cursor, WireFormat};

/// The longest definition text accepted (a message with all its dependencies is a few KiB; parsed,
/// a definition takes several times its size).
pub const MAX_DEFINITION_BYTES: usize = 4 << 20;

/// How the messages of one channel are decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum Codec {
    /// ROS messages described by a `.msg` definition.
    Ros {
        /// The parsed definition.
        registry: Registry,
        /// CDR or ROS 1.
        format: WireFormat,
    },
    /// JSON text.
    Json,
}

/// Whether a schema is a ROS 2 service event (`pkg/srv/Name_Event`), which is not a message a feature
/// can use.
pub fn is_service_event(schema_name: &str) -> bool {
    schema_name.contains("/srv/") && schema_name.ends_with("_Event")
}

impl Codec {
    /// The codec for a channel, or why it has none.
    pub fn for_channel(
        message_encoding: &str,
        schema: Option<(&str, &str, &[u8])>,
    ) -> Result<Codec, MessageError> {
        let unsupported = |why: String| Err(MessageError::Unsupported(why));
        let (format, dialect) = match message_encoding {
            "json" => return Ok(Codec::Json),
            "cdr" => (WireFormat::Cdr, Dialect::Ros2),
            "ros1" => (WireFormat::Ros1, Dialect::Ros1),
            other => {
                return unsupported(format!(
                    "message encoding `{other}` is not supported (cdr, ros1 and json are)"
                ))
            }
        };
        let Some((name, encoding, data)) = schema else {
            return unsupported(format!(
                "`{message_encoding}` messages without a schema cannot be decoded"
            ));
        };
        if is_service_event(name) {
            return unsupported(format!("service event schema {name}, skipped"));
        }
        let expected = if dialect == Dialect::Ros2 {
            "ros2msg"
        } else {
            "ros1msg"
        };
        if encoding != expected {
            return unsupported(format!(
                "schema encoding `{encoding}` is not supported for `{message_encoding}` messages (use {expected})"
            ));
        }
        if data.len() > MAX_DEFINITION_BYTES {
            return unsupported(format!(
                "the definition of {name} is {} bytes, more than the {MAX_DEFINITION_BYTES} a message definition may have",
                data.len()
            ));
        }
        let Ok(text) = std::str::from_utf8(data) else {
            return unsupported(format!("the definition of {name} is not UTF-8"));
        };
        let registry = match Registry::parse(name, text, dialect) {
            Ok(registry) => registry,
            Err(e) => return unsupported(format!("definition of {name}: {e}")),
        };
        Ok(Codec::Ros { registry, format })
    }

    /// Decodes one whole message as JSON (field names and values), for `dpdata cat`.
    pub fn decode_json(&self, data: &[u8]) -> Result<serde_json::Value, MessageError> {
        match self {
            Codec::Json => {
                serde_json::from_slice(data).map_err(|e| MessageError::Json(e.to_string()))
            }
            Codec::Ros { registry, format } => {
                let mut cursor = Cursor::new(data, *format)?;
                let value = value::decode_message(registry, &mut cursor, &Keep::All)?;
                Ok(to_json::message_to_json(
                    registry,
                    registry.root_def(),
                    &value,
                ))
            }
        }
    }
}

/// The numbers a set of field paths takes from each message of one channel.
#[derive(Debug, Clone)]
pub struct Extractor {
    codec: Codec,
    paths: Vec<FieldPath>,
    compiled: Vec<CompiledPath>,
    keep: Keep,
}

/// What one message gave.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Extracted {
    /// The numbers, path after path.
    pub values: Vec<f64>,
    /// Where each path's numbers start in `values`.
    pub starts: Vec<usize>,
    /// Start offsets of quaternions in `values`.
    pub quaternions: Vec<usize>,
}

impl Extractor {
    /// Checks `paths` against the channel's definition (JSON paths are checked per message).
    pub fn new(codec: Codec, paths: Vec<FieldPath>) -> Result<Extractor, MessageError> {
        let (compiled, keep) = match &codec {
            Codec::Json => (Vec::new(), Keep::All),
            Codec::Ros { registry, .. } => {
                let compiled = paths
                    .iter()
                    .map(|p| CompiledPath::compile(registry, p))
                    .collect::<Result<Vec<_>, _>>()?;
                let mut keep = Keep::Fields(vec![None; registry.root_def().fields.len()]);
                for path in &compiled {
                    keep.merge(&path.keep);
                }
                (compiled, keep)
            }
        };
        Ok(Extractor {
            codec,
            paths,
            compiled,
            keep,
        })
    }

    /// Decodes the selected fields of one message and takes every path's numbers.
    pub fn extract(&self, data: &[u8]) -> Result<Extracted, MessageError> {
        let mut out = Extracted::default();
        self.extract_into(data, &mut out)?;
        Ok(out)
    }

    /// Like [`Extractor::extract`], into `out` (cleared first), so its buffers are reused.
    pub fn extract_into(&self, data: &[u8], out: &mut Extracted) -> Result<(), MessageError> {
        out.values.clear();
        out.starts.clear();
        out.quaternions.clear();
        match &self.codec {
            Codec::Json => {
                let message: serde_json::Value =
                    serde_json::from_slice(data).map_err(|e| MessageError::Json(e.to_string()))?;
                for path in &self.paths {
                    out.starts.push(out.values.len());
                    path::extract_json(path, &message, &mut out.values)?;
                }
            }
            Codec::Ros { registry, format } => {
                let mut cursor = Cursor::new(data, *format)?;
                let message = value::decode_message(registry, &mut cursor, &self.keep)?;
                for path in &self.compiled {
                    out.starts.push(out.values.len());
                    path.extract(registry, &message, &mut out.values, &mut out.quaternions)?;
                }
            }
        }
        Ok(())
    }

    /// Decodes the fields an image needs (see [`image::ImageMessage`]).
    pub fn codec(&self) -> &Codec {
        &self.codec
    }
}
