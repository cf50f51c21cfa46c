//! Convert, stages 1–3 of one input file: MCAP records → decoded channel values → joined rows, handed on in
//! batches (the reading side of [`super::worker::convert_file`]; it may run on its own thread).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use super::config::{ConvertConfig, DEFAULT_FPS};
use super::decode::{ChannelDecoder, Decoded, ImageData, Kind};
use super::error::ConvertError;
use super::join::{JoinedFrame, Joiner, join_config};
use super::numeric::NumericDecoder;
use super::profile::{Stage, Timer};
use super::source::{Flow, SourceEnd, SourceRecord, read_mcap};
use crate::layout::manifest::{Damage, JoinCounts};
use crate::schema::topics::{EPISODE_METADATA_NAME, metadata_keys};

/// Joined rows per message of the reading side.
pub const ROWS_PER_MESSAGE: usize = 256;

/// What the reading side hands on, in order.
pub enum Msg {
    /// Sent once, before the first rows: what the file's metadata says.
    Start {
        fps: u32,
        uid_base: String,
        seed: Option<u64>,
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
    let mut reader = RowReader::new(cfg, path, streams, wanted, None);
    let end = read_mcap(path, pool, |rec| {
        reader.record(rec, emit)?;
        Ok(Flow::Continue)
    })?;
    reader.finish(end, emit)
}

/// What a join of part of a recording takes from the start of the file: the [`Msg::Start`] values and the
/// log time of the first camera frame (the grid's origin).
#[derive(Debug, Clone, PartialEq)]
pub struct Prime {
    pub fps: u32,
    pub uid_base: String,
    pub seed: Option<u64>,
    pub t0_ns: u64,
}

/// The reading side of one file as a state machine: records in, [`Msg`]s out (stages 2 and 3).
pub struct RowReader<'a> {
    cfg: &'a ConvertConfig,
    path: &'a Path,
    streams: &'a Streams,
    wanted: &'a [(&'a str, Role, &'static str)],
    /// `Some`: a part of a recording, started with what the start of the file says.
    prime: Option<Prime>,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    // A channel may feed several roles (a pose topic that is also a numeric topic).
    roles: HashMap<u16, Vec<(Role, Decoder)>>,
    topics_present: BTreeSet<String>,
    metadata: BTreeMap<String, String>,
    joiner: Option<Joiner<ImageData>>,
    fps: u32,
    batch: Vec<JoinedFrame<ImageData>>,
    stem: String,
    /// Messages of a wanted channel that did not decode (skipped, counted as dropped), and the first error.
    undecodable: u64,
    first_undecodable: Option<String>,
}

