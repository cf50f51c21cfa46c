//! Convert, stage 2 for numeric topics (`--numeric-topic`): one channel's protobuf (the file's descriptor, read
//! with `prost-reflect`) or JSON (`serde_json`) messages → a flat `f32` vector of every numeric field, with the
//! field paths as element names.
//!
//! Fields are flattened depth-first in declaration order (JSON: the key order of the first message). Numbers,
//! enums and bools become `f32`; a repeated numeric field gives its elements (`covariance[0]`, …); strings,
//! bytes, maps and nested messages without a numeric field are skipped. The first message fixes the names and
//! so the length; a later message with another shape is an error naming the file, topic and log time.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use prost_reflect::{DynamicMessage, FieldDescriptor, Kind, MessageDescriptor, Value};
use serde::de::{DeserializeSeed, MapAccess, SeqAccess, Visitor};

use super::error::ConvertError;

/// Nested messages deeper than this are not followed (recursive message types).
const MAX_DEPTH: usize = 8;

/// The numeric fields of a protobuf message type, in declaration order.
#[derive(Debug, Clone)]
enum Node {
    /// A number, enum or bool field (singular or repeated).
    Scalar {
        field: FieldDescriptor,
        repeated: bool,
    },
    /// A message field with a numeric field somewhere below it (singular or repeated).
    Message {
        field: FieldDescriptor,
        repeated: bool,
        children: Vec<Node>,
    },
}

#[derive(Debug, Clone)]
enum Format {
    Protobuf {
        descriptor: MessageDescriptor,
        plan: Vec<Node>,
    },
    Json,
}

/// Decodes the messages of one numeric channel into flat `f32` vectors of a fixed length.
#[derive(Debug, Clone)]
pub(crate) struct NumericDecoder {
    topic: String,
    format: Format,
    /// Set by the first message.
    names: Option<Vec<String>>,
    /// JSON: position of each name (later messages may order their keys differently).
    index: HashMap<String, usize>,
}

impl NumericDecoder {
    /// A decoder for a channel with the given schema and message encodings. Protobuf needs the schema's
    /// descriptor set; JSON needs nothing. Other encodings, and protobuf types without a single numeric field,
    /// are errors.
    pub fn new(
        path: &Path,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        message_encoding: &str,
        descriptor_set: &[u8],
    ) -> Result<NumericDecoder, ConvertError> {
        let format = match (schema_encoding, message_encoding) {
            (_, "json") => Format::Json,
            ("protobuf", "protobuf") => {
                let pool = crate::schema::messages::decode_descriptor_set(descriptor_set).map_err(
                    |source| ConvertError::Descriptor {
                        path: path.to_owned(),
                        topic: topic.to_owned(),
                        schema: schema_name.to_owned(),
                        source,
                    },
                )?;
                let descriptor = pool.get_message_by_name(schema_name).ok_or_else(|| {
                    ConvertError::UnsupportedSchema {
                        path: path.to_owned(),
                        topic: topic.to_owned(),
                        schema: schema_name.to_owned(),
                        encoding: "protobuf (message not in its descriptor set)".to_owned(),
                        role: "numeric",
                    }
                })?;
                let plan = plan(&descriptor, 0);
                if plan.is_empty() {
                    return Err(ConvertError::NoNumericField {
                        path: path.to_owned(),
                        topic: topic.to_owned(),
                        fields: list_or_none(descriptor.fields().map(|f| describe_field(&f))),
                    });
                }
                Format::Protobuf { descriptor, plan }
            }
            _ => {
                return Err(ConvertError::UnsupportedSchema {
                    path: path.to_owned(),
                    topic: topic.to_owned(),
                    schema: schema_name.to_owned(),
                    encoding: format!("{schema_encoding}/{message_encoding}"),
                    role: "numeric (protobuf or JSON)",
                });
            }
        };
        Ok(NumericDecoder {
            topic: topic.to_owned(),
            format,
            names: None,
            index: HashMap::new(),
        })
    }

    /// The element names, once the first message has been decoded.
    #[must_use]
    pub fn names(&self) -> Option<&[String]> {
        self.names.as_deref()
    }

