//! Convert, stage 2: one channel's protobuf messages → the values a frame needs (image, poses, joints, command).
//! Field numbers always come from the descriptor in the file: when it matches the Foxglove (or our) type field
//! by field, the typed prost struct decodes (fast); otherwise a `prost-reflect` dynamic message is read by name.

use std::path::Path;

use prost::Message as _;
use prost_reflect::{DynamicMessage, MessageDescriptor, ReflectMessage as _, Value};

use super::error::ConvertError;
use crate::schema::frame::Pose2;
use crate::schema::messages::{
    self, CompressedImage, JointStates, PoseInFrame, PosesInFrame, Quaternion, RawImage,
    snakefarm::GaitCommand,
};

/// The message types the converter understands, by schema name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    RawImage,
    CompressedImage,
    PoseInFrame,
    PosesInFrame,
    FrameTransform,
    FrameTransforms,
    JointStates,
    GaitCommand,
}

impl Kind {
    /// The kind of a schema name, if the converter understands it.
    #[must_use]
    pub(crate) fn from_schema_name(name: &str) -> Option<Kind> {
        Some(match name {
            "foxglove.RawImage" => Kind::RawImage,
            "foxglove.CompressedImage" => Kind::CompressedImage,
            "foxglove.PoseInFrame" => Kind::PoseInFrame,
            "foxglove.PosesInFrame" => Kind::PosesInFrame,
            "foxglove.FrameTransform" => Kind::FrameTransform,
            "foxglove.FrameTransforms" => Kind::FrameTransforms,
            "foxglove.JointStates" => Kind::JointStates,
            messages::GAIT_COMMAND_SCHEMA_NAME => Kind::GaitCommand,
            _ => return None,
        })
    }

    /// Whether a channel of this kind can give frames.
    #[must_use]
    pub(crate) fn is_image(self) -> bool {
        matches!(self, Kind::RawImage | Kind::CompressedImage)
    }

    /// Whether a channel of this kind can give a (head) pose.
    #[must_use]
    pub(crate) fn is_pose(self) -> bool {
        matches!(
            self,
            Kind::PoseInFrame | Kind::PosesInFrame | Kind::FrameTransform | Kind::FrameTransforms
        )
    }

    fn reference_schema(self) -> messages::SchemaRecord {
        match self {
            Kind::RawImage => messages::foxglove_schema::<RawImage>(),
            Kind::CompressedImage => messages::foxglove_schema::<CompressedImage>(),
            Kind::PoseInFrame => messages::foxglove_schema::<PoseInFrame>(),
            Kind::PosesInFrame => messages::foxglove_schema::<PosesInFrame>(),
            Kind::FrameTransform => {
                messages::foxglove_schema::<foxglove::messages::FrameTransform>()
            }
            Kind::FrameTransforms => {
                messages::foxglove_schema::<foxglove::messages::FrameTransforms>()
            }
            Kind::JointStates => messages::foxglove_schema::<JointStates>(),
            Kind::GaitCommand => messages::gait_command_schema(),
        }
    }
}

/// A camera frame as found in the file.
#[derive(Debug, Clone, PartialEq)]
pub enum ImageData {
    /// Already PNG bytes.
    Png(Vec<u8>),
    /// JPEG bytes (transcoded to PNG for the dataset).
    Jpeg(Vec<u8>),
    /// Tightly packed rgb8 pixels.
    Rgb8 {
        width_px: u32,
        height_px: u32,
        pixels: Vec<u8>,
    },
}

impl ImageData {
    /// The bytes it holds (encoded or pixels).
    #[must_use]
    pub(crate) fn len_bytes(&self) -> usize {
        match self {
            ImageData::Png(b) | ImageData::Jpeg(b) => b.len(),
            ImageData::Rgb8 { pixels, .. } => pixels.len(),
        }
    }
}

/// What one message gave.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    Image(ImageData),
    /// Poses in order (one for PoseInFrame / FrameTransform, every link for PosesInFrame).
    Poses(Vec<Pose2>),
    Joints(Vec<f32>),
    Command(Vec<f32>),
    /// Every numeric field of a `--numeric-topic` message, flattened ([`super::numeric`]).
    Numeric(Vec<f32>),
}

/// Decodes the messages of one channel.
#[derive(Debug, Clone)]
pub(crate) struct ChannelDecoder {
    kind: Kind,
    topic: String,
    /// `None`: the typed path; `Some`: the file's own descriptor, read by field name.
    dynamic: Option<MessageDescriptor>,
    /// For FrameTransform(s): only transforms whose child frame is this one (any when `None`).
    child_frame: Option<String>,
}

