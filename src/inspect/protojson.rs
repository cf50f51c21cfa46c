//! Inspect, protobuf JSON: protobuf bytes + a message descriptor → the exact JSON text that prost-reflect's
//! serde serialization prints with its default options (lowerCamelCase names, fields in number order,
//! default values of fields without presence left out, 64-bit integers as strings, bytes as base64,
//! `Timestamp` as RFC 3339), written straight into a buffer without building a `DynamicMessage`.
//!
//! It covers what robot logs hold: scalars, strings, bytes, enums, nested and repeated (packed or not)
//! messages, `google.protobuf.Timestamp`. For anything else — maps, extensions, the other well-known types, a
//! singular field or two members of one oneof present twice, malformed bytes — [`Plan::write_json`] returns
//! `false` and writes nothing; `cat` then renders that message through prost-reflect, so its output does
//! not depend on which path ran (the tests compare both on every message).

use std::collections::HashMap;
use std::io::Write as _;

use prost_reflect::{EnumDescriptor, Kind as ReflectKind, MessageDescriptor};

/// Deepest nesting handled here (prost-reflect's own limit is 100; deeper messages take its path).
const MAX_DEPTH: u32 = 64;
const TIMESTAMP: &str = "google.protobuf.Timestamp";
const NULL_VALUE: &str = "google.protobuf.NullValue";
/// `prost_types::Timestamp` range accepted by prost-reflect's serializer.
const MIN_TIMESTAMP_SECONDS: i64 = -62_135_596_800;
const MAX_TIMESTAMP_SECONDS: i64 = 253_402_300_799;

#[derive(Debug, Clone)]
enum Kind {
    Double,
    Float,
    Int32,
    Int64,
    Uint32,
    Uint64,
    Sint32,
    Sint64,
    Fixed32,
    Fixed64,
    Sfixed32,
    Sfixed64,
    Bool,
    String,
    Bytes,
    Enum {
        descriptor: EnumDescriptor,
        default: i32,
        null: bool,
    },
    Message(usize),
    /// Maps and groups: the whole message takes prost-reflect's path.
    Unsupported,
}

impl Kind {
    /// Wire type of one element.
    fn wire(&self) -> u8 {
        match self {
            Kind::Double | Kind::Fixed64 | Kind::Sfixed64 => 1,
            Kind::Float | Kind::Fixed32 | Kind::Sfixed32 => 5,
            Kind::String | Kind::Bytes | Kind::Message(_) | Kind::Unsupported => 2,
            _ => 0,
        }
    }
}

#[derive(Debug, Clone)]
struct FieldPlan {
    number: u32,
    /// `"jsonName":`, escaped.
    key: Box<[u8]>,
    kind: Kind,
    list: bool,
    presence: bool,
    oneof: Option<usize>,
}

#[derive(Debug, Clone)]
enum Special {
    Normal,
    Timestamp,
    Unsupported,
}

#[derive(Debug, Clone)]
struct MessagePlan {
    special: Special,
    /// Sorted by number.
    fields: Vec<FieldPlan>,
    has_extensions: bool,
}

impl MessagePlan {
    fn field(&self, number: u32) -> Option<usize> {
        self.fields.binary_search_by_key(&number, |f| f.number).ok()
    }
}

/// How to print one message type (and every type it contains) as JSON.
#[derive(Debug, Clone)]
pub struct Plan {
    messages: Vec<MessagePlan>,
}

/// Buffers reused across messages: field occurrences, and the date and time of the last timestamp.
#[derive(Default)]
pub(crate) struct Scratch {
    occurrences: Vec<Occurrence>,
    /// Seconds of the last timestamp written, and its `YYYY-MM-DDTHH:MM:SS` text.
    last_second: Option<(i64, Vec<u8>)>,
}

/// One field occurrence on the wire: plan field index, wire type, value span.
#[derive(Clone, Copy)]
struct Occurrence {
    field: usize,
    wire: u8,
    start: usize,
    end: usize,
}

impl Plan {
    /// The plan of `descriptor`'s message type.
    #[must_use]
    pub fn new(descriptor: &MessageDescriptor) -> Self {
        let mut plan = Plan {
            messages: Vec::new(),
        };
        let mut index = HashMap::new();
        plan.add(descriptor, &mut index);
        plan
    }