    /// Decodes one message into its numeric values. The first message fixes the names (returned as `true`
    /// in the second place: the caller hands them on once).
    pub fn decode(
        &mut self,
        path: &Path,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(Vec<f32>, bool), ConvertError> {
        let first = self.names.is_none();
        let values = match &self.format {
            Format::Protobuf { descriptor, plan } => {
                let msg = DynamicMessage::decode(descriptor.clone(), data).map_err(|source| {
                    ConvertError::Decode {
                        path: path.to_owned(),
                        topic: self.topic.clone(),
                        log_time_ns,
                        source,
                    }
                })?;
                let mut values = Vec::with_capacity(self.names.as_ref().map_or(16, Vec::len));
                if first {
                    let mut names = Vec::new();
                    flatten_protobuf(&msg, plan, "", &mut values, Some(&mut names));
                    if names.is_empty() {
                        return Err(ConvertError::NoNumericField {
                            path: path.to_owned(),
                            topic: self.topic.clone(),
                            fields: list_or_none(descriptor.fields().map(|f| describe_field(&f))),
                        });
                    }
                    self.names = Some(names);
                } else {
                    flatten_protobuf(&msg, plan, "", &mut values, None);
                }
                values
            }
            Format::Json => {
                let (pairs, skipped) =
                    flatten_json(data).map_err(|source| ConvertError::DecodeJson {
                        path: path.to_owned(),
                        topic: self.topic.clone(),
                        log_time_ns,
                        source,
                    })?;
                if first {
                    if pairs.is_empty() {
                        return Err(ConvertError::NoNumericField {
                            path: path.to_owned(),
                            topic: self.topic.clone(),
                            fields: list_or_none(skipped.into_iter()),
                        });
                    }
                    let (names, values): (Vec<String>, Vec<f32>) =
                        pairs.into_iter().map(|(n, v)| (n, v as f32)).unzip();
                    self.index = names
                        .iter()
                        .enumerate()
                        .map(|(i, n)| (n.clone(), i))
                        .collect();
                    self.names = Some(names);
                    values
                } else {
                    self.place_json(pairs)
                        .map_err(|detail| self.shape_error(path, log_time_ns, detail))?
                }
            }
        };
        let want = self.names.as_ref().map_or(0, Vec::len);
        if values.len() != want {
            return Err(self.shape_error(
                path,
                log_time_ns,
                format!(
                    "{} numeric values (the first message had {want})",
                    values.len()
                ),
            ));
        }
        Ok((values, first))
    }

    /// A later JSON message's values in the order of the first message's names.
    fn place_json(&self, pairs: Vec<(String, f64)>) -> Result<Vec<f32>, String> {
        let names = self
            .names
            .as_ref()
            .expect("invariant: set by the first message");
        if pairs.len() == names.len() && pairs.iter().zip(names).all(|((p, _), n)| p == n) {
            return Ok(pairs.into_iter().map(|(_, v)| v as f32).collect());
        }
        if pairs.len() != names.len() {
            let which = match pairs.iter().find(|(p, _)| !self.index.contains_key(p)) {
                Some((p, _)) => format!("; {p} is new"),
                None => names
                    .iter()
                    .find(|n| !pairs.iter().any(|(p, _)| p == *n))
                    .map_or_else(String::new, |n| format!("; {n} is missing")),
            };
            return Err(format!(
                "{} numeric values (the first message had {}{which})",
                pairs.len(),
                names.len()
            ));
        }
        let mut values = vec![None; names.len()];
        for (p, v) in pairs {
            match self.index.get(&p) {
                Some(&i) if values[i].is_none() => values[i] = Some(v as f32),
                Some(_) => return Err(format!("the numeric field {p} twice")),
                None => return Err(format!("the numeric field {p}, not in the first message")),
            }
        }
        values
            .iter()
            .zip(names)
            .map(|(v, n)| v.ok_or_else(|| format!("no numeric value for {n}")))
            .collect()
    }

    fn shape_error(&self, path: &Path, log_time_ns: u64, detail: String) -> ConvertError {
        ConvertError::NumericShape {
            path: path.to_owned(),
            topic: self.topic.clone(),
            log_time_ns,
            detail,
        }
    }
}

fn list_or_none(items: impl Iterator<Item = String>) -> String {
    let v: Vec<String> = items.collect();
    if v.is_empty() {
        "(none)".to_owned()
    } else {
        v.join(", ")
    }
}

fn describe_field(f: &FieldDescriptor) -> String {
    let kind = match f.kind() {
        Kind::String => "string".to_owned(),
        Kind::Bytes => "bytes".to_owned(),
        Kind::Bool => "bool".to_owned(),
        Kind::Message(m) => m.full_name().to_owned(),
        Kind::Enum(e) => e.full_name().to_owned(),
        _ => "number".to_owned(),
    };
    if f.is_map() {
        format!("{} (map)", f.name())
    } else if f.is_list() {
        format!("{} (repeated {kind})", f.name())
    } else {
        format!("{} ({kind})", f.name())
    }
}

/// The numeric fields of `descriptor` in declaration order, messages without one left out.
fn plan(descriptor: &MessageDescriptor, depth: usize) -> Vec<Node> {
    if depth > MAX_DEPTH {
        return Vec::new();
    }
    let mut out = Vec::new();
    for proto in &descriptor.descriptor_proto().field {
        let Some(field) = descriptor.get_field_by_name(proto.name()) else {
            continue;
        };
        if field.is_map() {
            continue;
        }
        let repeated = field.is_list();
        match field.kind() {
            Kind::Message(m) => {
                let children = plan(&m, depth + 1);
                if !children.is_empty() {
                    out.push(Node::Message {
                        field,
                        repeated,
                        children,
                    });
                }
            }
            Kind::String | Kind::Bytes => {}
            _ => out.push(Node::Scalar { field, repeated }),
        }
    }
    out
}

/// `prefix.name`, or `name` at the top level: the column name of a nested field.
pub(crate) fn child_name(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_owned()
    } else {
        format!("{prefix}.{name}")
    }
}

