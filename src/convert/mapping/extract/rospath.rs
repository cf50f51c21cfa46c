//! Convert, mapping, extraction of ROS numeric sources: a [`Source`] resolved against a channel's schema
//! (field paths, every numeric field below a message, JointState names, a TF child frame, header stamps).

use std::path::Path;

use super::{Extractor, RosExtractor, RosValues, TfPick, mapping_err, ros_codec};
use crate::convert::error::ConvertError;
use crate::convert::mapping::{Source, TimeSource};
use crate::convert::numeric::NumericDecoder;
use crate::ros::{self, Array, FieldPath, Type, Value};

/// `header.stamp` (sec + nanosec, or ROS 1's secs + nsecs) in `schema` rooted where the message is.
pub(super) fn stamp_paths(schema: &ros::Schema) -> Option<(FieldPath, FieldPath)> {
    [("sec", "nanosec"), ("secs", "nsecs")]
        .iter()
        .find_map(|(s, n)| {
            Some((
                FieldPath::resolve(schema, &format!("header.stamp.{s}")).ok()?,
                FieldPath::resolve(schema, &format!("header.stamp.{n}")).ok()?,
            ))
        })
}

pub(super) fn stamp_ns(v: &Value, (s, n): &(FieldPath, FieldPath)) -> Option<u64> {
    let sec = v.at(s)?.as_f64()?;
    let nsec = v.at(n)?.as_f64()?;
    (sec >= 0.0).then(|| sec as u64 * 1_000_000_000 + nsec as u64)
}

fn is_header(schema: &ros::Schema, ty: Type) -> bool {
    matches!(ty, Type::Message(m) if {
        let n = &schema.message(m).name;
        n.starts_with("std_msgs/") && n.ends_with("/Header") || n == "std_msgs/Header"
    })
}

/// Every scalar numeric field below message `m` (fixed arrays element by element; headers, strings and
/// sequences left out), as dotted paths relative to it.
fn leaves(schema: &ros::Schema, m: usize, prefix: &str, depth: usize, out: &mut Vec<String>) {
    if depth > 16 {
        return;
    }
    for f in &schema.message(m).fields {
        let name = if prefix.is_empty() {
            f.name.clone()
        } else {
            format!("{prefix}.{}", f.name)
        };
        match (f.ty, f.array) {
            (Type::Prim(_), Array::Single) => out.push(name),
            (Type::Prim(p), Array::Fixed(n)) if !p.is_byte() => {
                out.extend((0..n).map(|i| format!("{name}.{i}")));
            }
            (t @ Type::Message(sub), Array::Single) if !is_header(schema, t) => {
                leaves(schema, sub, &name, depth + 1, out);
            }
            _ => {}
        }
    }
}

pub(super) fn numeric_extractor(
    path: &Path,
    src: &Source,
    schema_name: &str,
    schema_encoding: &str,
    data: &[u8],
    message_encoding: &str,
    time: TimeSource,
) -> Result<(Extractor, Option<Vec<String>>), ConvertError> {
    let topic = src.topic.as_str();
    let fail = |detail: String| mapping_err(path, topic, schema_name, detail);
    if !ros::is_ros_schema(schema_encoding) {
        if src.names.is_some() {
            return Err(fail(
                "`names` selects by a ROS message's `name` array (sensor_msgs/JointState)".into(),
            ));
        }
        if src.child_frame.is_some() {
            return Err(fail(
                "`child_frame` picks a transform of a ROS tf2_msgs/TFMessage".into(),
            ));
        }
        let decoder = NumericDecoder::new(
            path,
            topic,
            schema_name,
            schema_encoding,
            message_encoding,
            data,
        )?;
        return Ok((
            Extractor::Flat {
                decoder: Box::new(decoder),
                field: src.field.clone(),
                keep: None,
                stamp: None,
                want_stamp: time == TimeSource::HeaderStamp,
            },
            None,
        ));
    }
    let codec = ros_codec(
        path,
        topic,
        schema_name,
        schema_encoding,
        data,
        message_encoding,
    )?;
    let full = codec.schema();
    let path_err = |e: ros::RosError| fail(e.to_string());
    // The schema the field paths start from: the message, or the picked transform of a TFMessage.
    let (base, tf) = match &src.child_frame {
        None => (full.clone(), None),
        Some(child) => {
            let transforms = FieldPath::resolve(full, "transforms").map_err(|_| {
                fail("`child_frame` picks a transform of a tf2_msgs/TFMessage; this type has no `transforms`".into())
            })?;
            let Type::Message(elem) = transforms.ty else {
                return Err(fail("`transforms` is not an array of transforms".into()));
            };
            let mut base = full.clone();
            base.root = elem;
            let child_path = FieldPath::resolve(&base, "child_frame_id").map_err(path_err)?;
            (
                base,
                Some(TfPick {
                    transforms,
                    child: child_path,
                    want: child.clone(),
                }),
            )
        }
    };
    // Types without a header (geometry_msgs/Twist) keep their log time, as `--time-source` does.
    let stamp = match time {
        TimeSource::LogTime => None,
        TimeSource::HeaderStamp => stamp_paths(&base),
    };
    let field = src.field.clone().unwrap_or_default();
    let (values, names) = if let Some(want) = &src.names {
        let names_path = FieldPath::resolve(&base, "name")
            .ok()
            .filter(|p| p.is_array && p.ty == Type::String)
            .ok_or_else(|| {
                fail(format!(
                    "`names` selects by the message's `name` array, and {} has none",
                    base.root().name
                ))
            })?;
        let values = FieldPath::resolve(&base, &field).map_err(path_err)?;
        if !values.is_array || !matches!(values.ty, Type::Prim(_)) {
            return Err(fail(format!(
                "`names` selects elements of a numeric array; `{field}` is not one"
            )));
        }
        (
            RosValues::ByName {
                names: names_path,
                values,
                want: want.clone(),
            },
            Some(want.clone()),
        )
    } else if field.is_empty() {
        let mut l = Vec::new();
        leaves(&base, base.root, "", 0, &mut l);
        leaf_values(&base, &l, "", &fail)?
    } else {
        let p = FieldPath::resolve(&base, &field).map_err(path_err)?;
        match (p.ty, p.is_array) {
            (Type::Prim(_), false) => (RosValues::Leaves(vec![p]), Some(vec![field.clone()])),
            (Type::Prim(_), true) => (RosValues::Array { path: p, len: None }, None),
            (Type::Message(m), false) => {
                let mut l = Vec::new();
                leaves(&base, m, "", 0, &mut l);
                leaf_values(&base, &l, &field, &fail)?
            }
            _ => {
                return Err(fail(format!(
                    "`{field}` is not numeric (a number, an array of numbers, or a message with numbers)"
                )));
            }
        }
    };
    Ok((
        Extractor::Ros(Box::new(RosExtractor {
            codec,
            tf,
            values,
            stamp,
        })),
        names,
    ))
}

fn leaf_values(
    base: &ros::Schema,
    leaves: &[String],
    field: &str,
    fail: &dyn Fn(String) -> ConvertError,
) -> Result<(RosValues, Option<Vec<String>>), ConvertError> {
    if leaves.is_empty() {
        return Err(fail(format!(
            "`{field}` of {} has no numeric field",
            base.root().name
        )));
    }
    let paths = leaves
        .iter()
        .map(|l| {
            let full = if field.is_empty() {
                l.clone()
            } else {
                format!("{field}.{l}")
            };
            FieldPath::resolve(base, &full).map_err(|e| fail(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((RosValues::Leaves(paths), Some(leaves.to_vec())))
}