    fn add(&mut self, d: &MessageDescriptor, index: &mut HashMap<String, usize>) -> usize {
        if let Some(&i) = index.get(d.full_name()) {
            return i;
        }
        let i = self.messages.len();
        index.insert(d.full_name().to_owned(), i);
        let special = if d.full_name() == TIMESTAMP {
            Special::Timestamp
        } else if d.full_name().starts_with("google.protobuf.") || d.is_map_entry() {
            Special::Unsupported
        } else {
            Special::Normal
        };
        self.messages.push(MessagePlan {
            special,
            fields: Vec::new(),
            has_extensions: d.extensions().next().is_some(),
        });
        let oneofs: Vec<String> = d.oneofs().map(|o| o.name().to_owned()).collect();
        let mut fields = Vec::new();
        for f in d.fields() {
            let kind = if f.is_map() || f.is_group() {
                Kind::Unsupported
            } else {
                match f.kind() {
                    ReflectKind::Double => Kind::Double,
                    ReflectKind::Float => Kind::Float,
                    ReflectKind::Int32 => Kind::Int32,
                    ReflectKind::Int64 => Kind::Int64,
                    ReflectKind::Uint32 => Kind::Uint32,
                    ReflectKind::Uint64 => Kind::Uint64,
                    ReflectKind::Sint32 => Kind::Sint32,
                    ReflectKind::Sint64 => Kind::Sint64,
                    ReflectKind::Fixed32 => Kind::Fixed32,
                    ReflectKind::Fixed64 => Kind::Fixed64,
                    ReflectKind::Sfixed32 => Kind::Sfixed32,
                    ReflectKind::Sfixed64 => Kind::Sfixed64,
                    ReflectKind::Bool => Kind::Bool,
                    ReflectKind::String => Kind::String,
                    ReflectKind::Bytes => Kind::Bytes,
                    ReflectKind::Enum(e) => Kind::Enum {
                        default: e.default_value().number(),
                        null: e.full_name() == NULL_VALUE,
                        descriptor: e,
                    },
                    ReflectKind::Message(m) => Kind::Message(self.add(&m, index)),
                }
            };
            let mut key = serde_json::to_vec(f.json_name()).expect("invariant: a str serializes");
            key.push(b':');
            fields.push(FieldPlan {
                number: f.number(),
                key: key.into_boxed_slice(),
                kind,
                list: f.is_list(),
                presence: f.supports_presence(),
                oneof: f
                    .containing_oneof()
                    .and_then(|o| oneofs.iter().position(|n| n == o.name())),
            });
        }
        fields.sort_by_key(|f| f.number);
        self.messages[i].fields = fields;
        i
    }

    /// Appends the JSON of the message `data` to `out`; `false` (and nothing appended) when this message
    /// needs prost-reflect's path.
    pub fn write_json(&self, data: &[u8], out: &mut Vec<u8>) -> bool {
        self.write_json_with(data, out, &mut Scratch::default())
    }

    /// [`Plan::write_json`] with buffers kept from one message to the next.
    pub(crate) fn write_json_with(
        &self,
        data: &[u8],
        out: &mut Vec<u8>,
        scratch: &mut Scratch,
    ) -> bool {
        let start = out.len();
        scratch.occurrences.clear();
        let ok = self.message(0, data, out, scratch, 0).is_some();
        if !ok {
            out.truncate(start);
        }
        ok
    }

