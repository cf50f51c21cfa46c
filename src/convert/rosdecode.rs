//! Convert, stage 2 for ROS channels: the messages of a `ros2msg` / `ros2idl` / `ros1msg` channel (decoded by
//! [`crate::ros`] from the schema in the file) → the values a frame needs, and each message's `header.stamp`.
//!
//! | role | ROS types |
//! |---|---|
//! | image | `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8, mono16; `step` padding, `is_bigendian`), `sensor_msgs/CompressedImage` (png, jpeg) |
//! | pose | `geometry_msgs/PoseStamped`, `PoseWithCovarianceStamped`, `TransformStamped`, `nav_msgs/Odometry`, `tf2_msgs/TFMessage` (the transform to the child frame asked for) |
//! | link poses | `geometry_msgs/PoseArray` |
//! | joints | `sensor_msgs/JointState` (`position`; by name with `--joint-names`) |
//! | numeric | any type: every numeric field in schema order ([`RosNumeric`]) |
//!
//! Field positions are resolved once per channel against its schema (a type of the right name that lacks a
//! field is refused when the channel is announced); each message is then decoded into a [`Value`] and read
//! by those positions. A pose is planar: x, y and the yaw of the quaternion.

use std::collections::BTreeSet;
use std::path::Path;

use super::decode::{Decoded, ImageData};
use super::error::ConvertError;
use crate::ros::{Array, Codec, Schema, Type, Value};
use crate::schema::frame::Pose2;
use crate::schema::messages::{Quaternion, yaw_from_quaternion};

/// The role a ROS channel is read for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RosRole {
    Image,
    Pose,
    LinkPoses,
    Joints,
}

impl RosRole {
    fn name(self) -> &'static str {
        match self {
            RosRole::Image => "image (sensor_msgs/Image or CompressedImage)",
            RosRole::Pose => {
                "pose (geometry_msgs/PoseStamped, PoseWithCovarianceStamped, TransformStamped, nav_msgs/Odometry or tf2_msgs/TFMessage)"
            }
            RosRole::LinkPoses => "link poses (geometry_msgs/PoseArray)",
            RosRole::Joints => "joint states (sensor_msgs/JointState)",
        }
    }
}

/// The positions of fields below a message, one index per level (resolved against a schema).
#[derive(Debug, Clone, PartialEq, Eq)]
struct Rel(Vec<usize>);

impl Rel {
    fn get<'v>(&self, v: &'v Value) -> Option<&'v Value> {
        let mut v = v;
        for &i in &self.0 {
            match v {
                Value::Message(fields) => v = fields.get(i)?,
                _ => return None,
            }
        }
        Some(v)
    }

    fn get_mut<'v>(&self, v: &'v mut Value) -> Option<&'v mut Value> {
        let mut v = v;
        for &i in &self.0 {
            match v {
                Value::Message(fields) => v = fields.get_mut(i)?,
                _ => return None,
            }
        }
        Some(v)
    }

    fn f64(&self, v: &Value) -> Option<f64> {
        self.get(v)?.as_f64()
    }
}

/// Resolves the dotted `path` below message `from` of `schema`: the positions, and the type and array kind of
/// the last field.
fn resolve(schema: &Schema, from: usize, path: &str) -> Result<(Rel, Type, Array), String> {
    let mut steps = Vec::new();
    let mut at = from;
    let mut last = None;
    for part in path.split('.') {
        if let Some((ty, array)) = last {
            match (ty, array) {
                (Type::Message(m), Array::Single) => at = m,
                _ => return Err(format!("{path}: a field below one that is not a message")),
            }
        }
        let message = schema.message(at);
        let (i, f) = message
            .fields
            .iter()
            .enumerate()
            .find(|(_, f)| f.name == part)
            .ok_or_else(|| format!("{} has no field `{part}`", message.name))?;
        steps.push(i);
        last = Some((f.ty, f.array));
    }
    let (ty, array) = last.ok_or_else(|| format!("empty field path {path:?}"))?;
    Ok((Rel(steps), ty, array))
}