impl<'a> RowReader<'a> {
    #[must_use]
    pub fn new(
        cfg: &'a ConvertConfig,
        path: &'a Path,
        streams: &'a Streams,
        wanted: &'a [(&'a str, Role, &'static str)],
        prime: Option<Prime>,
    ) -> RowReader<'a> {
        RowReader {
            cfg,
            path,
            streams,
            wanted,
            prime,
            schemas: HashMap::new(),
            roles: HashMap::new(),
            topics_present: BTreeSet::new(),
            metadata: BTreeMap::new(),
            joiner: None,
            fps: cfg.fps.unwrap_or(DEFAULT_FPS),
            batch: Vec::with_capacity(ROWS_PER_MESSAGE),
            stem: path.file_stem().map_or_else(
                || "episode".to_owned(),
                |s| s.to_string_lossy().into_owned(),
            ),
            undecodable: 0,
            first_undecodable: None,
        }
    }

    /// The join, once the first message of a wanted channel created it.
    #[must_use]
    pub fn joiner(&self) -> Option<&Joiner<ImageData>> {
        self.joiner.as_ref()
    }

    /// The join, once created.
    pub fn joiner_mut(&mut self) -> Option<&mut Joiner<ImageData>> {
        self.joiner.as_mut()
    }

    /// What this reader would prime a join of a later part of the file with, once it has seen the first
    /// camera frame.
    #[must_use]
    pub fn prime(&self) -> Option<Prime> {
        let t0_ns = self.joiner.as_ref()?.origin()?;
        let (uid_base, seed) = self.start_values();
        Some(Prime {
            fps: self.fps,
            uid_base,
            seed,
            t0_ns,
        })
    }

    fn start_values(&self) -> (String, Option<u64>) {
        if let Some(p) = &self.prime {
            return (p.uid_base.clone(), p.seed);
        }
        let uid_base = self
            .metadata
            .get(metadata_keys::EPISODE_UID)
            .or_else(|| self.metadata.get("episode_id"))
            .cloned()
            .unwrap_or_else(|| self.stem.clone());
        let seed = self
            .metadata
            .get(metadata_keys::EPISODE_SEED)
            .or_else(|| self.metadata.get("seed"))
            .and_then(|v| v.parse().ok());
        (uid_base, seed)
    }

    /// Hands on the joined rows not yet handed on.
    pub fn flush(
        &mut self,
        emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
    ) -> Result<(), ConvertError> {
        if self.batch.is_empty() {
            return Ok(());
        }
        emit(Msg::Rows(std::mem::replace(
            &mut self.batch,
            Vec::with_capacity(ROWS_PER_MESSAGE),
        )))
    }

    /// One record of the file, in file order.
    #[allow(clippy::too_many_lines)]
    pub fn record(
        &mut self,
        rec: SourceRecord<'_>,
        emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
    ) -> Result<(), ConvertError> {
        let (cfg, path, streams) = (self.cfg, self.path, self.streams);
        match rec {
            SourceRecord::Schema {
                id,
                name,
                encoding,
                data,
            } => {
                self.schemas
                    .insert(id, (name.to_owned(), encoding.to_owned(), data.to_vec()));
            }
            SourceRecord::Channel {
                id,
                schema_id,
                topic,
                message_encoding,
            } => {
                self.topics_present.insert(topic.to_owned());
                // A channel record may be repeated (in every chunk that uses it): its first one counts.
                if self.roles.contains_key(&id) {
                    return Ok(());
                }
                for &(_, role, role_name) in self.wanted.iter().filter(|(t, _, _)| *t == topic) {
                    let (sname, sencoding, sdata) =
                        self.schemas.get(&schema_id).cloned().unwrap_or_default();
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
                        self.roles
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
                    self.roles
                        .entry(id)
                        .or_default()
                        .push((role, Decoder::Typed(decoder)));
                }
            }
            SourceRecord::Metadata { name, entries } => {
                if name == EPISODE_METADATA_NAME || name == "episode" {
                    self.metadata
                        .extend(entries.iter().map(|(k, v)| (k.clone(), v.clone())));
                }
            }
            SourceRecord::Message {
                channel_id,
                log_time_ns,
                data,
            } => {
                if !self.roles.contains_key(&channel_id) {
                    return Ok(());
                }
                if self.joiner.is_none() {
                    if let Some(p) = &self.prime {
                        self.fps = p.fps;
                    } else if cfg.fps.is_none()
                        && let Some(f) = self
                            .metadata
                            .get(metadata_keys::FPS)
                            .and_then(|v| v.parse::<u32>().ok())
                    {
                        self.fps = f;
                    }
                    let (uid_base, seed) = self.start_values();
                    emit(Msg::Start {
                        fps: self.fps,
                        uid_base,
                        seed,
                    })?;
                    let join = join_config(cfg, self.fps);
                    self.joiner = Some(match &self.prime {
                        Some(p) => Joiner::with_origin(join, streams.count, p.t0_ns),
                        None => Joiner::new(join, streams.count),
                    });
                }
                let j = self
                    .joiner
                    .as_mut()
                    .expect("invariant: created at the first message");
                let decoders = self
                    .roles
                    .get_mut(&channel_id)
                    .expect("invariant: checked above");
                for (role, decoder) in decoders.iter_mut() {
                    let decode_timer = Timer::start(Stage::Decode);
                    // A message that does not decode (damage the chunk's checks did not catch, or a writer's
                    // bug) is skipped and counted as dropped: the frames around it are still trusted.
                    let mut skip = |err: ConvertError| {
                        self.undecodable += 1;
                        self.first_undecodable
                            .get_or_insert_with(|| anyhow_like(&err));
                    };
                    let value = match decoder {
                        Decoder::Typed(d) => match d.decode(path, log_time_ns, data) {
                            Ok(Some(value)) => value,
                            Ok(None) => continue,
                            Err(err @ ConvertError::Decode { .. }) => {
                                skip(err);
                                continue;
                            }
                            Err(err) => return Err(err),
                        },
                        Decoder::Numeric(d) => {
                            let (values, first) = match d.decode(path, log_time_ns, data) {
                                Ok(decoded) => decoded,
                                Err(
                                    err @ (ConvertError::Decode { .. }
                                    | ConvertError::DecodeJson { .. }),
                                ) => {
                                    skip(err);
                                    continue;
                                }
                                Err(err) => return Err(err),
                            };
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
                    self.batch.extend(j.drain());
                    drop(join_timer);
                }
                if self.batch.len() >= ROWS_PER_MESSAGE {
                    self.flush(emit)?;
                }
            }
        }
        Ok(())
    }

    /// The end of the file (or of the part read): the rows still held are resolved and handed on.
    pub fn finish(
        mut self,
        end: SourceEnd,
        emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
    ) -> Result<ReadEnd, ConvertError> {
        let path = self.path;
        let mut damage = match end {
            SourceEnd::Complete { .. } | SourceEnd::Stopped => None,
            SourceEnd::Damaged { salvage } => {
                let first = salvage.spans.first();
                let damage = Damage {
                    offset: first.map_or(0, |s| s.start),
                    error: first.map_or_else(
                        || {
                            format!(
                                "the statistics list {} messages more than the file holds",
                                salvage.messages_unaccounted
                            )
                        },
                        |s| s.detail.clone(),
                    ),
                    spans: salvage
                        .spans
                        .iter()
                        .map(|span| crate::layout::manifest::DamagedSpan {
                            start: span.start,
                            end: span.end,
                            kind: span.kind.name().to_owned(),
                            detail: span.detail.clone(),
                            messages_dropped: span.messages_dropped,
                            messages_kept: span.messages_kept,
                            lost_data: span.dropped_anything(),
                        })
                        .collect(),
                    messages_dropped: salvage.messages_dropped,
                    messages_unaccounted: salvage.messages_unaccounted,
                    messages_undecodable: 0,
                };
                tracing::warn!(
                    path = %path.display(),
                    offset = damage.offset,
                    spans = damage.spans.len(),
                    messages_dropped = damage.messages_dropped + damage.messages_unaccounted,
                    "damaged input: read past the damage, {}", damage.error
                );
                if self.joiner.is_none() {
                    // Nothing of it could be converted: reported and skipped, not the end of the run.
                    self.flush(emit)?;
                    return Ok(self.end(Some(damage)));
                }
                Some(damage)
            }
        };
        if self.undecodable > 0 {
            let error = self.first_undecodable.take().unwrap_or_default();
            tracing::warn!(
                path = %path.display(),
                messages = self.undecodable,
                "skipped messages that do not decode, the first: {error}"
            );
            let d = damage.get_or_insert_with(|| Damage {
                offset: 0,
                error,
                spans: Vec::new(),
                messages_dropped: 0,
                messages_unaccounted: 0,
                messages_undecodable: 0,
            });
            d.messages_undecodable = self.undecodable;
        }
        // Channels may be announced late (after other topics' first messages): check once the file is read.
        check_topics(path, self.wanted, &self.roles, &self.topics_present)?;
        if let Some(j) = &mut self.joiner {
            j.finish();
            self.batch.extend(j.drain());
        }
        self.flush(emit)?;
        Ok(self.end(damage))
    }

    /// Stops at a seam with a later part of the file: the rows handed on so far are this part's; the join is
    /// not finished (the later part's join goes on from the same state).
    pub fn stop_at_seam(
        mut self,
        emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
    ) -> Result<ReadEnd, ConvertError> {
        check_topics(self.path, self.wanted, &self.roles, &self.topics_present)?;
        self.flush(emit)?;
        Ok(self.end(None))
    }

    fn end(&self, damage: Option<Damage>) -> ReadEnd {
        let mut counts = JoinCounts::default();
        let mut no_state_by_topic = BTreeMap::new();
        if let Some(j) = &self.joiner {
            counts = j.counts;
            for &(topic, role, _) in self.wanted {
                if let Role::State(i) = role
                    && let Some(&n) = j.no_state_by_stream().get(i)
                    && n > 0
                {
                    no_state_by_topic.insert(topic.to_owned(), n);
                }
            }
        }
        ReadEnd {
            fps: self.fps,
            counts,
            no_state_by_topic,
            damage,
        }
    }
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

/// An error with its causes, as `{:#}` of an `anyhow::Error` prints them.
fn anyhow_like(err: &(dyn std::error::Error + 'static)) -> String {
    let mut text = err.to_string();
    let mut source = err.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