    fn message(
        &self,
        index: usize,
        data: &[u8],
        out: &mut Vec<u8>,
        scratch: &mut Scratch,
        depth: u32,
    ) -> Option<()> {
        if depth > MAX_DEPTH {
            return None;
        }
        let plan = &self.messages[index];
        match plan.special {
            Special::Normal => {}
            Special::Timestamp => return timestamp(data, out, &mut scratch.last_second),
            Special::Unsupported => return None,
        }
        let base = scratch.occurrences.len();
        let mut pos = 0;
        while pos < data.len() {
            let key = varint(data, &mut pos)?;
            if key > u64::from(u32::MAX) {
                return None;
            }
            let wire = (key & 7) as u8;
            let number = u32::try_from(key >> 3).ok()?;
            if number == 0 {
                return None;
            }
            let (start, end) = match wire {
                0 => {
                    let el_start = pos;
                    varint(data, &mut pos)?;
                    (el_start, pos)
                }
                1 | 5 => {
                    let n = if wire == 1 { 8 } else { 4 };
                    let el_start = pos;
                    pos = pos.checked_add(n).filter(|&el_end| el_end <= data.len())?;
                    (el_start, pos)
                }
                2 => {
                    let len = usize::try_from(varint(data, &mut pos)?).ok()?;
                    let el_start = pos;
                    pos = pos
                        .checked_add(len)
                        .filter(|&el_end| el_end <= data.len())?;
                    (el_start, pos)
                }
                _ => return None,
            };
            match plan.field(number) {
                Some(field) => scratch.occurrences.push(Occurrence {
                    field,
                    wire,
                    start,
                    end,
                }),
                None if plan.has_extensions => return None,
                None => {}
            }
        }
        let end = scratch.occurrences.len();
        if !scratch.occurrences[base..end].is_sorted_by_key(|occ| occ.field) {
            scratch.occurrences[base..end].sort_by_key(|occ| occ.field);
        }
        out.push(b'{');
        let mut first = true;
        let mut oneofs_seen: u64 = 0;
        let mut at = base;
        while at < end {
            let field_index = scratch.occurrences[at].field;
            let mut next = at + 1;
            while next < end && scratch.occurrences[next].field == field_index {
                next += 1;
            }
            let field_plan = &plan.fields[field_index];
            if matches!(field_plan.kind, Kind::Unsupported) {
                return None;
            }
            let mark = out.len();
            if !first {
                out.push(b',');
            }
            out.extend_from_slice(&field_plan.key);
            if field_plan.list {
                out.push(b'[');
                let mut count = 0usize;
                for slot in at..next {
                    let occ = scratch.occurrences[slot];
                    let span = &data[occ.start..occ.end];
                    let element_wire = field_plan.kind.wire();
                    if occ.wire == 2 && element_wire != 2 {
                        // Packed.
                        let mut cursor = 0;
                        while cursor < span.len() {
                            let (el_start, el_end) = match element_wire {
                                0 => {
                                    let el_start = cursor;
                                    varint(span, &mut cursor)?;
                                    (el_start, cursor)
                                }
                                w => {
                                    let n = if w == 1 { 8 } else { 4 };
                                    let el_start = cursor;
                                    cursor = cursor
                                        .checked_add(n)
                                        .filter(|&el_end| el_end <= span.len())?;
                                    (el_start, cursor)
                                }
                            };
                            if count > 0 {
                                out.push(b',');
                            }
                            count += 1;
                            self.value(
                                &field_plan.kind,
                                &span[el_start..el_end],
                                out,
                                scratch,
                                depth,
                            )?;
                        }
                    } else {
                        if occ.wire != element_wire {
                            return None;
                        }
                        if count > 0 {
                            out.push(b',');
                        }
                        count += 1;
                        self.value(&field_plan.kind, span, out, scratch, depth)?;
                    }
                }
                if count == 0 {
                    out.truncate(mark);
                } else {
                    out.push(b']');
                    first = false;
                }
            } else {
                if next - at > 1 {
                    return None;
                }
                let occ = scratch.occurrences[at];
                if occ.wire != field_plan.kind.wire() {
                    return None;
                }
                if let Some(oneof) = field_plan.oneof {
                    let bit = 1u64 << (oneof % 64);
                    if oneof >= 64 || oneofs_seen & bit != 0 {
                        return None;
                    }
                    oneofs_seen |= bit;
                }
                let is_default = self.value(
                    &field_plan.kind,
                    &data[occ.start..occ.end],
                    out,
                    scratch,
                    depth,
                )?;
                if is_default && !field_plan.presence {
                    out.truncate(mark);
                } else {
                    first = false;
                }
            }
            at = next;
        }
        out.push(b'}');
        scratch.occurrences.truncate(base);
        Some(())
    }