/// The message index at the end of `path` (an array of messages, or a message field).
fn resolve_message(schema: &Schema, from: usize, path: &str) -> Result<(Rel, usize), String> {
    match resolve(schema, from, path)? {
        (rel, Type::Message(m), _) => Ok((rel, m)),
        _ => Err(format!("{path} is not a message field")),
    }
}

/// A planar pose's fields below one message: a point (x, y) and a quaternion.
#[derive(Debug, Clone)]
struct PoseRels {
    x: Rel,
    y: Rel,
    q: [Rel; 4],
}

impl PoseRels {
    /// `position`/`orientation` (a Pose) or `translation`/`rotation` (a Transform) below `prefix` of `from`.
    fn new(schema: &Schema, from: usize, prefix: &str, names: [&str; 2]) -> Result<Self, String> {
        let p = |leaf: &str| {
            let path = if prefix.is_empty() {
                leaf.to_owned()
            } else {
                format!("{prefix}.{leaf}")
            };
            resolve(schema, from, &path).map(|(rel, _, _)| rel)
        };
        let [pos, rot] = names;
        Ok(PoseRels {
            x: p(&format!("{pos}.x"))?,
            y: p(&format!("{pos}.y"))?,
            q: [
                p(&format!("{rot}.x"))?,
                p(&format!("{rot}.y"))?,
                p(&format!("{rot}.z"))?,
                p(&format!("{rot}.w"))?,
            ],
        })
    }

    fn pose(&self, v: &Value) -> Option<Pose2> {
        let q = Quaternion {
            x: self.q[0].f64(v)?,
            y: self.q[1].f64(v)?,
            z: self.q[2].f64(v)?,
            w: self.q[3].f64(v)?,
        };
        Some(Pose2 {
            x_m: self.x.f64(v)?,
            y_m: self.y.f64(v)?,
            yaw_rad: yaw_from_quaternion(&q),
        })
    }
}

/// A `builtin_interfaces/Time` (or ROS 1 `time`) value as nanoseconds since the epoch; `None` before it.
pub(super) fn stamp_ns(v: &Value) -> Option<u64> {
    let Value::Message(f) = v else {
        return None;
    };
    let int = |v: &Value| match *v {
        Value::Int(i) => Some(i),
        Value::Uint(u) => i64::try_from(u).ok(),
        _ => None,
    };
    let sec = u64::try_from(int(f.first()?)?).ok()?;
    let nanosec = u64::try_from(int(f.get(1)?)?).ok()?;
    sec.checked_mul(1_000_000_000)?.checked_add(nanosec)
}

/// The `header.stamp` below message `from`, if it has a `std_msgs/Header`.
fn header_stamp(schema: &Schema, from: usize) -> Option<Rel> {
    let (rel, _, _) = resolve(schema, from, "header.stamp").ok()?;
    let header = schema.message(from).fields.get(rel.0[0])?;
    matches!(header.ty, Type::Message(m) if schema.message(m).name == "std_msgs/Header")
        .then_some(rel)
}

#[derive(Debug, Clone)]
enum Extract {
    Image {
        width: Rel,
        height: Rel,
        encoding: Rel,
        is_bigendian: Rel,
        step: Rel,
        data: Rel,
    },
    CompressedImage {
        format: Rel,
        data: Rel,
    },
    Pose(PoseRels),
    /// A TransformStamped list: each element's child frame, pose and stamp.
    Transforms {
        list: Rel,
        child: Rel,
        pose: PoseRels,
        stamp: Option<Rel>,
    },
    /// A single TransformStamped.
    Transform {
        child: Rel,
        pose: PoseRels,
    },
    PoseArray {
        list: Rel,
        pose: PoseRels,
    },
    Joints {
        names: Rel,
        position: Rel,
    },
}

/// The joints picked by name (`--joint-names`), merged over messages that carry some of them.
#[derive(Debug, Clone)]
struct JointPick {
    wanted: Vec<String>,
    latest: Vec<Option<f32>>,
    /// Where each wanted name was in the last message (a guess that saves the search).
    at: Vec<usize>,
    /// Every name the topic's messages carried (for the error about a name that never came).
    seen: BTreeSet<String>,
}

