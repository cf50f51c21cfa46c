//! ROS decoding: a channel's schema record (`ros2msg`, `ros2idl`, `ros1msg`) + its message bytes (`cdr`,
//! `ros1`) → JSON text ([`Codec::write_json`], what `cat` prints) or a typed dynamic [`Value`]
//! ([`Codec::decode`], with [`FieldPath`] lookups, for readers of a few fields). No generated types and no
//! ROS install: the definitions come from the file.
//!
//! | module | reads | gives |
//! |---|---|---|
//! | [`msg`] | `.msg`/`.srv` text and its `MSG:` dependencies | raw definitions |
//! | [`idl`] | the IDL subset rosbag2 writes | raw definitions |
//! | [`schema`] | raw definitions | a resolved [`Schema`] (builtins added, recursion refused) |
//! | [`walk`] | CDR / ROS 1 bytes + a schema | calls on a sink, every length checked |
//! | [`json`] | walk calls | JSON text |
//! | [`value`] | walk calls | a [`Value`]; [`FieldPath`] |
//!
//! Our own walker rather than a crate: `re_ros_msg` (rerun) builds a dynamic value tree per message and has
//! no `ros2idl`, `mcapdecode` fails on big-endian CDR and on the Empty message; a walker that writes JSON
//! straight into `cat`'s buffer (byte arrays base64-encoded in one pass, no value tree) is short and is what
//! makes `cat` fast, and the same walk feeds a value builder.

pub(crate) mod idl;
pub mod json;
pub mod msg;
pub mod schema;
pub mod value;
pub mod walk;

pub use schema::{Array, Constant, Field, Message, Prim, Schema, Type};
pub use value::{FieldPath, Value};

use schema::Dialect;

/// Schema encoding of ROS 2 `.msg` definitions.
pub const ROS2MSG: &str = "ros2msg";
/// Schema encoding of ROS 2 IDL definitions.
pub const ROS2IDL: &str = "ros2idl";
/// Schema encoding of ROS 1 `.msg` definitions.
pub const ROS1MSG: &str = "ros1msg";
/// Message encoding of ROS 2 messages.
pub const CDR: &str = "cdr";
/// Message encoding of ROS 1 messages.
pub const ROS1: &str = "ros1";

/// Errors of ROS decoding: a schema that does not parse, or a message that does not decode (with the byte
/// offset in the message payload).
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    #[error("invalid schema: {what} (in `{line}`)")]
    Schema { what: String, line: String },
    #[error("invalid IDL schema: {what} at byte {offset} of the schema text")]
    Idl { what: String, offset: usize },
    #[error("schema text is not UTF-8")]
    SchemaUtf8,
    #[error("{message}: field `{field}` has type `{type_name}`, which the schema does not define")]
    UnknownType {
        message: String,
        field: String,
        type_name: String,
    },
    #[error("type {type_name} contains itself")]
    Recursive { type_name: String },
    #[error("type {type_name} is nested more than {max} deep")]
    TooDeep { type_name: String, max: usize },
    #[error(
        "schema encoding `{encoding}` is not a ROS schema encoding (ros2msg, ros2idl, ros1msg)"
    )]
    SchemaEncoding { encoding: String },
    #[error(
        "message encoding `{message_encoding}` does not go with schema encoding `{schema_encoding}` \
         (expected `{expected}`): not decoded"
    )]
    MessageEncoding {
        message_encoding: String,
        schema_encoding: String,
        expected: &'static str,
    },
    #[error("message is truncated at byte {offset}: {needed} bytes needed, {left} left")]
    Truncated {
        offset: usize,
        needed: usize,
        left: usize,
    },
    #[error("length {len} at byte {offset} is more than the {left} bytes left can hold")]
    Length {
        offset: usize,
        len: usize,
        left: usize,
    },
    #[error("more nested messages than the payload can hold, at byte {offset}")]
    TooManyMessages { offset: usize },
    #[error("string at byte {offset} is not UTF-8")]
    Utf8 { offset: usize },
    #[error(
        "field `{field}` is a wstring, which is not decoded (its CDR form differs between middlewares), at byte {offset}"
    )]
    WString { field: String, offset: usize },
    #[error(
        "CDR encapsulation {name} (0x{kind:04x}) is not decoded: only plain XCDR1 (CDR_LE, CDR_BE) is"
    )]
    Encapsulation { kind: u16, name: &'static str },
    #[error("field path `{path}` of {type_name}: {what}")]
    Path {
        path: String,
        what: String,
        type_name: String,
    },
}

/// Whether `schema_encoding` is one this module decodes.
#[must_use]
pub(crate) fn is_ros_schema(schema_encoding: &str) -> bool {
    matches!(schema_encoding, ROS2MSG | ROS2IDL | ROS1MSG)
}

/// How the messages of one ROS channel are decoded.
#[derive(Debug, Clone)]
pub struct Codec {
    schema: Schema,
}

impl Codec {
    /// The codec of a channel: its schema record's name, encoding and data, and its message encoding.
    pub fn new(
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<Codec, RosError> {
        let (dialect, expected) = match schema_encoding {
            ROS2MSG | ROS2IDL => (Dialect::Ros2, CDR),
            ROS1MSG => (Dialect::Ros1, ROS1),
            other => {
                return Err(RosError::SchemaEncoding {
                    encoding: other.to_owned(),
                });
            }
        };
        if message_encoding != expected {
            return Err(RosError::MessageEncoding {
                message_encoding: message_encoding.to_owned(),
                schema_encoding: schema_encoding.to_owned(),
                expected,
            });
        }
        let text = std::str::from_utf8(schema_data).map_err(|_| RosError::SchemaUtf8)?;
        let (mut raw, service) = if schema_encoding == ROS2IDL {
            (idl::parse(schema_name, text)?, None)
        } else {
            msg::parse(schema_name, text, dialect)?
        };
        if let Some(service) = service {
            raw.insert(
                0,
                schema::service_event(schema_name, &service.request, &service.response),
            );
        }
        Ok(Codec {
            schema: Schema::resolve(dialect, raw)?,
        })
    }

    #[must_use]
    pub fn schema(&self) -> &Schema {
        &self.schema
    }

    /// Appends the message in `data` to `out` as JSON; on error `out` is as it was.
    pub fn write_json(&self, data: &[u8], out: &mut Vec<u8>) -> Result<(), RosError> {
        let start = out.len();
        let result = walk::walk(&self.schema, data, &mut json::JsonSink { out: &mut *out });
        if result.is_err() {
            out.truncate(start);
        }
        result
    }

    /// Decodes the message in `data` into a [`Value`].
    pub fn decode(&self, data: &[u8]) -> Result<Value, RosError> {
        let mut sink = value::ValueSink::default();
        walk::walk(&self.schema, data, &mut sink)?;
        Ok(sink
            .done
            .expect("invariant: a walk that succeeds ends its root message"))
    }

    /// Checks that the message in `data` decodes, without building anything.
    pub fn check(&self, data: &[u8]) -> Result<(), RosError> {
        walk::walk(&self.schema, data, &mut walk::NullSink)
    }

    /// Resolves a dotted field path (`pose.pose.position.x`) against the channel's type.
    pub fn path(&self, path: &str) -> Result<FieldPath, RosError> {
        FieldPath::resolve(&self.schema, path)
    }
}

#[cfg(test)]
mod tests;
