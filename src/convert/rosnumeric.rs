//! Convert, stage 2 for ROS numeric topics (`--numeric-topic` on a `ros2msg` / `ros2idl` / `ros1msg`
//! channel): each message (decoded by [`crate::ros`]) → a flat `f32` vector of every numeric field, with the
//! field paths as element names, like [`super::numeric`] does for protobuf.
//!
//! Fields are flattened depth-first in schema order. Numbers and bools become `f32`; an array of numbers
//! gives its elements (`covariance[0]`, …), an array of messages each element's fields
//! (`transforms[0].transform.translation.x`); strings and byte arrays (`uint8[]`, `byte[]`: image data) are
//! skipped, and so is a `std_msgs/Header` (its stamp is the row's time, not data). The first message fixes the
//! names and so the length; a later message of another shape (a sequence of another length) is an error
//! naming the file, topic and log time.

use std::path::Path;

use super::error::ConvertError;
use super::numeric::child_name;
use crate::ros::{Array, Codec, Schema, Type, Value};

/// Nested messages deeper than this are not followed (the schema refuses recursion already).
const MAX_DEPTH: usize = 16;

/// The numeric fields of a message type, in schema order.
#[derive(Debug, Clone)]
enum Leaf {
    Scalar {
        index: usize,
        name: String,
        array: bool,
    },
    Message {
        index: usize,
        name: String,
        array: bool,
        children: Vec<Leaf>,
    },
}

/// Decodes the messages of one ROS numeric channel into flat `f32` vectors of a fixed length.
#[derive(Debug, Clone)]
pub(crate) struct RosNumeric {
    codec: Codec,
    topic: String,
    plan: Vec<Leaf>,
    stamp: Option<Vec<usize>>,
    names: Option<Vec<String>>,
}