/// Decodes the messages of one ROS channel for one role.
#[derive(Debug, Clone)]
pub struct RosChannel {
    codec: Codec,
    topic: String,
    type_name: String,
    extract: Extract,
    stamp: Option<Rel>,
    child_frame: Option<String>,
    joints: Option<JointPick>,
    /// A TFMessage on a `tf_static` topic: its transforms hold until a later one replaces them.
    latched: bool,
}

/// What one ROS message gave.
#[derive(Debug, Clone, PartialEq)]
pub struct RosDecoded {
    pub value: Decoded,
    /// The message's `header.stamp` (of the transform taken, for a TFMessage), when it has one.
    pub stamp_ns: Option<u64>,
}

/// The type of a ROS channel for `role`, by its schema name (`pkg/Type`, normalized by [`crate::ros`]).
fn extract_for(schema: &Schema, role: RosRole) -> Result<Option<Extract>, String> {
    let root = schema.root;
    let r = |path: &str| resolve(schema, root, path).map(|(rel, _, _)| rel);
    Ok(Some(match (role, schema.root().name.as_str()) {
        (RosRole::Image, "sensor_msgs/Image") => Extract::Image {
            width: r("width")?,
            height: r("height")?,
            encoding: r("encoding")?,
            is_bigendian: r("is_bigendian")?,
            step: r("step")?,
            data: r("data")?,
        },
        (RosRole::Image, "sensor_msgs/CompressedImage") => Extract::CompressedImage {
            format: r("format")?,
            data: r("data")?,
        },
        (RosRole::Pose, "geometry_msgs/PoseStamped") => Extract::Pose(PoseRels::new(
            schema,
            root,
            "pose",
            ["position", "orientation"],
        )?),
        (RosRole::Pose, "geometry_msgs/PoseWithCovarianceStamped" | "nav_msgs/Odometry") => {
            Extract::Pose(PoseRels::new(
                schema,
                root,
                "pose.pose",
                ["position", "orientation"],
            )?)
        }
        (RosRole::Pose, "geometry_msgs/TransformStamped") => Extract::Transform {
            child: r("child_frame_id")?,
            pose: PoseRels::new(schema, root, "transform", ["translation", "rotation"])?,
        },
        (RosRole::Pose, "tf2_msgs/TFMessage") => {
            let (list, element) = resolve_message(schema, root, "transforms")?;
            Extract::Transforms {
                list,
                child: resolve(schema, element, "child_frame_id")?.0,
                pose: PoseRels::new(schema, element, "transform", ["translation", "rotation"])?,
                stamp: header_stamp(schema, element),
            }
        }
        (RosRole::LinkPoses, "geometry_msgs/PoseArray") => {
            let (list, element) = resolve_message(schema, root, "poses")?;
            Extract::PoseArray {
                list,
                pose: PoseRels::new(schema, element, "", ["position", "orientation"])?,
            }
        }
        (RosRole::Joints, "sensor_msgs/JointState") => Extract::Joints {
            names: r("name")?,
            position: r("position")?,
        },
        _ => return Ok(None),
    }))
}

/// How a ROS channel's schema record is turned into a [`Codec`], errors naming the file and topic.
pub fn codec(
    path: &Path,
    topic: &str,
    schema_name: &str,
    schema_encoding: &str,
    message_encoding: &str,
    schema_data: &[u8],
) -> Result<Codec, ConvertError> {
    Codec::new(schema_name, schema_encoding, schema_data, message_encoding).map_err(|source| {
        ConvertError::RosSchema {
            path: path.to_owned(),
            topic: topic.to_owned(),
            schema: schema_name.to_owned(),
            source: Box::new(source),
        }
    })
}