/// Appends the numeric values of `msg` (and their names, when asked) in plan order.
fn flatten_protobuf(
    msg: &DynamicMessage,
    plan: &[Node],
    prefix: &str,
    values: &mut Vec<f32>,
    mut names: Option<&mut Vec<String>>,
) {
    let naming = names.is_some();
    for node in plan {
        let (field, repeated) = match node {
            Node::Scalar { field, repeated }
            | Node::Message {
                field, repeated, ..
            } => (field, *repeated),
        };
        let name = if naming {
            child_name(prefix, field.name())
        } else {
            String::new()
        };
        let value = msg.get_field(field);
        let items: &[Value] = if repeated {
            match &*value {
                Value::List(items) => items,
                _ => &[],
            }
        } else {
            std::slice::from_ref(&*value)
        };
        for (i, item) in items.iter().enumerate() {
            let item_name = if !naming {
                String::new()
            } else if repeated {
                format!("{name}[{i}]")
            } else {
                name.clone()
            };
            match (node, item) {
                (Node::Message { children, .. }, Value::Message(m)) => {
                    flatten_protobuf(m, children, &item_name, values, names.as_deref_mut());
                }
                (Node::Scalar { .. }, v) => {
                    values.push(scalar(v));
                    if let Some(n) = names.as_deref_mut() {
                        n.push(item_name);
                    }
                }
                (Node::Message { .. }, _) => {}
            }
        }
    }
}

fn scalar(v: &Value) -> f32 {
    match v {
        Value::Bool(b) => f32::from(u8::from(*b)),
        Value::I32(x) | Value::EnumNumber(x) => *x as f32,
        Value::I64(x) => *x as f32,
        Value::U32(x) => *x as f32,
        Value::U64(x) => *x as f32,
        Value::F32(x) => *x,
        Value::F64(x) => *x as f32,
        // The plan holds only number, enum and bool fields.
        _ => f32::NAN,
    }
}

/// Numeric leaves of a JSON document as (path, value) in document order, and the paths of the skipped
/// (non-numeric) leaves.
type JsonLeaves = (Vec<(String, f64)>, Vec<String>);

fn flatten_json(data: &[u8]) -> Result<JsonLeaves, serde_json::Error> {
    let mut leaves = Vec::new();
    let mut skipped = Vec::new();
    let mut de = serde_json::Deserializer::from_slice(data);
    Leaf {
        path: String::new(),
        leaves: &mut leaves,
        skipped: &mut skipped,
    }
    .deserialize(&mut de)?;
    de.end()?;
    Ok((leaves, skipped))
}

/// A streaming visitor that flattens one JSON value at `path`.
struct Leaf<'a> {
    path: String,
    leaves: &'a mut Vec<(String, f64)>,
    skipped: &'a mut Vec<String>,
}

impl Leaf<'_> {
    /// The path of a leaf; a document that is a single value is called `value`.
    fn name(path: String) -> String {
        if path.is_empty() {
            "value".to_owned()
        } else {
            path
        }
    }

    fn number(self, v: f64) {
        self.leaves.push((Self::name(self.path), v));
    }

    fn skip(self, what: &str) {
        self.skipped
            .push(format!("{} ({what})", Self::name(self.path)));
    }
}