impl ChannelDecoder {
    /// A decoder for a channel with schema `name` and descriptor set `data`; `None` if the kind is unknown.
    pub fn new(
        path: &Path,
        topic: &str,
        kind: Kind,
        schema_name: &str,
        descriptor_set: &[u8],
        child_frame: Option<String>,
    ) -> Result<ChannelDecoder, ConvertError> {
        let desc_err = |source| ConvertError::Descriptor {
            path: path.to_owned(),
            topic: topic.to_owned(),
            schema: schema_name.to_owned(),
            source,
        };
        let pool =
            crate::schema::messages::decode_descriptor_set(descriptor_set).map_err(desc_err)?;
        let actual = pool.get_message_by_name(schema_name).ok_or_else(|| {
            ConvertError::UnsupportedSchema {
                path: path.to_owned(),
                topic: topic.to_owned(),
                schema: schema_name.to_owned(),
                encoding: "protobuf (message not in its descriptor set)".to_owned(),
                role: "any input",
            }
        })?;
        let reference = kind.reference_schema();
        let reference_pool =
            crate::schema::messages::decode_descriptor_set(reference.data.as_slice())
                .map_err(desc_err)?;
        let expected = reference_pool
            .get_message_by_name(&reference.name)
            .expect("invariant: a reference schema describes its own message");
        let dynamic = if descriptors_match(&expected, &actual, 0) {
            None
        } else {
            Some(actual)
        };
        Ok(ChannelDecoder {
            kind,
            topic: topic.to_owned(),
            dynamic,
            child_frame,
        })
    }

    #[cfg(test)]
    /// Whether the typed (fast) path is used.
    #[must_use]
    pub(crate) fn is_typed(&self) -> bool {
        self.dynamic.is_none()
    }