    /// Appends one value; returns whether it is the kind's default.
    fn value(
        &self,
        kind: &Kind,
        span: &[u8],
        out: &mut Vec<u8>,
        scratch: &mut Scratch,
        depth: u32,
    ) -> Option<bool> {
        let v = || {
            let mut p = 0;
            varint(span, &mut p)
        };
        let fixed32 = || u32::from_le_bytes(span.try_into().expect("invariant: 4-byte span"));
        let fixed64 = || u64::from_le_bytes(span.try_into().expect("invariant: 8-byte span"));
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_possible_wrap,
            reason = "protobuf's varint conversions truncate exactly like this (as prost does)"
        )]
        let default = match kind {
            Kind::Int32 => number(out, &(v()? as i32)),
            Kind::Uint32 => number(out, &(v()? as u32)),
            Kind::Sint32 => {
                let n = v()? as u32;
                number(out, &(((n >> 1) as i32) ^ -((n & 1) as i32)))
            }
            Kind::Int64 => quoted(out, &(v()? as i64)),
            Kind::Uint64 => quoted(out, &v()?),
            Kind::Sint64 => {
                let n = v()?;
                quoted(out, &(((n >> 1) as i64) ^ -((n & 1) as i64)))
            }
            Kind::Fixed32 => number(out, &fixed32()),
            Kind::Sfixed32 => number(out, &(fixed32() as i32)),
            Kind::Fixed64 => quoted(out, &fixed64()),
            Kind::Sfixed64 => quoted(out, &(fixed64() as i64)),
            Kind::Bool => {
                let b = v()? != 0;
                out.extend_from_slice(if b { b"true" } else { b"false" });
                !b
            }
            Kind::Float => float(out, f32::from_bits(fixed32())),
            Kind::Double => float(out, f64::from_bits(fixed64())),
            Kind::String => {
                let s = std::str::from_utf8(span).ok()?;
                serde_json::to_writer(&mut *out, s).expect("invariant: a str serializes");
                s.is_empty()
            }
            Kind::Bytes => {
                // Reserved here with the usual growth, so that the encoder's exact reservation is a no-op.
                out.reserve(span.len().div_ceil(3) * 4 + 2);
                out.push(b'"');
                base64_simd::STANDARD.encode_append(span, out);
                out.push(b'"');
                span.is_empty()
            }
            Kind::Enum {
                descriptor,
                default,
                null,
            } => {
                let n = v()? as i32;
                if *null {
                    out.extend_from_slice(b"null");
                } else {
                    // An unknown value of a closed enum may be kept as an unknown field: prost-reflect's path.
                    let value = descriptor.get_value(n)?;
                    serde_json::to_writer(&mut *out, value.name())
                        .expect("invariant: a str serializes");
                }
                n == *default
            }
            Kind::Message(index) => {
                self.message(*index, span, out, scratch, depth + 1)?;
                false
            }
            Kind::Unsupported => return None,
        };
        Some(default)
    }
}

/// Writes an integer; returns whether it is 0.
fn number<T: serde::Serialize + Default + PartialEq>(out: &mut Vec<u8>, n: &T) -> bool {
    serde_json::to_writer(&mut *out, n).expect("invariant: a number serializes");
    *n == T::default()
}

/// Writes a 64-bit integer as a JSON string; returns whether it is 0.
fn quoted<T: std::fmt::Display + Default + PartialEq>(out: &mut Vec<u8>, n: &T) -> bool {
    write!(out, "\"{n}\"").expect("invariant: writing to a Vec cannot fail");
    *n == T::default()
}

/// Writes a float (non-finite values as the strings prost-reflect uses); returns whether it is 0.
fn float<T: Into<f64> + Copy + serde::Serialize>(out: &mut Vec<u8>, x: T) -> bool {
    let wide: f64 = x.into();
    if wide.is_finite() {
        serde_json::to_writer(&mut *out, &x).expect("invariant: a finite float serializes");
    } else if wide.is_nan() {
        out.extend_from_slice(b"\"NaN\"");
    } else if wide > 0.0 {
        out.extend_from_slice(b"\"Infinity\"");
    } else {
        out.extend_from_slice(b"\"-Infinity\"");
    }
    wide == 0.0
}