impl<'de> DeserializeSeed<'de> for Leaf<'_> {
    type Value = ();

    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Leaf<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<(), E> {
        self.number(if v { 1.0 } else { 0.0 });
        Ok(())
    }

    fn visit_i64<E>(self, v: i64) -> Result<(), E> {
        self.number(v as f64);
        Ok(())
    }

    fn visit_u64<E>(self, v: u64) -> Result<(), E> {
        self.number(v as f64);
        Ok(())
    }

    fn visit_f64<E>(self, v: f64) -> Result<(), E> {
        self.number(v);
        Ok(())
    }

    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        self.skip("string");
        Ok(())
    }

    fn visit_unit<E>(self) -> Result<(), E> {
        self.skip("null");
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let Leaf {
            path,
            leaves,
            skipped,
        } = self;
        let mut i = 0usize;
        while seq
            .next_element_seed(Leaf {
                path: format!("{path}[{i}]"),
                leaves: &mut *leaves,
                skipped: &mut *skipped,
            })?
            .is_some()
        {
            i += 1;
        }
        Ok(())
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let Leaf {
            path,
            leaves,
            skipped,
        } = self;
        while let Some(key) = map.next_key::<String>()? {
            map.next_value_seed(Leaf {
                path: child_name(&path, &key),
                leaves: &mut *leaves,
                skipped: &mut *skipped,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use prost::Message as _;

    use super::*;
    use crate::schema::messages::{self, snakefarm::GaitCommand};

    fn json_decoder() -> NumericDecoder {
        NumericDecoder::new(Path::new("f.mcap"), "/imu", "", "", "json", &[]).unwrap()
    }

    #[test]
    fn json_is_flattened_in_the_first_messages_key_order() {
        let mut d = json_decoder();
        let first =
            br#"{"z": 1, "acc": {"x": 0.5, "y": -2}, "ok": true, "id": "a", "cov": [1, 2, 3]}"#;
        let (v, fresh) = d.decode(Path::new("f.mcap"), 10, first).unwrap();
        assert!(fresh);
        assert_eq!(v, vec![1.0, 0.5, -2.0, 1.0, 1.0, 2.0, 3.0]);
        assert_eq!(
            d.names().unwrap(),
            ["z", "acc.x", "acc.y", "ok", "cov[0]", "cov[1]", "cov[2]"]
        );
        // Another key order: placed by name.
        let later =
            br#"{"cov": [4, 5, 6], "ok": false, "acc": {"y": 3, "x": 7}, "z": 9, "id": "b"}"#;
        let (v, fresh) = d.decode(Path::new("f.mcap"), 20, later).unwrap();
        assert!(!fresh);
        assert_eq!(v, vec![9.0, 7.0, 3.0, 0.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn a_json_message_of_another_shape_is_an_error_with_file_topic_and_time() {
        let mut d = json_decoder();
        d.decode(Path::new("f.mcap"), 10, br#"{"a": [1, 2]}"#)
            .unwrap();
        for (bad, says) in [
            (
                &br#"{"a": [1, 2, 3]}"#[..],
                "3 numeric values (the first message had 2; a[2] is new)",
            ),
            (
                &br#"{"a": [1]}"#[..],
                "1 numeric values (the first message had 2; a[1] is missing)",
            ),
            (
                &br#"{"b": 1, "a": [2]}"#[..],
                "the numeric field b, not in the first message",
            ),
        ] {
            let err = d
                .decode(Path::new("f.mcap"), 77, bad)
                .unwrap_err()
                .to_string();
            for part in ["f.mcap", "/imu", "77 ns", says] {
                assert!(err.contains(part), "{part:?} not in {err}");
            }
        }
        let err = d.decode(Path::new("f.mcap"), 5, b"{not json").unwrap_err();
        assert!(matches!(
            err,
            ConvertError::DecodeJson { log_time_ns: 5, .. }
        ));
    }

    #[test]
    fn json_without_a_number_lists_its_fields() {
        let mut d = json_decoder();
        let err = d
            .decode(Path::new("f.mcap"), 1, br#"{"name": "x", "tag": null}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("no numeric field"), "{err}");
        assert!(err.contains("name (string), tag (null)"), "{err}");
    }

    #[test]
    fn protobuf_fields_are_flattened_depth_first_in_declaration_order() {
        let schema = messages::gait_command_schema();
        let mut d = NumericDecoder::new(
            Path::new("f.mcap"),
            "/cmd",
            &schema.name,
            "protobuf",
            "protobuf",
            &schema.data,
        )
        .unwrap();
        let c = GaitCommand {
            timestamp: Some(prost_types::Timestamp {
                seconds: 3,
                nanos: 500_000_000,
            }),
            amplitude_rad: 0.25,
            angular_frequency_rad_per_s: 6.0,
            phase_lag_rad: 0.5,
            offset_rad: -0.125,
            target_x_m: 1.5,
            target_y_m: -2.5,
            waypoint_index: 4,
            heading_error_rad: 0.75,
        };
        let (v, fresh) = d
            .decode(Path::new("f.mcap"), 0, &c.encode_to_vec())
            .unwrap();
        assert!(fresh);
        let mut names = vec!["timestamp.seconds".to_owned(), "timestamp.nanos".to_owned()];
        names.extend(
            crate::layout::columns::ACTION_NAMES
                .iter()
                .map(|s| (*s).to_owned()),
        );
        assert_eq!(d.names().unwrap(), names.as_slice());
        assert_eq!(
            v,
            vec![3.0, 5e8, 0.25, 6.0, 0.5, -0.125, 1.5, -2.5, 4.0, 0.75]
        );
        // An absent nested message gives its defaults: the length stays.
        let (v, _) = d
            .decode(
                Path::new("f.mcap"),
                1,
                &GaitCommand::default().encode_to_vec(),
            )
            .unwrap();
        assert_eq!(v, vec![0.0; 10]);
    }

    #[test]
    fn repeated_protobuf_fields_give_their_elements_and_fix_the_length() {
        let schema = messages::foxglove_schema::<messages::JointStates>();
        let mut d = NumericDecoder::new(
            Path::new("f.mcap"),
            "/joints",
            &schema.name,
            "protobuf",
            "protobuf",
            &schema.data,
        )
        .unwrap();
        let joints = |n: usize| messages::JointStates {
            joints: (0..n)
                .map(|i| messages::JointState {
                    name: format!("j{i}"),
                    position: Some(i as f64),
                    ..Default::default()
                })
                .collect(),
            ..Default::default()
        };
        let (v, _) = d
            .decode(Path::new("f.mcap"), 0, &joints(2).encode_to_vec())
            .unwrap();
        let names = d.names().unwrap();
        assert!(
            names.contains(&"joints[1].position".to_owned()),
            "{names:?}"
        );
        let at = names
            .iter()
            .position(|n| n == "joints[1].position")
            .unwrap();
        assert!((v[at] - 1.0).abs() < 1e-6);
        let err = d
            .decode(Path::new("f.mcap"), 42, &joints(3).encode_to_vec())
            .unwrap_err()
            .to_string();
        assert!(err.contains("42 ns") && err.contains("/joints"), "{err}");
    }

    #[test]
    fn protobuf_types_without_a_number_and_other_encodings_are_refused() {
        // foxglove.Log has numeric `level` (enum): take a type with only strings instead, built by hand.
        let fds = prost_types::FileDescriptorSet {
            file: vec![prost_types::FileDescriptorProto {
                name: Some("t.proto".into()),
                package: Some("t".into()),
                syntax: Some("proto3".into()),
                message_type: vec![prost_types::DescriptorProto {
                    name: Some("Names".into()),
                    field: vec![prost_types::FieldDescriptorProto {
                        name: Some("label".into()),
                        number: Some(1),
                        r#type: Some(prost_types::field_descriptor_proto::Type::String as i32),
                        label: Some(prost_types::field_descriptor_proto::Label::Optional as i32),
                        ..Default::default()
                    }],
                    ..Default::default()
                }],
                ..Default::default()
            }],
        };
        let err = NumericDecoder::new(
            Path::new("f.mcap"),
            "/names",
            "t.Names",
            "protobuf",
            "protobuf",
            &fds.encode_to_vec(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("no numeric field") && err.contains("label (string)"),
            "{err}"
        );
        let err = NumericDecoder::new(Path::new("f.mcap"), "/r", "x/Y", "ros1msg", "ros1", &[])
            .unwrap_err();
        assert!(matches!(err, ConvertError::UnsupportedSchema { .. }));
    }
}