    /// Decodes one message. `Ok(None)`: the message carries nothing for us (a transform of another frame).
    pub fn decode(
        &self,
        path: &Path,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<Option<Decoded>, ConvertError> {
        let dec_err = |source| ConvertError::Decode {
            path: path.to_owned(),
            topic: self.topic.clone(),
            log_time_ns,
            source,
        };
        let missing = |field| ConvertError::MissingField {
            path: path.to_owned(),
            topic: self.topic.clone(),
            log_time_ns,
            field,
        };
        if let Some(desc) = &self.dynamic {
            let msg = DynamicMessage::decode(desc.clone(), data).map_err(dec_err)?;
            return self
                .decode_dynamic(&msg)
                .ok_or_else(|| missing("(a field the converter reads)"));
        }
        let out = match self.kind {
            Kind::RawImage => {
                let m = RawImage::decode(data).map_err(dec_err)?;
                Some(Decoded::Image(raw_image(
                    path,
                    log_time_ns,
                    m.width,
                    m.height,
                    &m.encoding,
                    m.step,
                    &m.data,
                )?))
            }
            Kind::CompressedImage => {
                let m = CompressedImage::decode(data).map_err(dec_err)?;
                Some(Decoded::Image(compressed_image(
                    path,
                    log_time_ns,
                    &m.format,
                    m.data.to_vec(),
                )?))
            }
            Kind::PoseInFrame => {
                let m = PoseInFrame::decode(data).map_err(dec_err)?;
                let p = m.pose.ok_or_else(|| missing("pose"))?;
                Some(Decoded::Poses(vec![pose2_typed(&p)]))
            }
            Kind::PosesInFrame => {
                let m = PosesInFrame::decode(data).map_err(dec_err)?;
                Some(Decoded::Poses(m.poses.iter().map(pose2_typed).collect()))
            }
            Kind::FrameTransform => {
                let m = foxglove::messages::FrameTransform::decode(data).map_err(dec_err)?;
                self.wanted_child(&m.child_frame_id)
                    .then(|| Decoded::Poses(vec![transform_typed(&m)]))
            }
            Kind::FrameTransforms => {
                let m = foxglove::messages::FrameTransforms::decode(data).map_err(dec_err)?;
                m.transforms
                    .iter()
                    .find(|t| self.wanted_child(&t.child_frame_id))
                    .map(|t| Decoded::Poses(vec![transform_typed(t)]))
            }
            Kind::JointStates => {
                let m = JointStates::decode(data).map_err(dec_err)?;
                Some(Decoded::Joints(
                    m.joints
                        .iter()
                        .map(|j| j.position.unwrap_or(f64::NAN) as f32)
                        .collect(),
                ))
            }
            Kind::GaitCommand => {
                let c = GaitCommand::decode(data).map_err(dec_err)?;
                Some(Decoded::Command(
                    [
                        c.amplitude_rad,
                        c.angular_frequency_rad_per_s,
                        c.phase_lag_rad,
                        c.offset_rad,
                        c.target_x_m,
                        c.target_y_m,
                        f64::from(c.waypoint_index),
                        c.heading_error_rad,
                    ]
                    .map(|v| v as f32)
                    .to_vec(),
                ))
            }
        };
        Ok(out)
    }

    fn wanted_child(&self, child: &str) -> bool {
        self.child_frame.as_deref().is_none_or(|want| want == child)
    }

    /// The dynamic path: `None` when a needed field is absent from the descriptor; `Some(None)` for "nothing".
    #[allow(clippy::option_option)] // absent field vs. nothing to emit, as documented above
    fn decode_dynamic(&self, m: &DynamicMessage) -> Option<Option<Decoded>> {
        let out = match self.kind {
            Kind::RawImage => {
                // Errors about the pixels themselves are reported by the typed helper; here absent fields.
                let img = raw_image(
                    Path::new(""),
                    0,
                    u32_at(m, "width")?,
                    u32_at(m, "height")?,
                    &str_at(m, "encoding")?,
                    u32_at(m, "step")?,
                    &bytes_at(m, "data")?,
                )
                .ok()?;
                Some(Decoded::Image(img))
            }
            Kind::CompressedImage => Some(Decoded::Image(
                compressed_image(
                    Path::new(""),
                    0,
                    &str_at(m, "format")?,
                    bytes_at(m, "data")?,
                )
                .ok()?,
            )),
            Kind::PoseInFrame => Some(Decoded::Poses(vec![pose2_dynamic(msg_at(m, "pose")?)?])),
            Kind::PosesInFrame => {
                let list = list_at(m, "poses")?;
                let poses = list
                    .iter()
                    .map(|v| match v {
                        Value::Message(p) => pose2_dynamic(p),
                        _ => None,
                    })
                    .collect::<Option<Vec<_>>>()?;
                Some(Decoded::Poses(poses))
            }
            Kind::FrameTransform => {
                let child = str_at(m, "child_frame_id")?;
                if self.wanted_child(&child) {
                    Some(Decoded::Poses(vec![transform_dynamic(m)?]))
                } else {
                    None
                }
            }
            Kind::FrameTransforms => {
                let mut found = None;
                for v in list_at(m, "transforms")? {
                    if let Value::Message(t) = v
                        && self.wanted_child(&str_at(t, "child_frame_id")?)
                    {
                        found = Some(Decoded::Poses(vec![transform_dynamic(t)?]));
                        break;
                    }
                }
                found
            }
            Kind::JointStates => {
                let joints = list_at(m, "joints")?
                    .iter()
                    .map(|v| match v {
                        Value::Message(j) => Some(f64_at(j, "position").unwrap_or(f64::NAN) as f32),
                        _ => None,
                    })
                    .collect::<Option<Vec<_>>>()?;
                Some(Decoded::Joints(joints))
            }
            Kind::GaitCommand => Some(Decoded::Command(
                crate::layout::columns::ACTION_NAMES
                    .iter()
                    .map(|name| {
                        m.get_field_by_name(name)
                            .and_then(|v| number(&v))
                            .map(|x| x as f32)
                    })
                    .collect::<Option<Vec<_>>>()?,
            )),
        };
        Some(out)
    }
}

/// Whether every field of `expected` exists in `actual` with the same number, type and cardinality, recursively.
fn descriptors_match(
    expected: &MessageDescriptor,
    actual: &MessageDescriptor,
    depth: usize,
) -> bool {
    if depth > 8 {
        return true;
    }
    expected.fields().all(|e| {
        let Some(a) = actual.get_field_by_name(e.name()) else {
            return false;
        };
        if a.number() != e.number() || a.is_list() != e.is_list() {
            return false;
        }
        match (e.kind(), a.kind()) {
            (prost_reflect::Kind::Message(em), prost_reflect::Kind::Message(am)) => {
                descriptors_match(&em, &am, depth + 1)
            }
            (ek, ak) => std::mem::discriminant(&ek) == std::mem::discriminant(&ak),
        }
    })
}

fn raw_image(
    path: &Path,
    log_time_ns: u64,
    width_px: u32,
    height_px: u32,
    encoding: &str,
    step: u32,
    data: &[u8],
) -> Result<ImageData, ConvertError> {
    let bad = |reason: String| ConvertError::BadImage {
        path: path.to_owned(),
        log_time_ns,
        reason,
    };
    let (w, h) = (width_px as usize, height_px as usize);
    let channels = match encoding {
        "rgb8" => 3,
        "mono8" => 1,
        "rgba8" => 4,
        other => {
            return Err(bad(format!(
                "RawImage encoding {other:?} (rgb8, rgba8 and mono8 are supported)"
            )));
        }
    };
    let step = step as usize;
    if step < w * channels || data.len() < step * h.saturating_sub(1) + w * channels {
        return Err(bad(format!(
            "{} bytes for {w}x{h} {encoding} with step {step}",
            data.len()
        )));
    }
    let mut pixels = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        let line = &data[row * step..row * step + w * channels];
        match channels {
            3 => pixels.extend_from_slice(line),
            1 => line
                .iter()
                .for_each(|&v| pixels.extend_from_slice(&[v, v, v])),
            _ => line
                .chunks_exact(4)
                .for_each(|p| pixels.extend_from_slice(&p[..3])),
        }
    }
    Ok(ImageData::Rgb8 {
        width_px,
        height_px,
        pixels,
    })
}