/// `google.protobuf.Timestamp` as prost-reflect prints it (RFC 3339, as `prost_types::Timestamp` displays
/// it). The date and time of the last second written is kept in `last_second`: consecutive messages mostly
/// share it, and only the fraction is formatted anew.
fn timestamp(
    data: &[u8],
    out: &mut Vec<u8>,
    last_second: &mut Option<(i64, Vec<u8>)>,
) -> Option<()> {
    let (mut seconds, mut nanos) = (0i64, 0i32);
    let mut pos = 0;
    while pos < data.len() {
        let key = varint(data, &mut pos)?;
        if key > u64::from(u32::MAX) {
            return None;
        }
        let wire = (key & 7) as u8;
        let number = u32::try_from(key >> 3).ok()?;
        if number == 0 {
            return None;
        }
        match (number, wire) {
            #[expect(
                clippy::cast_possible_wrap,
                reason = "int64 from a varint, as prost does"
            )]
            (1, 0) => seconds = varint(data, &mut pos)? as i64,
            #[expect(
                clippy::cast_possible_truncation,
                reason = "int32 from a varint, as prost does"
            )]
            (2, 0) => nanos = varint(data, &mut pos)? as i32,
            (1 | 2, _) => return None,
            (_, 0) => {
                varint(data, &mut pos)?;
            }
            (_, 1) => pos = pos.checked_add(8).filter(|&e| e <= data.len())?,
            (_, 5) => pos = pos.checked_add(4).filter(|&e| e <= data.len())?,
            (_, 2) => {
                let len = usize::try_from(varint(data, &mut pos)?).ok()?;
                pos = pos.checked_add(len).filter(|&e| e <= data.len())?;
            }
            _ => return None,
        }
    }
    if !(MIN_TIMESTAMP_SECONDS..=MAX_TIMESTAMP_SECONDS).contains(&seconds) {
        return None;
    }
    if !(0..1_000_000_000).contains(&nanos) {
        // Normalisation moves whole seconds: let prost_types do all of it.
        let ts = prost_types::Timestamp { seconds, nanos };
        write!(out, "\"{ts}\"").expect("invariant: writing to a Vec cannot fail");
        return Some(());
    }
    if last_second.as_ref().is_none_or(|(s, _)| *s != seconds) {
        let whole = prost_types::Timestamp { seconds, nanos: 0 }.to_string();
        let text = whole
            .strip_suffix('Z')
            .expect("invariant: RFC 3339 in UTC ends with Z");
        *last_second = Some((seconds, text.as_bytes().to_vec()));
    }
    let (_, text) = last_second.as_ref().expect("invariant: set above");
    out.push(b'"');
    out.extend_from_slice(text);
    #[expect(clippy::cast_sign_loss, reason = "0 <= nanos < 1e9 here")]
    let n = nanos as u32;
    let (digits, value) = if n == 0 {
        (0, 0)
    } else if n.is_multiple_of(1_000_000) {
        (3, n / 1_000_000)
    } else if n.is_multiple_of(1_000) {
        (6, n / 1_000)
    } else {
        (9, n)
    };
    if digits > 0 {
        out.push(b'.');
        let mut buf = [b'0'; 9];
        let mut v = value;
        for slot in buf[..digits].iter_mut().rev() {
            *slot = b'0' + (v % 10) as u8;
            v /= 10;
        }
        out.extend_from_slice(&buf[..digits]);
    }
    out.extend_from_slice(b"Z\"");
    Some(())
}

/// Appends the decimal digits of `v` (what `Display` prints).
pub(crate) fn push_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
}

