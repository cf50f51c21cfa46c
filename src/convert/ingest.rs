//! Convert, stages 1–3 of one input file: MCAP records → decoded channel values → joined rows, handed on in
//! batches (the reading side of [`super::worker::convert_file`]; it may run on its own thread).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use super::config::{ConvertConfig, DEFAULT_FPS};
use super::decode::{ChannelDecoder, Decoded, ImageData, Kind};
use super::error::ConvertError;
use super::join::{JoinCounts, JoinedFrame, Joiner};
use super::numeric::NumericDecoder;
use super::profile::{Stage, Timer};
use super::source::{SourceEnd, SourceRecord, read_mcap};
use super::worker::{Damage, join_config};
use crate::schema::topics::{EPISODE_METADATA_NAME, metadata_keys};

/// Joined rows per message of the reading side.
pub const ROWS_PER_MESSAGE: usize = 256;

/// What the reading side hands on, in order.
pub enum Msg {
    /// Sent once, before the first rows: what the file's metadata says.
    Start {
        fps: u32,
        uid_base: String,
        seed: Option<i64>,
    },
    /// The element names of the `ordinal`-th numeric topic, fixed by its first message (sent before any row
    /// that holds a value of it).
    NumericNames { ordinal: usize, names: Vec<String> },
    /// Joined rows in slot order.
    Rows(Vec<JoinedFrame<ImageData>>),
}

/// How reading ended.
#[derive(Debug)]
pub struct ReadEnd {
    pub fps: u32,
    pub counts: JoinCounts,
    /// Per state topic: the dropped (`no_state`) frames at which it had no value in tolerance.
    pub no_state_by_topic: BTreeMap<String, u64>,
    pub damage: Option<Damage>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Image,
    /// A state stream (index into the joiner's streams).
    State(usize),
}

/// State streams in order: 0 head pose, then the optional ones that the topic map names, then one per numeric
/// topic.
pub struct Streams {
    pub joints: Option<usize>,
    pub links: Option<usize>,
    pub command: Option<usize>,
    /// The stream of each numeric topic, in the topic map's order.
    pub numeric: Vec<usize>,
    pub count: usize,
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
        }
    }
}

/// The topics a conversion reads: (topic, role, role name for errors).
#[must_use]
pub fn wanted_topics<'a>(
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
    w
}

