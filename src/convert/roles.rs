//! Convert, stage 2 set-up: which channels feed which role (camera, pose, joints, link poses, command,
//! numeric topics → the join's state streams), and the decoder of each (protobuf typed or by field name,
//! JSON, ROS), chosen when a channel is announced; each message then goes through [`Decoder::decode`].

use std::path::Path;

use super::config::ConvertConfig;
use super::decode::{ChannelDecoder, Decoded as Value, Kind};
use super::error::ConvertError;
use super::numeric::NumericDecoder;
use super::rosdecode::{self, RosChannel, RosRole};
use super::rosnumeric::RosNumeric;
use super::topics::TimeSource;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Image,
    /// A state stream (index into the joiner's streams).
    State(usize),
    /// A further camera (index into the joiner's views: [`super::config::TopicMap::views`]).
    View(usize),
}

/// State streams in order: 0 head pose, then the optional ones that the topic map names, then one per numeric
/// topic.
pub(crate) struct Streams {
    pub joints: Option<usize>,
    pub links: Option<usize>,
    pub command: Option<usize>,
    /// The stream of each numeric topic, in the topic map's order.
    pub numeric: Vec<usize>,
    pub count: usize,
    /// Further cameras joined to the frames.
    pub views: usize,
}

impl Streams {
    #[must_use]
    pub fn new(cfg: &ConvertConfig) -> Streams {
        let mut count = 1;
        let mut next = |on: bool| {
            on.then(|| {
                count += 1;
                count - 1
            })
        };
        let joints = next(cfg.topics.joint_states.is_some());
        let links = next(cfg.topics.link_poses.is_some());
        let command = next(cfg.topics.command.is_some());
        let numeric = cfg
            .topics
            .numeric
            .iter()
            .filter_map(|_| next(true))
            .collect();
        Streams {
            joints,
            links,
            command,
            numeric,
            count,
            views: cfg.topics.views().count(),
        }
    }
}

/// The topics a conversion reads: (topic, role, role name for errors).
#[must_use]
pub(crate) fn wanted_topics<'a>(
    cfg: &'a ConvertConfig,
    streams: &Streams,
) -> Vec<(&'a str, Role, &'static str)> {
    let mut w = vec![
        (cfg.topics.image.as_str(), Role::Image, "image"),
        (cfg.topics.pose.as_str(), Role::State(0), "pose"),
    ];
    if let (Some(t), Some(i)) = (&cfg.topics.joint_states, streams.joints) {
        w.push((t.as_str(), Role::State(i), "joint states"));
    }
    if let (Some(t), Some(i)) = (&cfg.topics.link_poses, streams.links) {
        w.push((t.as_str(), Role::State(i), "link poses"));
    }
    if let (Some(t), Some(i)) = (&cfg.topics.command, streams.command) {
        w.push((t.as_str(), Role::State(i), "command"));
    }
    for (t, &i) in cfg.topics.numeric.iter().zip(&streams.numeric) {
        w.push((t.as_str(), Role::State(i), "numeric"));
    }
    for (k, c) in cfg.topics.views().enumerate() {
        w.push((c.topic.as_str(), Role::View(k), "camera"));
    }
    w
}

/// The cameras of a recording of ours with several (`snakefarm generate` with `[[cameras]]`): the camera
/// topics its summary lists (`/camera/image` and `/camera/<name>/image`), in name order; empty when it has one
/// camera, or no summary to tell.
#[must_use]
pub fn detect_cameras(path: &Path) -> Vec<super::topics::CameraTopic> {
    use crate::schema::topics::camera_of_topic;
    let Some(summary) = crate::recording::reader::McapFile::open(path)
        .and_then(|mut f| f.read_summary())
        .ok()
        .and_then(|s| s.summary)
    else {
        return Vec::new();
    };
    let mut cameras: Vec<super::topics::CameraTopic> = summary
        .channels
        .values()
        .filter_map(|c| {
            camera_of_topic(&c.topic).map(|name| super::topics::CameraTopic {
                name: name.to_owned(),
                topic: c.topic.clone(),
            })
        })
        .collect();
    cameras.sort_by(|a, b| a.name.cmp(&b.name));
    cameras.dedup();
    if cameras.len() < 2 {
        cameras.clear();
    }
    cameras
}

/// What identifies a channel across the files of a bag: its topic, schema and message encoding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ChannelKey {
    pub topic: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema_data: Vec<u8>,
    pub message_encoding: String,
}

