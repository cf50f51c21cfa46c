//! Convert, mapping, extraction: one MCAP file's schemas and channels → an extractor per (channel, stream)
//! that turns a message into the stream's value and time.
//!
//! - ROS (`ros2msg`/`ros2idl`/`ros1msg`): field paths resolved once against the channel's schema
//!   ([`crate::ros::FieldPath`]); a path to a message gives every numeric field below it (a `std_msgs/Header`
//!   left out), an array gives its elements, and `names` selects a `sensor_msgs/JointState`'s elements by its
//!   `name` array. `child_frame` picks that transform of a `tf2_msgs/TFMessage`. `header_stamp` time is the
//!   message's (or that transform's) `header.stamp`.
//! - Protobuf and JSON: the numeric fields flattened as `--numeric-topic` does ([`crate::convert::numeric`]),
//!   then those at or below `field` kept; `header_stamp` time is the message's `timestamp`.
//! - Images: anything [`ChannelDecoder`] decodes as an image.
//!
//! A topic the file lacks, a field its type lacks, or a selection that does not apply is an error naming the
//! file, the topic and its schema.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use super::TimeSource;
use super::plan::{Plan, StreamWhat};
use super::resample::Lerp;
use crate::convert::decode::{ChannelDecoder, Decoded, ImageData, Kind};
use crate::convert::error::ConvertError;
use crate::convert::numeric::NumericDecoder;
use crate::convert::rosdecode::{self, RosChannel, RosRole};
use crate::ros::{self, Codec, FieldPath, Type, Value};

/// A stream's value at one message.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Payload {
    Vector(Vec<f32>),
    /// Shared: a slow camera's frame is held over several grid frames.
    Image(Arc<ImageData>),
}

impl Lerp for Payload {
    fn lerp(&self, next: &Self, w: f64) -> Option<Self> {
        match (self, next) {
            (Payload::Vector(a), Payload::Vector(b)) => a.lerp(b, w).map(Payload::Vector),
            _ => None,
        }
    }
}

/// What a message gave a stream: its time, value, and (the first time) the element names.
pub(crate) struct Extracted {
    pub t_ns: u64,
    pub payload: Payload,
}

fn mapping_err(path: &Path, topic: &str, schema: &str, detail: impl Into<String>) -> ConvertError {
    ConvertError::MappingSource {
        path: path.to_owned(),
        topic: topic.to_owned(),
        schema: schema.to_owned(),
        detail: detail.into(),
    }
}

/// A transform picked out of a `tf2_msgs/TFMessage` by its child frame.
#[derive(Debug, Clone)]
struct TfPick {
    transforms: FieldPath,
    child: FieldPath,
    want: String,
}

#[derive(Debug, Clone)]
enum RosValues {
    /// Scalar numeric fields.
    Leaves(Vec<FieldPath>),
    /// A numeric array; its length fixed by the first message.
    Array { path: FieldPath, len: Option<usize> },
    /// A JointState-like array selected by the message's `name` array.
    ByName {
        names: FieldPath,
        values: FieldPath,
        want: Vec<String>,
    },
}

#[derive(Debug, Clone)]
struct RosExtractor {
    codec: Codec,
    tf: Option<TfPick>,
    values: RosValues,
    /// `header.stamp` seconds and nanoseconds (in the picked transform for TF).
    stamp: Option<(FieldPath, FieldPath)>,
}

#[derive(Debug, Clone)]
enum Extractor {
    Ros(Box<RosExtractor>),
    /// Protobuf or JSON, flattened; `keep`: the indices kept (fixed at the first message).
    Flat {
        decoder: Box<NumericDecoder>,
        field: Option<String>,
        keep: Option<Vec<usize>>,
        stamp: Option<(usize, usize)>,
        want_stamp: bool,
    },
    Image {
        decoder: Box<ChannelDecoder>,
        stamp: Option<(Codec, FieldPath, FieldPath)>,
    },
    /// `sensor_msgs/Image` or `CompressedImage`, by [`RosChannel`] (with its header stamp).
    RosImage {
        channel: Box<RosChannel>,
        header_stamp: bool,
    },
}