/// Reads `path`, joins its frames and hands [`Msg`]s to `emit`; errors of `emit` stop reading. With `pool`,
/// chunks are decompressed on it ahead of the join (see [`read_mcap`]).
pub fn read_rows(
    cfg: &ConvertConfig,
    path: &Path,
    pool: Option<&rayon::Scope<'_>>,
    streams: &Streams,
    wanted: &[(&str, Role, &'static str)],
    emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
) -> Result<ReadEnd, ConvertError> {
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    // A channel may feed several roles (a pose topic that is also a numeric topic).
    let mut roles: HashMap<u16, Vec<(Role, Decoder)>> = HashMap::new();
    let mut topics_present: BTreeSet<String> = BTreeSet::new();
    let mut metadata: BTreeMap<String, String> = BTreeMap::new();
    let mut joiner: Option<Joiner<ImageData>> = None;
    let mut fps = cfg.fps.unwrap_or(DEFAULT_FPS);
    let mut batch: Vec<JoinedFrame<ImageData>> = Vec::with_capacity(ROWS_PER_MESSAGE);
    let stem = path.file_stem().map_or_else(
        || "episode".to_owned(),
        |s| s.to_string_lossy().into_owned(),
    );

    let end = read_mcap(path, pool, |rec| {
        match rec {
            SourceRecord::Schema {
                id,
                name,
                encoding,
                data,
            } => {
                schemas.insert(id, (name.to_owned(), encoding.to_owned(), data.to_vec()));
            }
            SourceRecord::Channel {
                id,
                schema_id,
                topic,
                message_encoding,
            } => {
                topics_present.insert(topic.to_owned());
                for &(_, role, role_name) in wanted.iter().filter(|(t, _, _)| *t == topic) {
                    let (sname, sencoding, sdata) =
                        schemas.get(&schema_id).cloned().unwrap_or_default();
                    if let Role::State(i) = role
                        && streams.numeric.contains(&i)
                    {
                        let decoder = NumericDecoder::new(
                            path,
                            topic,
                            &sname,
                            &sencoding,
                            message_encoding,
                            &sdata,
                        )?;
                        roles
                            .entry(id)
                            .or_default()
                            .push((role, Decoder::Numeric(decoder)));
                        continue;
                    }
                    let unsupported = || ConvertError::UnsupportedSchema {
                        path: path.to_owned(),
                        topic: topic.to_owned(),
                        schema: sname.clone(),
                        encoding: format!("{sencoding}/{message_encoding}"),
                        role: role_name,
                    };
                    let kind = Kind::from_schema_name(&sname).ok_or_else(unsupported)?;
                    let fits = match role {
                        Role::Image => kind.is_image(),
                        Role::State(0) => kind.is_pose(),
                        Role::State(i) if Some(i) == streams.links => kind == Kind::PosesInFrame,
                        Role::State(i) if Some(i) == streams.joints => kind == Kind::JointStates,
                        Role::State(_) => kind == Kind::GaitCommand,
                    };
                    if !fits || sencoding != "protobuf" || message_encoding != "protobuf" {
                        return Err(unsupported());
                    }
                    let child = if role == Role::State(0) {
                        cfg.topics.pose_child_frame.clone()
                    } else {
                        None
                    };
                    let decoder = ChannelDecoder::new(path, topic, kind, &sname, &sdata, child)?;
                    roles
                        .entry(id)
                        .or_default()
                        .push((role, Decoder::Typed(decoder)));
                }
            }
            SourceRecord::Metadata { name, entries } => {
                if name == EPISODE_METADATA_NAME || name == "episode" {
                    metadata.extend(entries.iter().map(|(k, v)| (k.clone(), v.clone())));
                }
            }
            SourceRecord::Message {
                channel_id,
                log_time_ns,
                data,
            } => {
                let Some(decoders) = roles.get_mut(&channel_id) else {
                    return Ok(());
                };
                if joiner.is_none() {
                    if cfg.fps.is_none()
                        && let Some(f) = metadata
                            .get(metadata_keys::FPS)
                            .and_then(|v| v.parse::<u32>().ok())
                    {
                        fps = f;
                    }
                    let uid_base = metadata
                        .get(metadata_keys::EPISODE_UID)
                        .or_else(|| metadata.get("episode_id"))
                        .cloned()
                        .unwrap_or_else(|| stem.clone());
                    let seed = metadata
                        .get(metadata_keys::EPISODE_SEED)
                        .or_else(|| metadata.get("seed"))
                        .and_then(|v| v.parse().ok());
                    emit(Msg::Start {
                        fps,
                        uid_base,
                        seed,
                    })?;
                    joiner = Some(Joiner::new(join_config(cfg, fps), streams.count));
                }
                let j = joiner
                    .as_mut()
                    .expect("invariant: created at the first message");
                for (role, decoder) in decoders.iter_mut() {
                    let decode_timer = Timer::start(Stage::Decode);
                    let value = match decoder {
                        Decoder::Typed(d) => match d.decode(path, log_time_ns, data)? {
                            Some(value) => value,
                            None => continue,
                        },
                        Decoder::Numeric(d) => {
                            let (values, first) = d.decode(path, log_time_ns, data)?;
                            if first && let Role::State(i) = *role {
                                let ordinal =
                                    streams.numeric.iter().position(|&s| s == i).expect(
                                        "invariant: a numeric decoder has a numeric stream",
                                    );
                                let names = d.names().unwrap_or_default().to_vec();
                                emit(Msg::NumericNames { ordinal, names })?;
                            }
                            Decoded::Numeric(values)
                        }
                    };
                    drop(decode_timer);
                    let join_timer = Timer::start(Stage::Join);
                    push(j, *role, log_time_ns, value);
                    batch.extend(j.drain());
                    drop(join_timer);
                }
                if batch.len() >= ROWS_PER_MESSAGE {
                    emit(Msg::Rows(std::mem::replace(
                        &mut batch,
                        Vec::with_capacity(ROWS_PER_MESSAGE),
                    )))?;
                }
            }
        }
        Ok(())
    })?;

    let damage = match end {
        SourceEnd::Complete { .. } => None,
        SourceEnd::Damaged { offset, error } => {
            if joiner.is_none() {
                return Err(ConvertError::Unreadable {
                    path: path.to_owned(),
                    offset,
                    source: error,
                });
            }
            tracing::warn!(path = %path.display(), offset, %error, "damaged input: converted up to the damage");
            Some(Damage {
                offset,
                error: error.to_string(),
            })
        }
    };
    // Channels may be announced late (after other topics' first messages): check once the file is read.
    check_topics(path, wanted, &roles, &topics_present)?;
    let mut counts = JoinCounts::default();
    let mut no_state_by_topic = BTreeMap::new();
    if let Some(mut j) = joiner {
        j.finish();
        batch.extend(j.drain());
        counts = j.counts;
        for &(topic, role, _) in wanted {
            if let Role::State(i) = role
                && let Some(&n) = j.no_state_by_stream().get(i)
                && n > 0
            {
                no_state_by_topic.insert(topic.to_owned(), n);
            }
        }
    }
    if !batch.is_empty() {
        emit(Msg::Rows(batch))?;
    }
    Ok(ReadEnd {
        fps,
        counts,
        no_state_by_topic,
        damage,
    })
}

/// How one channel is decoded for one role.
enum Decoder {
    /// The image, pose, joints and command kinds.
    Typed(ChannelDecoder),
    /// A `--numeric-topic`.
    Numeric(NumericDecoder),
}

/// One decoded value into the join.
fn push(j: &mut Joiner<ImageData>, role: Role, log_time_ns: u64, value: Decoded) {
    match (role, value) {
        (Role::Image, Decoded::Image(img)) => j.push_frame(log_time_ns, img),
        (Role::State(0), Decoded::Poses(p)) => {
            let h = p.first().copied().unwrap_or_default();
            j.push_state(
                0,
                log_time_ns,
                vec![h.x_m as f32, h.y_m as f32, h.yaw_rad as f32],
            );
        }
        (Role::State(i), Decoded::Poses(p)) => {
            let flat = p
                .iter()
                .flat_map(|q| [q.x_m as f32, q.y_m as f32, q.yaw_rad as f32])
                .collect();
            j.push_state(i, log_time_ns, flat);
        }
        (Role::State(i), Decoded::Joints(v) | Decoded::Command(v) | Decoded::Numeric(v)) => {
            j.push_state(i, log_time_ns, v);
        }
        _ => {}
    }
}

fn check_topics(
    path: &Path,
    wanted: &[(&str, Role, &'static str)],
    roles: &HashMap<u16, Vec<(Role, Decoder)>>,
    present: &BTreeSet<String>,
) -> Result<(), ConvertError> {
    for &(topic, role, role_name) in wanted {
        if !roles.values().flatten().any(|(r, _)| *r == role) {
            return Err(ConvertError::MissingTopic {
                path: path.to_owned(),
                role: role_name,
                wanted: topic.to_owned(),
                present: if present.is_empty() {
                    "(none)".to_owned()
                } else {
                    present.iter().cloned().collect::<Vec<_>>().join(", ")
                },
            });
        }
    }
    Ok(())
}