/// A channel's decoders, one per role it feeds (none: a channel the conversion does not read).
pub(crate) struct ChannelDecoders {
    pub key: ChannelKey,
    pub roles: Vec<(Role, Decoder)>,
}

/// How one channel is decoded for one role.
pub(crate) enum Decoder {
    /// The image, pose, joints and command kinds (protobuf).
    Typed(ChannelDecoder),
    /// A `--numeric-topic` (protobuf or JSON).
    Numeric(NumericDecoder),
    /// The image, pose, link poses and joints kinds (ROS).
    Ros(Box<RosChannel>),
    /// A ROS `--numeric-topic`.
    RosNumeric(RosNumeric),
}

impl Decoder {
    /// Whether its messages carry a time of their own for `--time-source header_stamp`.
    #[must_use]
    pub(crate) fn has_stamp(&self) -> bool {
        match self {
            Decoder::Typed(_) | Decoder::Numeric(_) => false,
            Decoder::Ros(d) => d.has_stamp(),
            Decoder::RosNumeric(d) => d.has_stamp(),
        }
    }
}

/// What one message gave one role's decoder.
pub enum Decoded {
    Value {
        value: Value,
        /// The message's own time (ROS `header.stamp`), when it has one.
        stamp_ns: Option<u64>,
        /// A latched value (a static transform): it holds until a value that is not latched comes.
        latched: bool,
        /// A numeric topic's element names, with its first message.
        first_names: Option<Vec<String>>,
    },
    /// Nothing for this role (another child frame, a joint not seen yet).
    Nothing,
    /// A message that does not decode: skipped and counted by the caller.
    Undecodable(ConvertError),
}