fn compressed_image(
    path: &Path,
    log_time_ns: u64,
    format: &str,
    data: Vec<u8>,
) -> Result<ImageData, ConvertError> {
    match format.to_ascii_lowercase().as_str() {
        "png" => Ok(ImageData::Png(data)),
        "jpeg" | "jpg" => Ok(ImageData::Jpeg(data)),
        other => Err(ConvertError::BadImage {
            path: path.to_owned(),
            log_time_ns,
            reason: format!("CompressedImage format {other:?} (png and jpeg are supported)"),
        }),
    }
}

fn pose2_typed(p: &messages::Pose) -> Pose2 {
    pose2_from(p.position, p.orientation)
}

fn transform_typed(t: &foxglove::messages::FrameTransform) -> Pose2 {
    pose2_from(t.translation, t.rotation)
}

/// A planar pose from a translation and a rotation, each possibly absent (origin, identity).
fn pose2_from(position: Option<messages::Vector3>, orientation: Option<Quaternion>) -> Pose2 {
    let pos = position.unwrap_or_default();
    let q = orientation.unwrap_or(Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    });
    Pose2 {
        x_m: pos.x,
        y_m: pos.y,
        yaw_rad: messages::yaw_from_quaternion(&q),
    }
}

fn pose2_dynamic(p: &DynamicMessage) -> Option<Pose2> {
    pose_from_parts(msg_at(p, "position")?, msg_at(p, "orientation")?)
}

fn transform_dynamic(t: &DynamicMessage) -> Option<Pose2> {
    pose_from_parts(msg_at(t, "translation")?, msg_at(t, "rotation")?)
}

fn pose_from_parts(pos: &DynamicMessage, rot: &DynamicMessage) -> Option<Pose2> {
    let q = Quaternion {
        x: f64_at(rot, "x")?,
        y: f64_at(rot, "y")?,
        z: f64_at(rot, "z")?,
        w: f64_at(rot, "w")?,
    };
    Some(Pose2 {
        x_m: f64_at(pos, "x")?,
        y_m: f64_at(pos, "y")?,
        yaw_rad: messages::yaw_from_quaternion(&q),
    })
}

fn field<'a>(m: &'a DynamicMessage, name: &str) -> Option<&'a Value> {
    let f = m.descriptor().get_field_by_name(name)?;
    // `get_field` would allocate defaults for absent fields; a default is what proto3 means by absent.
    m.fields()
        .find(|(d, _)| d.number() == f.number())
        .map(|(_, v)| v)
}

fn msg_at<'a>(m: &'a DynamicMessage, name: &str) -> Option<&'a DynamicMessage> {
    match field(m, name) {
        Some(Value::Message(v)) => Some(v),
        _ => None,
    }
}

fn list_at<'a>(m: &'a DynamicMessage, name: &str) -> Option<&'a [Value]> {
    m.descriptor().get_field_by_name(name)?;
    match field(m, name) {
        Some(Value::List(v)) => Some(v),
        None => Some(&[]),
        _ => None,
    }
}