impl RosChannel {
    /// A decoder of the channel `topic` for `role`; an error when its type is not one the role takes.
    pub fn new(
        path: &Path,
        topic: &str,
        role: RosRole,
        codec: Codec,
        child_frame: Option<String>,
        joint_names: &[String],
    ) -> Result<RosChannel, ConvertError> {
        let schema = codec.schema();
        let type_name = schema.root().name.clone();
        let refuse = |detail: String| ConvertError::RosType {
            path: path.to_owned(),
            topic: topic.to_owned(),
            type_name: type_name.clone(),
            role: role.name(),
            detail,
        };
        let extract = extract_for(schema, role)
            .map_err(&refuse)?
            .ok_or_else(|| refuse("not a type of this role".to_owned()))?;
        let stamp = header_stamp(schema, schema.root);
        let latched = matches!(extract, Extract::Transforms { .. }) && is_tf_static(topic);
        let joints =
            (matches!(extract, Extract::Joints { .. }) && !joint_names.is_empty()).then(|| {
                JointPick {
                    wanted: joint_names.to_vec(),
                    latest: vec![None; joint_names.len()],
                    at: (0..joint_names.len()).collect(),
                    seen: BTreeSet::new(),
                }
            });
        Ok(RosChannel {
            topic: topic.to_owned(),
            type_name,
            extract,
            stamp,
            child_frame,
            joints,
            latched,
            codec,
        })
    }

    /// Whether messages have a time of their own (`header.stamp`, or a TFMessage's transforms' stamps).
    #[must_use]
    pub(crate) fn has_stamp(&self) -> bool {
        self.stamp.is_some() || matches!(self.extract, Extract::Transforms { stamp: Some(_), .. })
    }

    /// Whether values hold until replaced (a TFMessage on `tf_static`), not just for the join tolerance.
    #[must_use]
    pub(crate) fn latched(&self) -> bool {
        self.latched
    }

    #[must_use]
    pub fn type_name(&self) -> &str {
        &self.type_name
    }

    /// The joint names asked for that no message of the topic carried, with the names that came.
    #[must_use]
    pub(crate) fn missing_joints(&self) -> Option<(String, String)> {
        let pick = self.joints.as_ref()?;
        let missing = pick.wanted.iter().find(|w| !pick.seen.contains(*w))?;
        let present = if pick.seen.is_empty() {
            "(no message)".to_owned()
        } else {
            pick.seen.iter().cloned().collect::<Vec<_>>().join(", ")
        };
        Some((missing.clone(), present))
    }