impl Decoder {
    /// Decodes one message; errors other than an undecodable payload stop the input.
    pub fn decode(
        &mut self,
        path: &Path,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<Decoded, ConvertError> {
        let value = |value, stamp_ns, latched, first_names| Decoded::Value {
            value,
            stamp_ns,
            latched,
            first_names,
        };
        Ok(match self {
            Decoder::Typed(d) => match d.decode(path, log_time_ns, data) {
                Ok(Some(v)) => value(v, None, false, None),
                Ok(None) => Decoded::Nothing,
                Err(err @ ConvertError::Decode { .. }) => Decoded::Undecodable(err),
                Err(err) => return Err(err),
            },
            Decoder::Numeric(d) => match d.decode(path, log_time_ns, data) {
                Ok((values, first)) => {
                    let names = first.then(|| d.names().unwrap_or_default().to_vec());
                    value(Value::Numeric(values), None, false, names)
                }
                Err(err @ (ConvertError::Decode { .. } | ConvertError::DecodeJson { .. })) => {
                    Decoded::Undecodable(err)
                }
                Err(err) => return Err(err),
            },
            Decoder::Ros(d) => match d.decode(path, log_time_ns, data) {
                Ok(Some(r)) => value(r.value, r.stamp_ns, d.latched(), None),
                Ok(None) => Decoded::Nothing,
                Err(err @ ConvertError::DecodeRos { .. }) => Decoded::Undecodable(err),
                Err(err) => return Err(err),
            },
            Decoder::RosNumeric(d) => match d.decode(path, log_time_ns, data) {
                Ok((values, first, stamp)) => {
                    let names = first.then(|| d.names().unwrap_or_default().to_vec());
                    value(Value::Numeric(values), stamp, false, names)
                }
                Err(err @ ConvertError::DecodeRos { .. }) => Decoded::Undecodable(err),
                Err(err) => return Err(err),
            },
        })
    }
}

/// The decoders of a newly announced channel: one per role that names its topic (a pose topic may also
/// be a numeric topic), and the latched pose decoder of the `tf_static` beside a `/tf` pose topic.
pub(crate) fn decoders_for(
    cfg: &ConvertConfig,
    streams: &Streams,
    wanted: &[(&str, Role, &'static str)],
    path: &Path,
    key: &ChannelKey,
) -> Result<Vec<(Role, Decoder)>, ConvertError> {
    let topic = key.topic.as_str();
    let (sname, sencoding, menc) = (
        key.schema_name.as_str(),
        key.schema_encoding.as_str(),
        key.message_encoding.as_str(),
    );
    let is_ros = crate::ros::is_ros_schema(sencoding);
    let header_stamp = cfg.time_source == TimeSource::HeaderStamp;
    let mut roles = Vec::new();
    let mut codec = None;
    let mut ros_codec = || -> Result<crate::ros::Codec, ConvertError> {
        if codec.is_none() {
            codec = Some(rosdecode::codec(
                path,
                topic,
                sname,
                sencoding,
                menc,
                &key.schema_data,
            )?);
        }
        Ok(codec.clone().expect("invariant: set above"))
    };
    for &(_, role, role_name) in wanted.iter().filter(|(t, _, _)| *t == topic) {
        let numeric = matches!(role, Role::State(i) if streams.numeric.contains(&i));
        let joints = matches!(role, Role::State(i) if Some(i) == streams.joints);
        // A command that is not our gait command (a ROS Twist, any protobuf or JSON message) is taken as a
        // numeric topic: its numeric fields in schema order become `action`, their paths its names.
        let command = matches!(role, Role::State(i) if Some(i) == streams.command);
        let by_field = numeric
            || (command && (is_ros || Kind::from_schema_name(sname) != Some(Kind::GaitCommand)));
        let decoder = if is_ros {
            if by_field {
                Decoder::RosNumeric(RosNumeric::new(path, topic, ros_codec()?)?)
            } else {
                let ros_role = match role {
                    Role::Image | Role::View(_) => RosRole::Image,
                    Role::State(0) => RosRole::Pose,
                    Role::State(i) if Some(i) == streams.links => RosRole::LinkPoses,
                    Role::State(_) => RosRole::Joints,
                };
                let child = (role == Role::State(0))
                    .then(|| cfg.topics.pose_child_frame.clone())
                    .flatten();
                Decoder::Ros(Box::new(RosChannel::new(
                    path,
                    topic,
                    ros_role,
                    ros_codec()?,
                    child,
                    &cfg.topics.joint_names,
                )?))
            }
        } else if by_field {
            Decoder::Numeric(NumericDecoder::new(
                path,
                topic,
                sname,
                sencoding,
                menc,
                &key.schema_data,
            )?)
        } else {
            let unsupported = |role_name| ConvertError::UnsupportedSchema {
                path: path.to_owned(),
                topic: topic.to_owned(),
                schema: sname.to_owned(),
                encoding: format!("{sencoding}/{menc}"),
                role: role_name,
            };
            let kind = Kind::from_schema_name(sname).ok_or_else(|| unsupported(role_name))?;
            let fits = match role {
                Role::Image | Role::View(_) => kind.is_image(),
                Role::State(0) => kind.is_pose(),
                Role::State(i) if Some(i) == streams.links => kind == Kind::PosesInFrame,
                Role::State(_) if joints => kind == Kind::JointStates,
                Role::State(_) => kind == Kind::GaitCommand,
            };
            if !fits || sencoding != "protobuf" || menc != "protobuf" {
                return Err(unsupported(role_name));
            }
            if joints && !cfg.topics.joint_names.is_empty() {
                return Err(unsupported(
                    "joint states by name (--joint-names takes sensor_msgs/JointState)",
                ));
            }
            let child = if role == Role::State(0) {
                cfg.topics.pose_child_frame.clone()
            } else {
                None
            };
            Decoder::Typed(ChannelDecoder::new(
                path,
                topic,
                kind,
                sname,
                &key.schema_data,
                child,
            )?)
        };
        if header_stamp && !decoder.has_stamp() {
            tracing::warn!(
                path = %path.display(),
                topic,
                "--time-source header_stamp: {} messages have no header.stamp, their log time is used",
                if is_ros { sname } else { "these" }
            );
        }
        roles.push((role, decoder));
    }
    // `/tf_static` beside a `/tf` pose topic: its transforms to the child frame hold until `/tf` has one.
    let wanted_already = wanted.iter().any(|(t, _, _)| *t == topic);
    if !wanted_already
        && is_ros
        && rosdecode::static_sibling(&cfg.topics.pose).as_deref() == Some(topic)
        && let Ok(codec) = ros_codec()
        && let Ok(d) = RosChannel::new(
            path,
            topic,
            RosRole::Pose,
            codec,
            cfg.topics.pose_child_frame.clone(),
            &[],
        )
        && d.latched()
    {
        roles.push((Role::State(0), Decoder::Ros(Box::new(d))));
    }
    Ok(roles)
}