/// The element names a stream's values got, per stream, once known.
pub(crate) type StreamNames = Vec<Option<Vec<String>>>;

/// The extractors of one file.
pub(crate) struct FileExtractors<'p> {
    plan: &'p Plan,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    by_channel: HashMap<u16, Vec<(usize, Extractor)>>,
    markers: Vec<u16>,
    tasks: HashMap<u16, Codec>,
    /// Topics seen, for the error when a stream's topic is missing.
    topics: Vec<String>,
}

/// Checks that every topic the plan reads is among `topics` (a recording's, over all its files).
pub(crate) fn check_topics(
    plan: &Plan,
    path: &Path,
    topics: &[String],
) -> Result<(), ConvertError> {
    let mut wanted: Vec<&str> = plan
        .streams
        .iter()
        .map(super::plan::StreamSpec::topic)
        .collect();
    wanted.extend(plan.marker_topic.as_deref());
    wanted.extend(plan.task_topic.as_deref());
    for w in wanted {
        if !topics.iter().any(|t| t == w) {
            let mut present = topics.to_vec();
            present.sort();
            present.dedup();
            return Err(ConvertError::MissingTopic {
                path: path.to_owned(),
                role: "mapped",
                wanted: w.to_owned(),
                present: present.join(", "),
            });
        }
    }
    Ok(())
}

/// What one message became.
pub(crate) enum Got {
    Data(usize, Extracted),
    Marker,
    Task(String),
}