    /// Decodes one message: `None` when it gives nothing for the role (no transform to the child frame, a
    /// joint of `--joint-names` not seen yet). A payload that does not decode is [`ConvertError::DecodeRos`].
    pub fn decode(
        &mut self,
        path: &Path,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<Option<RosDecoded>, ConvertError> {
        let mut v = self
            .codec
            .decode(data)
            .map_err(|source| ConvertError::DecodeRos {
                path: path.to_owned(),
                topic: self.topic.clone(),
                log_time_ns,
                source: Box::new(source),
            })?;
        let mut time = self.stamp.as_ref().and_then(|s| stamp_ns(s.get(&v)?));
        let bad_image = |reason: String| ConvertError::BadImage {
            path: path.to_owned(),
            log_time_ns,
            reason,
        };
        let value = match &self.extract {
            Extract::Image {
                width,
                height,
                encoding,
                is_bigendian,
                step,
                data,
            } => {
                let num = |r: &Rel| r.f64(&v).map_or(0, |x| x as u64);
                let (width, height, step) = (num(width), num(height), num(step));
                let big_endian = num(is_bigendian) != 0;
                let enc = encoding
                    .get(&v)
                    .and_then(Value::as_str)
                    .unwrap_or_default()
                    .to_owned();
                let bytes = match data.get_mut(&mut v) {
                    Some(Value::Bytes(bytes)) => std::mem::take(bytes),
                    _ => Vec::new(),
                };
                let (width_px, height_px, pixels) =
                    rgb8_from_raw(&enc, width, height, step, big_endian, bytes)
                        .map_err(bad_image)?;
                Decoded::Image(ImageData::Rgb8 {
                    width_px,
                    height_px,
                    pixels,
                })
            }
            Extract::CompressedImage { format, data } => {
                let format = format
                    .get(&v)
                    .and_then(Value::as_str)
                    .unwrap_or_default()
                    .to_owned();
                let bytes = match data.get_mut(&mut v) {
                    Some(Value::Bytes(bytes)) => std::mem::take(bytes),
                    _ => Vec::new(),
                };
                Decoded::Image(compressed(&format, bytes).map_err(bad_image)?)
            }
            Extract::Pose(p) => match p.pose(&v) {
                Some(pose) => Decoded::Poses(vec![pose]),
                None => return Ok(None),
            },
            Extract::Transform { child, pose } => {
                let c = child.get(&v).and_then(Value::as_str).unwrap_or_default();
                if !self.wanted_child(c) {
                    return Ok(None);
                }
                match pose.pose(&v) {
                    Some(p) => Decoded::Poses(vec![p]),
                    None => return Ok(None),
                }
            }
            Extract::Transforms {
                list,
                child,
                pose,
                stamp,
            } => {
                let Some(Value::Array(items)) = list.get(&v) else {
                    return Ok(None);
                };
                let Some(t) = items.iter().find(|t| {
                    self.wanted_child(child.get(t).and_then(Value::as_str).unwrap_or_default())
                }) else {
                    return Ok(None);
                };
                time = stamp.as_ref().and_then(|s| stamp_ns(s.get(t)?));
                match pose.pose(t) {
                    Some(p) => Decoded::Poses(vec![p]),
                    None => return Ok(None),
                }
            }
            Extract::PoseArray { list, pose } => {
                let Some(Value::Array(items)) = list.get(&v) else {
                    return Ok(None);
                };
                match items.iter().map(|p| pose.pose(p)).collect() {
                    Some(poses) => Decoded::Poses(poses),
                    None => return Ok(None),
                }
            }
            Extract::Joints { names, position } => {
                let (Some(Value::Array(names)), Some(Value::Array(position))) =
                    (names.get(&v), position.get(&v))
                else {
                    return Ok(None);
                };
                match &mut self.joints {
                    None => Decoded::Joints(
                        position
                            .iter()
                            .map(|p| p.as_f64().unwrap_or(f64::NAN) as f32)
                            .collect(),
                    ),
                    Some(pick) => match pick.update(names, position) {
                        Some(values) => Decoded::Joints(values),
                        None => return Ok(None),
                    },
                }
            }
        };
        Ok(Some(RosDecoded {
            value,
            stamp_ns: time,
        }))
    }

    fn wanted_child(&self, child: &str) -> bool {
        self.child_frame.as_deref().is_none_or(|want| want == child)
    }
}

impl JointPick {
    /// Takes the named joints of one message; the values of every wanted joint once each has come.
    fn update(&mut self, names: &[Value], position: &[Value]) -> Option<Vec<f32>> {
        // Bounded by the distinct names of the topic (a lookup per name once they have all come).
        for n in names.iter().filter_map(Value::as_str) {
            if !self.seen.contains(n) {
                self.seen.insert(n.to_owned());
            }
        }
        for (j, want) in self.wanted.iter().enumerate() {
            let guess = self.at[j];
            let i = if names.get(guess).and_then(Value::as_str) == Some(want.as_str()) {
                Some(guess)
            } else {
                names.iter().position(|n| n.as_str() == Some(want.as_str()))
            };
            if let Some(i) = i {
                self.at[j] = i;
                if let Some(p) = position.get(i).and_then(Value::as_f64) {
                    self.latest[j] = Some(p as f32);
                }
            }
        }
        self.latest.iter().copied().collect()
    }
}

/// Whether `topic` is a static transform topic (`/tf_static`, `/robot/tf_static`).
#[must_use]
pub(crate) fn is_tf_static(topic: &str) -> bool {
    topic == "tf_static" || topic.ends_with("/tf_static")
}

/// The static transform topic read along with a pose topic `/tf` (`/robot/tf` → `/robot/tf_static`).
#[must_use]
pub(crate) fn static_sibling(pose_topic: &str) -> Option<String> {
    (pose_topic == "tf" || pose_topic.ends_with("/tf")).then(|| format!("{pose_topic}_static"))
}

/// The encodings [`rgb8_from_raw`] takes.
pub(crate) const RAW_ENCODINGS: &str = "rgb8, bgr8, rgba8, bgra8, mono8, mono16";

/// Tightly packed rgb8 pixels of a raw image: `width`×`height` pixels of `encoding`, rows `step` bytes apart
/// (padding after each row skipped), 16-bit values in `big_endian` order. Grey is spread over R, G, B; mono16
/// keeps its high byte; alpha is dropped. `data` is reused when it already is tightly packed rgb8.
pub(crate) fn rgb8_from_raw(
    encoding: &str,
    width: u64,
    height: u64,
    step: u64,
    big_endian: bool,
    mut data: Vec<u8>,
) -> Result<(u32, u32, Vec<u8>), String> {
    let bpp: u64 = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" => 1,
        "mono16" => 2,
        other => {
            return Err(format!(
                "sensor_msgs/Image encoding {other:?} is not supported ({RAW_ENCODINGS} are)"
            ));
        }
    };
    let (Ok(w32), Ok(h32)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(format!("{width}x{height} pixels"));
    };
    if width == 0 || height == 0 {
        return Err(format!("an empty {width}x{height} {encoding} image"));
    }
    let row = width * bpp;
    let need = step
        .checked_mul(height - 1)
        .and_then(|n| n.checked_add(row));
    if step < row || need.is_none_or(|n| n > data.len() as u64) {
        return Err(format!(
            "{} bytes for {width}x{height} {encoding} with step {step} (each row needs {row} bytes)",
            data.len()
        ));
    }
    // Every size below is at most the data's length: no overflow, no allocation beyond it.
    let (w, h, step, row) = (width as usize, height as usize, step as usize, row as usize);
    if encoding == "rgb8" && step == row {
        data.truncate(row * h);
        return Ok((w32, h32, data));
    }
    let mut pixels = Vec::with_capacity(w * h * 3);
    for r in 0..h {
        let line = &data[r * step..r * step + row];
        match encoding {
            "rgb8" => pixels.extend_from_slice(line),
            "bgr8" => line
                .chunks_exact(3)
                .for_each(|p| pixels.extend_from_slice(&[p[2], p[1], p[0]])),
            "rgba8" => line
                .chunks_exact(4)
                .for_each(|p| pixels.extend_from_slice(&p[..3])),
            "bgra8" => line
                .chunks_exact(4)
                .for_each(|p| pixels.extend_from_slice(&[p[2], p[1], p[0]])),
            "mono8" => line
                .iter()
                .for_each(|&v| pixels.extend_from_slice(&[v, v, v])),
            _ => line.chunks_exact(2).for_each(|p| {
                let hi = if big_endian { p[0] } else { p[1] };
                pixels.extend_from_slice(&[hi, hi, hi]);
            }),
        }
    }
    Ok((w32, h32, pixels))
}

/// A `sensor_msgs/CompressedImage`'s bytes by its `format`: `jpeg`, `png`, or image_transport's
/// `rgb8; jpeg compressed bgr8` form (its `compressedDepth` has a header before the PNG: refused).
fn compressed(format: &str, data: Vec<u8>) -> Result<ImageData, String> {
    let f = format.to_ascii_lowercase();
    if f.contains("compresseddepth") {
        Err(format!(
            "sensor_msgs/CompressedImage format {format:?} (compressedDepth) is not supported (jpeg and png are)"
        ))
    } else if f.contains("jpeg") || f.contains("jpg") {
        Ok(ImageData::Jpeg(data))
    } else if f.contains("png") {
        Ok(ImageData::Png(data))
    } else {
        Err(format!(
            "sensor_msgs/CompressedImage format {format:?} is not supported (jpeg and png are)"
        ))
    }
}

#[cfg(test)]
pub(crate) mod tests;