fn plan(schema: &Schema, m: usize, depth: usize) -> Vec<Leaf> {
    if depth > MAX_DEPTH {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (index, f) in schema.message(m).fields.iter().enumerate() {
        let array = f.array != Array::Single;
        match f.ty {
            Type::Prim(p) if array && p.is_byte() => {}
            Type::Prim(_) => out.push(Leaf::Scalar {
                index,
                name: f.name.clone(),
                array,
            }),
            Type::String | Type::WString => {}
            Type::Message(k) => {
                if schema.message(k).name == "std_msgs/Header" {
                    continue;
                }
                let children = plan(schema, k, depth + 1);
                if !children.is_empty() {
                    out.push(Leaf::Message {
                        index,
                        name: f.name.clone(),
                        array,
                        children,
                    });
                }
            }
        }
    }
    out
}

/// Appends the numeric values of the message `v` (and their names, when asked) in plan order.
fn flatten(
    v: &Value,
    plan: &[Leaf],
    prefix: &str,
    values: &mut Vec<f32>,
    mut names: Option<&mut Vec<String>>,
) {
    let Value::Message(fields) = v else {
        return;
    };
    for leaf in plan {
        let (index, name, array) = match leaf {
            Leaf::Scalar { index, name, array }
            | Leaf::Message {
                index, name, array, ..
            } => (*index, name, *array),
        };
        let Some(field) = fields.get(index) else {
            continue;
        };
        let naming = names.is_some();
        let base = if naming {
            child_name(prefix, name)
        } else {
            String::new()
        };
        let items: &[Value] = match (array, field) {
            (true, Value::Array(items)) => items,
            (true, _) => &[],
            (false, v) => std::slice::from_ref(v),
        };
        for (i, item) in items.iter().enumerate() {
            let item_name = if !naming {
                String::new()
            } else if array {
                format!("{base}[{i}]")
            } else {
                base.clone()
            };
            match leaf {
                Leaf::Scalar { .. } => {
                    values.push(item.as_f64().map_or(f32::NAN, |x| x as f32));
                    if let Some(n) = names.as_deref_mut() {
                        n.push(item_name);
                    }
                }
                Leaf::Message { children, .. } => {
                    flatten(item, children, &item_name, values, names.as_deref_mut());
                }
            }
        }
    }
}

fn describe(schema: &Schema) -> String {
    let fields: Vec<String> = schema
        .root()
        .fields
        .iter()
        .map(|f| {
            let ty = match f.ty {
                Type::Prim(p) => format!("{p:?}").to_lowercase(),
                Type::String => "string".to_owned(),
                Type::WString => "wstring".to_owned(),
                Type::Message(m) => schema.message(m).name.clone(),
            };
            let arr = if f.array == Array::Single { "" } else { "[]" };
            format!("{} ({ty}{arr})", f.name)
        })
        .collect();
    if fields.is_empty() {
        "(none)".to_owned()
    } else {
        fields.join(", ")
    }
}

impl RosNumeric {
    /// A decoder for the ROS channel `topic`; an error when its type has no numeric field.
    pub fn new(path: &Path, topic: &str, codec: Codec) -> Result<RosNumeric, ConvertError> {
        let schema = codec.schema();
        let plan = plan(schema, schema.root, 0);
        if plan.is_empty() {
            return Err(ConvertError::NoNumericField {
                path: path.to_owned(),
                topic: topic.to_owned(),
                fields: describe(schema),
            });
        }
        let stamp = stamp_steps(schema);
        Ok(RosNumeric {
            topic: topic.to_owned(),
            plan,
            stamp,
            names: None,
            codec,
        })
    }

    /// The element names, once the first message has been decoded.
    #[must_use]
    pub fn names(&self) -> Option<&[String]> {
        self.names.as_deref()
    }

    /// Whether messages have a `header.stamp`.
    #[must_use]
    pub(crate) fn has_stamp(&self) -> bool {
        self.stamp.is_some()
    }

    /// Decodes one message: its values, whether it was the first (which fixed the names), and its
    /// `header.stamp` in nanoseconds when it has one.
    pub fn decode(
        &mut self,
        path: &Path,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(Vec<f32>, bool, Option<u64>), ConvertError> {
        let v = self
            .codec
            .decode(data)
            .map_err(|source| ConvertError::DecodeRos {
                path: path.to_owned(),
                topic: self.topic.clone(),
                log_time_ns,
                source: Box::new(source),
            })?;
        let first = self.names.is_none();
        let mut values = Vec::with_capacity(self.names.as_ref().map_or(16, Vec::len));
        if first {
            let mut names = Vec::new();
            flatten(&v, &self.plan, "", &mut values, Some(&mut names));
            if names.is_empty() {
                return Err(ConvertError::NoNumericField {
                    path: path.to_owned(),
                    topic: self.topic.clone(),
                    fields: format!(
                        "{} (its first message has empty sequences only)",
                        describe(self.codec.schema())
                    ),
                });
            }
            self.names = Some(names);
        } else {
            flatten(&v, &self.plan, "", &mut values, None);
            let want = self.names.as_ref().map_or(0, Vec::len);
            if values.len() != want {
                return Err(ConvertError::NumericShape {
                    path: path.to_owned(),
                    topic: self.topic.clone(),
                    log_time_ns,
                    detail: format!(
                        "{} numeric values (the first message had {want})",
                        values.len()
                    ),
                });
            }
        }
        let stamp = self.stamp.as_ref().and_then(|steps| {
            let mut at = &v;
            for &i in steps {
                let Value::Message(f) = at else { return None };
                at = f.get(i)?;
            }
            super::rosdecode::stamp_ns(at)
        });
        Ok((values, first, stamp))
    }
}

/// The positions of `header.stamp` in the root message, when its `header` is a `std_msgs/Header`.
fn stamp_steps(schema: &Schema) -> Option<Vec<usize>> {
    let root = schema.root();
    let (h, header) = root
        .fields
        .iter()
        .enumerate()
        .find(|(_, f)| f.name == "header" && f.array == Array::Single)?;
    let Type::Message(m) = header.ty else {
        return None;
    };
    if schema.message(m).name != "std_msgs/Header" {
        return None;
    }
    let s = schema
        .message(m)
        .fields
        .iter()
        .position(|f| f.name == "stamp")?;
    Some(vec![h, s])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn codec(name: &str, text: &str) -> Codec {
        Codec::new(name, "ros2msg", text.as_bytes(), "cdr").unwrap()
    }

    use crate::convert::rosdecode::tests::Cdr;

    const IMU: &str = "std_msgs/Header header\nfloat64[3] v\nuint8[] raw\nstring label\nbool ok\nPart[] parts\n\
        ================================================================================\nMSG: test_msgs/Part\nint32 a\n";

    fn imu(parts: &[i32]) -> Vec<u8> {
        let mut c = Cdr::new(false);
        c.header(1_700_000_000, 5, "imu");
        c.f64(0.5).f64(-1.0).f64(2.0);
        c.bytes(&[7, 8]);
        c.string("x");
        c.u8(1);
        c.u32(u32::try_from(parts.len()).unwrap());
        for p in parts {
            c.i32(*p);
        }
        c.buf
    }

    #[test]
    fn numeric_fields_flatten_in_schema_order_without_header_strings_and_bytes() {
        let mut d =
            RosNumeric::new(Path::new("x"), "/imu", codec("test_msgs/msg/Imu", IMU)).unwrap();
        let (values, first, stamp) = d.decode(Path::new("x"), 9, &imu(&[3, -4])).unwrap();
        assert!(first);
        assert_eq!(stamp, Some(1_700_000_000_000_000_005));
        assert_eq!(values, [0.5, -1.0, 2.0, 1.0, 3.0, -4.0]);
        assert_eq!(
            d.names().unwrap(),
            ["v[0]", "v[1]", "v[2]", "ok", "parts[0].a", "parts[1].a"]
        );
        let (values, first, _) = d.decode(Path::new("x"), 10, &imu(&[6, 7])).unwrap();
        assert!(!first);
        assert_eq!(values[4..], [6.0, 7.0]);
        let e = d.decode(Path::new("x"), 11, &imu(&[1])).unwrap_err();
        assert!(
            matches!(
                e,
                ConvertError::NumericShape {
                    log_time_ns: 11,
                    ..
                }
            ),
            "{e}"
        );
        let e = d.decode(Path::new("x"), 12, &[0, 1, 0, 0, 1]).unwrap_err();
        assert!(matches!(e, ConvertError::DecodeRos { .. }), "{e}");
    }

    #[test]
    fn a_type_without_numbers_is_refused_naming_its_fields() {
        let e = RosNumeric::new(
            Path::new("x"),
            "/s",
            codec("std_msgs/msg/String", "string data\n"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("data (string)"), "{e}");
    }
}