impl<'p> FileExtractors<'p> {
    #[must_use]
    pub fn new(plan: &'p Plan) -> FileExtractors<'p> {
        FileExtractors {
            plan,
            schemas: HashMap::new(),
            by_channel: HashMap::new(),
            markers: Vec::new(),
            tasks: HashMap::new(),
            topics: Vec::new(),
        }
    }

    pub fn schema(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) {
        self.schemas
            .insert(id, (name.to_owned(), encoding.to_owned(), data.to_vec()));
    }

    /// A channel: builds the extractors of every stream on its topic; `names` gets the element names known
    /// from the schema alone.
    pub fn channel(
        &mut self,
        path: &Path,
        id: u16,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        names: &mut StreamNames,
    ) -> Result<(), ConvertError> {
        self.topics.push(topic.to_owned());
        let (schema_name, schema_encoding, data) =
            self.schemas.get(&schema_id).cloned().unwrap_or_default();
        if self.plan.marker_topic.as_deref() == Some(topic) {
            self.markers.push(id);
        }
        if self.plan.task_topic.as_deref() == Some(topic) {
            let codec = ros_codec(
                path,
                topic,
                &schema_name,
                &schema_encoding,
                &data,
                message_encoding,
            )?;
            FieldPath::resolve(codec.schema(), "data")
                .ok()
                .filter(|p| p.ty == Type::String && !p.is_array)
                .ok_or_else(|| {
                    mapping_err(
                        path,
                        topic,
                        &schema_name,
                        "a task topic needs a string field `data` (std_msgs/String)",
                    )
                })?;
            self.tasks.insert(id, codec);
        }
        let plan = self.plan;
        for (s, spec) in plan.streams.iter().enumerate() {
            if spec.topic() != topic {
                continue;
            }
            let ex = match &spec.what {
                StreamWhat::Image { .. } => image_extractor(
                    path,
                    topic,
                    &schema_name,
                    &schema_encoding,
                    &data,
                    message_encoding,
                    spec.time,
                )?,
                StreamWhat::Numeric(src) => {
                    let (ex, known) = numeric_extractor(
                        path,
                        src,
                        &schema_name,
                        &schema_encoding,
                        &data,
                        message_encoding,
                        spec.time,
                    )?;
                    if let Some(n) = known {
                        names[s] = Some(n);
                    }
                    ex
                }
            };
            self.by_channel.entry(id).or_default().push((s, ex));
        }
        Ok(())
    }

    /// The topics of the file's channels.
    #[must_use]
    pub fn topics(&self) -> &[String] {
        &self.topics
    }

    /// One message: every value it gives (one per stream on its channel), in stream order. `names` gets
    /// element names the first message tells.
    pub fn message(
        &mut self,
        path: &Path,
        channel: u16,
        log_time_ns: u64,
        data: &[u8],
        names: &mut StreamNames,
        out: &mut Vec<Got>,
    ) -> Result<(), ConvertError> {
        if self.markers.contains(&channel) {
            out.push(Got::Marker);
        }
        if let Some(codec) = self.tasks.get(&channel) {
            let v = codec
                .decode(data)
                .map_err(|e| ros_decode_err(path, channel, log_time_ns, &e))?;
            let p = FieldPath::resolve(codec.schema(), "data")
                .expect("invariant: checked at the channel");
            if let Some(text) = v.at(&p).and_then(Value::as_str) {
                out.push(Got::Task(text.to_owned()));
            }
        }
        let Some(list) = self.by_channel.get_mut(&channel) else {
            return Ok(());
        };
        for (s, ex) in list.iter_mut() {
            let topic = self.plan.streams[*s].topic();
            if let Some(e) = extract(path, topic, ex, log_time_ns, data, &mut names[*s])? {
                out.push(Got::Data(*s, e));
            }
        }
        Ok(())
    }

    /// Whether any stream reads `channel` (or it is a marker or task channel).
    #[must_use]
    pub fn wants(&self, channel: u16) -> bool {
        self.by_channel.contains_key(&channel)
            || self.markers.contains(&channel)
            || self.tasks.contains_key(&channel)
    }
}

fn ros_decode_err(path: &Path, channel: u16, log_time_ns: u64, e: &ros::RosError) -> ConvertError {
    ConvertError::MappingDecode {
        path: path.to_owned(),
        topic: format!("channel {channel}"),
        log_time_ns,
        detail: e.to_string(),
    }
}

fn ros_codec(
    path: &Path,
    topic: &str,
    schema_name: &str,
    schema_encoding: &str,
    data: &[u8],
    message_encoding: &str,
) -> Result<Codec, ConvertError> {
    Codec::new(schema_name, schema_encoding, data, message_encoding)
        .map_err(|e| mapping_err(path, topic, schema_name, e.to_string()))
}

fn image_extractor(
    path: &Path,
    topic: &str,
    schema_name: &str,
    schema_encoding: &str,
    data: &[u8],
    message_encoding: &str,
    time: TimeSource,
) -> Result<Extractor, ConvertError> {
    let fail = |detail: String| mapping_err(path, topic, schema_name, detail);
    if ros::is_ros_schema(schema_encoding) {
        let codec = rosdecode::codec(
            path,
            topic,
            schema_name,
            schema_encoding,
            message_encoding,
            data,
        )?;
        let channel = RosChannel::new(path, topic, RosRole::Image, codec, None, &[])?;
        return Ok(Extractor::RosImage {
            channel: Box::new(channel),
            header_stamp: time == TimeSource::HeaderStamp,
        });
    }
    let kind = Kind::from_schema_name(schema_name)
        .filter(|k| k.is_image())
        .ok_or_else(|| fail("not an image type the converter decodes".into()))?;
    let decoder = ChannelDecoder::new(path, topic, kind, schema_name, data, None)?;
    let stamp = match time {
        TimeSource::LogTime => None,
        TimeSource::HeaderStamp => {
            let codec = ros_codec(
                path,
                topic,
                schema_name,
                schema_encoding,
                data,
                message_encoding,
            )
            .map_err(|_| {
                fail("time = \"header_stamp\" needs a ROS message with a header".into())
            })?;
            let (s, n) = stamp_paths(codec.schema()).ok_or_else(|| {
                fail(format!(
                    "time = \"header_stamp\", but {schema_name} has no header.stamp"
                ))
            })?;
            Some((codec, s, n))
        }
    };
    Ok(Extractor::Image {
        decoder: Box::new(decoder),
        stamp,
    })
}

fn extract(
    path: &Path,
    topic: &str,
    ex: &mut Extractor,
    log_time_ns: u64,
    data: &[u8],
    names: &mut Option<Vec<String>>,
) -> Result<Option<Extracted>, ConvertError> {
    let undecodable = |detail: String| ConvertError::MappingDecode {
        path: path.to_owned(),
        topic: topic.to_owned(),
        log_time_ns,
        detail,
    };
    match ex {
        Extractor::Ros(r) => {
            let v = r
                .codec
                .decode(data)
                .map_err(|e| undecodable(e.to_string()))?;
            let base =
                match &r.tf {
                    None => &v,
                    Some(tf) => {
                        let Some(Value::Array(items)) = v.at(&tf.transforms) else {
                            return Ok(None);
                        };
                        match items.iter().rev().find(|t| {
                            t.at(&tf.child).and_then(Value::as_str) == Some(tf.want.as_str())
                        }) {
                            Some(t) => t,
                            None => return Ok(None),
                        }
                    }
                };
            let t_ns = match &r.stamp {
                None => log_time_ns,
                Some(p) => {
                    stamp_ns(base, p).ok_or_else(|| undecodable("no header.stamp".into()))?
                }
            };
            let values: Vec<f32> = match &mut r.values {
                RosValues::Leaves(paths) => paths
                    .iter()
                    .map(|p| base.at(p).and_then(Value::as_f64).map(|x| x as f32))
                    .collect::<Option<_>>()
                    .ok_or_else(|| undecodable("a field of the mapping is missing".into()))?,
                RosValues::Array { path: p, len } => {
                    let Some(Value::Array(items)) = base.at(p) else {
                        return Err(undecodable("the mapped array is missing".into()));
                    };
                    let vals: Vec<f32> = items
                        .iter()
                        .map(|x| x.as_f64().map(|x| x as f32))
                        .collect::<Option<_>>()
                        .ok_or_else(|| {
                            undecodable("an element of the mapped array is not a number".into())
                        })?;
                    match len {
                        None => {
                            *len = Some(vals.len());
                            names.get_or_insert_with(|| array_names(base, &vals));
                        }
                        Some(n) if *n != vals.len() => {
                            return Err(undecodable(format!(
                                "{} elements, the first message had {n}",
                                vals.len()
                            )));
                        }
                        Some(_) => {}
                    }
                    vals
                }
                RosValues::ByName {
                    names: n,
                    values,
                    want,
                } => {
                    let mut out = Vec::with_capacity(want.len());
                    for w in want.iter() {
                        match base.joint(n, values, w) {
                            Some(x) => out.push(x as f32),
                            // A message without every named joint (another publisher): no value.
                            None => return Ok(None),
                        }
                    }
                    out
                }
            };
            Ok(Some(Extracted {
                t_ns,
                payload: Payload::Vector(values),
            }))
        }
        Extractor::Flat {
            decoder,
            field,
            keep,
            stamp,
            want_stamp,
        } => {
            let (all, _) = decoder.decode(path, log_time_ns, data)?;
            if keep.is_none() {
                let all_names = decoder.names().unwrap_or_default().to_vec();
                let (k, n) = select_flat(&all_names, field.as_deref());
                if k.is_empty() {
                    return Err(ConvertError::MappingSource {
                        path: path.to_owned(),
                        topic: topic.to_owned(),
                        schema: "(protobuf or JSON)".into(),
                        detail: format!(
                            "no numeric field at `{}`; numeric fields: {}",
                            field.as_deref().unwrap_or(""),
                            all_names.join(", ")
                        ),
                    });
                }
                if *want_stamp {
                    // Without a `timestamp` the log time stays.
                    let at = |n: &str| all_names.iter().position(|x| x == n);
                    *stamp = at("timestamp.seconds").zip(at("timestamp.nanos"));
                }
                *keep = Some(k);
                *names = Some(n);
            }
            let t_ns = match stamp {
                Some((s, n)) => {
                    (f64::from(all[*s]).max(0.0) as u64) * 1_000_000_000
                        + f64::from(all[*n]).max(0.0) as u64
                }
                None => log_time_ns,
            };
            let keep = keep.as_ref().expect("invariant: set above");
            Ok(Some(Extracted {
                t_ns,
                payload: Payload::Vector(keep.iter().map(|&i| all[i]).collect()),
            }))
        }
        Extractor::RosImage {
            channel,
            header_stamp,
        } => match channel.decode(path, log_time_ns, data)? {
            Some(d) => match d.value {
                Decoded::Image(img) => Ok(Some(Extracted {
                    t_ns: if *header_stamp {
                        d.stamp_ns.unwrap_or(log_time_ns)
                    } else {
                        log_time_ns
                    },
                    payload: Payload::Image(Arc::new(img)),
                })),
                _ => Ok(None),
            },
            None => Ok(None),
        },
        Extractor::Image { decoder, stamp } => {
            let t_ns = match stamp {
                None => log_time_ns,
                Some((codec, s, n)) => {
                    let v = codec.decode(data).map_err(|e| undecodable(e.to_string()))?;
                    stamp_ns(&v, &(s.clone(), n.clone()))
                        .ok_or_else(|| undecodable("no header.stamp".into()))?
                }
            };
            match decoder.decode(path, log_time_ns, data)? {
                Some(Decoded::Image(img)) => Ok(Some(Extracted {
                    t_ns,
                    payload: Payload::Image(Arc::new(img)),
                })),
                _ => Ok(None),
            }
        }
    }
}

/// Element names of a numeric array: the message's `name` array when it has one of that length (a
/// JointState's joints), else `0`, `1`, ….
fn array_names(base: &Value, vals: &[f32]) -> Vec<String> {
    if let Value::Message(fields) = base {
        for f in fields {
            if let Value::Array(items) = f {
                let strs: Option<Vec<String>> = items
                    .iter()
                    .map(|i| i.as_str().map(str::to_owned))
                    .collect();
                if let Some(s) = strs
                    && s.len() == vals.len()
                    && !s.is_empty()
                {
                    return s;
                }
            }
        }
    }
    (0..vals.len()).map(|i| i.to_string()).collect()
}

/// The flattened numeric fields at or below `field` (all without one): their indices, and their names
/// relative to `field`.
fn select_flat(names: &[String], field: Option<&str>) -> (Vec<usize>, Vec<String>) {
    let mut keep = Vec::new();
    let mut out = Vec::new();
    for (i, n) in names.iter().enumerate() {
        let rel = match field {
            None | Some("") => Some(n.as_str()),
            Some(f) if n == f => Some(n.as_str()),
            Some(f) => n.strip_prefix(f).and_then(|r| {
                r.strip_prefix('.')
                    .or_else(|| r.starts_with('[').then_some(r))
            }),
        };
        if let Some(r) = rel {
            keep.push(i);
            out.push(r.to_owned());
        }
    }
    (keep, out)
}

mod rospath;
use rospath::{numeric_extractor, stamp_ns, stamp_paths};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_fields_are_selected_by_a_dotted_path() {
        let names: Vec<String> = [
            "pose.position.x",
            "pose.position.y",
            "pose.orientation.w",
            "covariance[0]",
            "covariance[1]",
            "posex",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        assert_eq!(
            select_flat(&names, Some("pose.position")),
            (vec![0, 1], vec!["x".into(), "y".into()])
        );
        assert_eq!(
            select_flat(&names, Some("covariance")),
            (vec![3, 4], vec!["[0]".into(), "[1]".into()])
        );
        assert_eq!(
            select_flat(&names, Some("pose.position.y")),
            (vec![1], vec!["pose.position.y".into()])
        );
        assert_eq!(select_flat(&names, Some("pose")).0, vec![0, 1, 2]);
        assert_eq!(select_flat(&names, None).0.len(), 6);
    }
}