/// A varint as prost reads it (at most 10 bytes, the 10th at most 1).
fn varint(data: &[u8], pos: &mut usize) -> Option<u64> {
    let mut value = 0u64;
    for i in 0..10 {
        let byte = *data.get(*pos)?;
        *pos += 1;
        if i == 9 && byte > 1 {
            return None;
        }
        value |= u64::from(byte & 0x7f) << (7 * i);
        if byte < 0x80 {
            return Some(value);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::messages::{
        self, CompressedImage, JointState, JointStates, Pose, PoseInFrame, PosesInFrame, RawImage,
        Vector3, foxglove_schema, timestamp_from_ns,
    };
    use foxglove::messages::{KeyValuePair, LocationFix, Log, Timestamp};
    use prost::Message as _;
    use prost_reflect::DynamicMessage;
    use rand::{Rng as _, SeedableRng as _};

    fn descriptor(record: &messages::SchemaRecord) -> MessageDescriptor {
        crate::inspect::decode::descriptor_of(&mcap::Schema {
            id: 1,
            name: record.name.clone(),
            encoding: record.encoding.clone(),
            data: record.data.clone().into(),
        })
        .unwrap()
    }

    /// prost-reflect's rendering, `None` when it cannot decode or serialize the bytes.
    fn reference(d: &MessageDescriptor, data: &[u8]) -> Option<Vec<u8>> {
        let m = DynamicMessage::decode(d.clone(), data).ok()?;
        serde_json::to_vec(&m).ok()
    }

    /// The direct rendering equals the reference whenever it runs, and runs on `must_run` inputs.
    fn check(d: &MessageDescriptor, plan: &Plan, data: &[u8], must_run: bool) -> bool {
        let mut out = b"prefix".to_vec();
        let ran = plan.write_json(data, &mut out);
        if ran {
            let expected =
                reference(d, data).expect("the fast path ran on bytes prost-reflect rejects");
            assert_eq!(
                String::from_utf8_lossy(&out[6..]),
                String::from_utf8_lossy(&expected),
                "on {data:02x?}"
            );
        } else {
            assert_eq!(
                out, b"prefix",
                "nothing is written when the fast path declines"
            );
        }
        assert!(
            ran || !must_run,
            "the fast path declined a common message: {data:02x?}"
        );
        ran
    }

    fn samples() -> Vec<(messages::SchemaRecord, Vec<Vec<u8>>)> {
        let ts = |ns| Some(timestamp_from_ns(ns));
        let pose = |x: f64| Pose {
            position: Some(Vector3 { x, y: -x, z: 0.0 }),
            orientation: Some(messages::quaternion_from_yaw(x)),
        };
        vec![
            (
                foxglove_schema::<RawImage>(),
                vec![
                    RawImage {
                        timestamp: ts(1_500_000_001),
                        frame_id: "cam \"0\"\n".into(),
                        width: 2,
                        height: 1,
                        encoding: "rgb8".into(),
                        step: 6,
                        data: vec![0, 1, 2, 250, 251, 252].into(),
                    }
                    .encode_to_vec(),
                    RawImage::default().encode_to_vec(),
                ],
            ),
            (
                foxglove_schema::<CompressedImage>(),
                vec![
                    CompressedImage {
                        timestamp: ts(0),
                        frame_id: "camera".into(),
                        data: (0..=255u8).collect::<Vec<_>>().into(),
                        format: "png".into(),
                    }
                    .encode_to_vec(),
                ],
            ),
            (
                foxglove_schema::<PoseInFrame>(),
                vec![
                    PoseInFrame {
                        timestamp: ts(3_333_333),
                        frame_id: "world".into(),
                        pose: Some(pose(0.25)),
                    }
                    .encode_to_vec(),
                    PoseInFrame {
                        timestamp: ts(7),
                        frame_id: "world".into(),
                        ..PoseInFrame::default()
                    }
                    .encode_to_vec(),
                ],
            ),
            (
                foxglove_schema::<PosesInFrame>(),
                vec![
                    PosesInFrame {
                        timestamp: ts(1),
                        frame_id: "world".into(),
                        poses: (0..5).map(|i| pose(f64::from(i) * 1e-300)).collect(),
                    }
                    .encode_to_vec(),
                ],
            ),
            (
                foxglove_schema::<JointStates>(),
                vec![
                    JointStates {
                        timestamp: ts(2),
                        joints: (0..3)
                            .map(|i| JointState {
                                name: format!("joint_{i}"),
                                position: Some(f64::from(i) - 1.0),
                                velocity: (i == 1).then_some(f64::NAN),
                                effort: (i == 2).then_some(f64::NEG_INFINITY),
                                ..JointState::default()
                            })
                            .collect(),
                    }
                    .encode_to_vec(),
                ],
            ),
            (
                foxglove_schema::<LocationFix>(),
                vec![
                    LocationFix {
                        timestamp: Some(Timestamp::new(5, 999_999_999)),
                        frame_id: "gps".into(),
                        latitude: 52.5,
                        longitude: -0.0,
                        altitude: 1e21,
                        position_covariance: vec![1.0, 0.0, -2.5, 1e-7, 3.0, 0.0, 0.0, 0.0, 9.0],
                        position_covariance_type: 2,
                        heading: Some(0.0),
                        metadata: vec![KeyValuePair {
                            key: "k\u{1}".into(),
                            value: "ü".into(),
                        }],
                        ..LocationFix::default()
                    }
                    .encode_to_vec(),
                ],
            ),
            (
                foxglove_schema::<Log>(),
                vec![
                    Log {
                        timestamp: ts(9),
                        level: 4,
                        message: "disk full".into(),
                        name: "n".into(),
                        file: "f.rs".into(),
                        line: 4_000_000_000,
                    }
                    .encode_to_vec(),
                ],
            ),
            (
                messages::gait_command_schema(),
                vec![
                    messages::snakefarm::GaitCommand {
                        timestamp: Some(prost_types::Timestamp {
                            seconds: 12,
                            nanos: 5,
                        }),
                        amplitude_rad: 0.5,
                        angular_frequency_rad_per_s: 6.25,
                        phase_lag_rad: -0.7,
                        offset_rad: 0.0,
                        target_x_m: 1.0,
                        target_y_m: f64::MIN_POSITIVE,
                        waypoint_index: 3,
                        heading_error_rad: -1e-12,
                    }
                    .encode_to_vec(),
                ],
            ),
        ]
    }

    #[test]
    fn common_messages_render_exactly_like_prost_reflect() {
        for (schema, encoded) in samples() {
            let d = descriptor(&schema);
            let plan = Plan::new(&d);
            for data in &encoded {
                check(&d, &plan, data, true);
            }
        }
    }

    #[test]
    fn mutated_messages_render_like_prost_reflect_or_take_its_path() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut ran, mut declined) = (0u32, 0u32);
        for (schema, encoded) in samples() {
            let d = descriptor(&schema);
            let plan = Plan::new(&d);
            for data in &encoded {
                for _ in 0..400 {
                    let mut m = data.clone();
                    match rng.random_range(0..4) {
                        0 if !m.is_empty() => {
                            let i = rng.random_range(0..m.len());
                            m[i] = rng.random();
                        }
                        1 if !m.is_empty() => m.truncate(rng.random_range(0..m.len())),
                        2 => {
                            // A field appended again: a repeated occurrence, or an unknown field.
                            let extra: Vec<u8> =
                                (0..rng.random_range(1..6)).map(|_| rng.random()).collect();
                            m.extend_from_slice(&extra);
                        }
                        _ => {
                            let i = rng.random_range(0..=m.len());
                            m.insert(i, rng.random());
                        }
                    }
                    if check(&d, &plan, &m, false) {
                        ran += 1;
                    } else {
                        declined += 1;
                    }
                }
            }
        }
        // Both paths are exercised by the mutations.
        assert!(
            ran > 100 && declined > 100,
            "ran {ran}, declined {declined}"
        );
    }

    #[test]
    fn timestamps_print_like_prost_types() {
        let mut last = None;
        for (seconds, nanos) in [
            (0, 0),
            (0, 1),
            (0, 1_000),
            (0, 5_000_000),
            (1, 999_999_999),
            (1, 20),
            (-1, 5),
            (-62_135_596_800, 0),
            (253_402_300_799, 999_000_000),
            (1_700_000_000, -3),
            (1_700_000_000, 1_500_000_000),
        ] {
            let ts = prost_types::Timestamp { seconds, nanos };
            let mut out = Vec::new();
            timestamp(&ts.encode_to_vec(), &mut out, &mut last).unwrap();
            assert_eq!(String::from_utf8(out).unwrap(), format!("\"{ts}\""));
        }
        let mut out = Vec::new();
        for v in [0, 7, 10, 99, 1_234_567_890, u64::MAX] {
            out.clear();
            push_u64(&mut out, v);
            assert_eq!(out, v.to_string().as_bytes());
        }
    }

    #[test]
    fn duplicates_maps_and_out_of_range_timestamps_take_prost_reflects_path() {
        let d = descriptor(&foxglove_schema::<PoseInFrame>());
        let plan = Plan::new(&d);
        let one = PoseInFrame {
            frame_id: "a".into(),
            ..PoseInFrame::default()
        }
        .encode_to_vec();
        let twice = [one.clone(), one].concat();
        assert!(!check(&d, &plan, &twice, false), "a singular field twice");
        let far = PoseInFrame {
            timestamp: Some(Timestamp::new(u32::MAX, 0)),
            ..PoseInFrame::default()
        }
        .encode_to_vec();
        let mut out = Vec::new();
        assert!(plan.write_json(&far, &mut out), "year 2106 is in range");
        let inner = prost_types::Timestamp {
            seconds: 253_402_300_800,
            nanos: 0,
        }
        .encode_to_vec();
        let mut bad = vec![0x0a, u8::try_from(inner.len()).unwrap()];
        bad.extend_from_slice(&inner);
        assert!(
            reference(&d, &bad).is_none(),
            "prost-reflect cannot print year 10000"
        );
        assert!(!check(&d, &plan, &bad, false), "nor does the fast path");
    }
}