fn number(v: &Value) -> Option<f64> {
    Some(match v {
        Value::F64(x) => *x,
        Value::F32(x) => f64::from(*x),
        Value::I32(x) => f64::from(*x),
        Value::U32(x) => f64::from(*x),
        Value::I64(x) => *x as f64,
        Value::U64(x) => *x as f64,
        _ => return None,
    })
}

fn f64_at(m: &DynamicMessage, name: &str) -> Option<f64> {
    m.descriptor().get_field_by_name(name)?;
    field(m, name).map_or(Some(0.0), number)
}

fn u32_at(m: &DynamicMessage, name: &str) -> Option<u32> {
    f64_at(m, name).map(|v| v as u32)
}

fn str_at(m: &DynamicMessage, name: &str) -> Option<String> {
    m.descriptor().get_field_by_name(name)?;
    match field(m, name) {
        Some(Value::String(s)) => Some(s.clone()),
        None => Some(String::new()),
        _ => None,
    }
}

fn bytes_at(m: &DynamicMessage, name: &str) -> Option<Vec<u8>> {
    m.descriptor().get_field_by_name(name)?;
    match field(m, name) {
        Some(Value::Bytes(b)) => Some(b.to_vec()),
        None => Some(Vec::new()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn foxglove_descriptors_take_the_typed_path() {
        let s = messages::foxglove_schema::<CompressedImage>();
        let d = ChannelDecoder::new(
            Path::new("x"),
            "/c",
            Kind::CompressedImage,
            &s.name,
            &s.data,
            None,
        )
        .unwrap();
        assert!(d.is_typed());
        let msg = CompressedImage {
            data: vec![1, 2, 3].into(),
            format: "png".into(),
            ..Default::default()
        };
        let got = d.decode(Path::new("x"), 5, &msg.encode_to_vec()).unwrap();
        assert_eq!(got, Some(Decoded::Image(ImageData::Png(vec![1, 2, 3]))));
    }

    #[test]
    fn renumbered_fields_take_the_dynamic_path_and_decode_by_name() {
        // A PoseInFrame whose `pose` field is number 9 instead of 3: the typed decoder would silently miss it.
        let mut fds = prost_types::FileDescriptorSet::decode(
            messages::foxglove_schema::<PoseInFrame>().data.as_slice(),
        )
        .unwrap();
        let file = fds
            .file
            .iter_mut()
            .find(|f| f.message_type.iter().any(|m| m.name() == "PoseInFrame"))
            .unwrap();
        let msg = file
            .message_type
            .iter_mut()
            .find(|m| m.name() == "PoseInFrame")
            .unwrap();
        msg.field
            .iter_mut()
            .find(|f| f.name() == "pose")
            .unwrap()
            .number = Some(9);
        let data = fds.encode_to_vec();
        let d = ChannelDecoder::new(
            Path::new("x"),
            "/p",
            Kind::PoseInFrame,
            "foxglove.PoseInFrame",
            &data,
            None,
        )
        .unwrap();
        assert!(!d.is_typed());
        let pose = messages::Pose {
            position: Some(messages::Vector3 {
                x: 1.5,
                y: -2.0,
                z: 0.0,
            }),
            orientation: Some(messages::quaternion_from_yaw(0.5)),
        };
        // Encode `pose` as field 9 by hand through prost's encoder.
        let mut wire = Vec::new();
        prost::encoding::message::encode(9, &pose, &mut wire);
        let got = d.decode(Path::new("x"), 0, &wire).unwrap();
        let Some(Decoded::Poses(p)) = got else {
            panic!("{got:?}")
        };
        assert!((p[0].x_m - 1.5).abs() < 1e-12 && (p[0].y_m + 2.0).abs() < 1e-12);
        assert!((p[0].yaw_rad - 0.5).abs() < 1e-9);
    }

    #[test]
    fn raw_mono_is_expanded_to_rgb() {
        let img = raw_image(Path::new("x"), 0, 2, 1, "mono8", 4, &[10, 20, 0, 0]).unwrap();
        assert_eq!(
            img,
            ImageData::Rgb8 {
                width_px: 2,
                height_px: 1,
                pixels: vec![10, 10, 10, 20, 20, 20]
            }
        );
        assert!(raw_image(Path::new("x"), 0, 2, 2, "rgb8", 6, &[0; 7]).is_err());
    }
}
