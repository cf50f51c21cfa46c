//! Convert, stages 1–3 of one input file: MCAP records → decoded channel values → joined rows, handed on in
//! batches (the reading side of [`super::worker::convert_file`]; it may run on its own thread).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use super::config::{ConvertConfig, DEFAULT_FPS};
use super::decode::{Decoded, ImageData};
use super::error::{ConvertError, io_err};
use super::join::{JoinedFrame, Joiner, join_config};
use super::roles::{
    ChannelDecoders, ChannelKey, Decoded as Decoded_, Decoder, Role, Streams, decoders_for,
};
use super::source::{Flow, SourceEnd, SourceRecord, read_mcap};
use super::stamp::Reorder;
use super::timing::{Stage, Timer};
use super::topics::TimeSource;
use crate::layout::episodes::DrawnValue;
use crate::layout::manifest::{Damage, JoinCounts};
use crate::recording::rosbag2;
use crate::schema::topics::{EPISODE_METADATA_NAME, metadata_keys};

/// Joined rows per message of the reading side, at most.
pub(crate) const ROWS_PER_MESSAGE: usize = 256;
/// Image bytes per message of the reading side, at most about: large camera frames (a 320×240 rgb8 frame is
/// 230 kB) are handed on in messages of fewer rows, so that what is in flight stays a few tens of megabytes
/// whatever the image size (message boundaries do not change what is written).
pub(crate) const BATCH_IMAGE_BYTES: usize = 8 << 20;

/// What the reading side hands on, in order.
pub(crate) enum Msg {
    /// Sent once, before the first rows: what the file's metadata says.
    Start {
        fps: u32,
        uid_base: String,
        seed: Option<u64>,
        /// The values `generate` drew for the episode (the metadata's `rand.*` keys, typed).
        drawn: Drawn,
    },
    /// The element names of state stream `stream` (a numeric topic, or a command that is not a
    /// `snakefarm.GaitCommand`), fixed by its first message (sent before any row that holds a value of it).
    StreamNames { stream: usize, names: Vec<String> },
    /// Joined rows in slot order.
    Rows(Vec<JoinedFrame<ImageData>>),
}

/// How reading ended.
#[derive(Debug)]
pub(crate) struct ReadEnd {
    pub fps: u32,
    pub counts: JoinCounts,
    /// Per state topic: the dropped (`no_state`) frames at which it had no value in tolerance.
    pub no_state_by_topic: BTreeMap<String, u64>,
    pub damage: Option<Damage>,
}

/// The MCAP files of one input recording: the file itself, or a rosbag2 bag directory's files in the order
/// its `metadata.yaml` lists them.
pub(crate) fn input_files(path: &Path) -> Result<Vec<std::path::PathBuf>, ConvertError> {
    if path.is_dir() {
        rosbag2::bag_files(path).map_err(|source| ConvertError::Bag {
            path: path.to_owned(),
            source,
        })
    } else {
        Ok(vec![path.to_owned()])
    }
}

/// The bytes of one input recording (all its files).
pub(crate) fn input_bytes(path: &Path) -> Result<u64, ConvertError> {
    input_files(path)?.iter().try_fold(0, |sum, f| {
        Ok(sum + fs_err::metadata(f).map_err(io_err(f))?.len())
    })
}

/// Reads the recording `path` (an MCAP file, or a rosbag2 bag directory whose files are read one after the
/// other as one recording), joins its frames and hands [`Msg`]s to `emit`; errors of `emit` stop reading.
/// With `pool`, chunks are decompressed on it ahead of the join (see [`read_mcap`]).
pub(crate) fn read_rows(
    cfg: &ConvertConfig,
    path: &Path,
    pool: Option<&rayon::Scope<'_>>,
    streams: &Streams,
    wanted: &[(&str, Role, &'static str)],
    emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
) -> Result<ReadEnd, ConvertError> {
    let files = input_files(path)?;
    let mut reader = RowReader::new(cfg, path, streams, wanted, None);
    reader.multi_file = files.len() > 1;
    for file in &files {
        reader.next_file(file);
        let end = read_mcap(file, pool, |rec| {
            reader.record(rec, emit)?;
            Ok(Flow::Continue)
        })?;
        reader.note_end(end);
    }
    reader.finish(SourceEnd::Stopped, emit)
}

/// What a join of part of a recording takes from the start of the file: the [`Msg::Start`] values and the
/// log time of the first camera frame (the grid's origin).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Prime {
    pub fps: u32,
    pub uid_base: String,
    pub seed: Option<u64>,
    pub drawn: Drawn,
    pub t0_ns: u64,
}

/// The drawn values of an episode, by key.
pub type Drawn = BTreeMap<String, DrawnValue>;

/// The `rand.*` entries of an episode's metadata, typed by the key table of [`crate::schema::drawn`] (a key
/// it does not know is kept as text); a value that is not of its key's type is an error naming the file.
pub fn drawn_values(
    path: &Path,
    metadata: &BTreeMap<String, String>,
) -> Result<Drawn, ConvertError> {
    use crate::schema::drawn::{self, ValueType};
    let mut out = Drawn::new();
    for (key, text) in metadata.range(drawn::PREFIX.to_owned()..) {
        if !key.starts_with(drawn::PREFIX) {
            break;
        }
        let ty = drawn::value_type(key);
        let bad = |expected: &'static str| ConvertError::BadDrawnValue {
            path: path.to_owned(),
            key: key.clone(),
            value: text.clone(),
            expected,
        };
        let value = match ty {
            Some(ValueType::U64) => DrawnValue::U64(text.parse().map_err(|_| bad("a u64"))?),
            Some(ValueType::F64) => DrawnValue::F64(
                text.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| bad("a finite number"))?,
            ),
            Some(ValueType::Word) if !ValueType::Word.parses(text) => {
                return Err(bad("a lower-case word"));
            }
            Some(ValueType::Word) | None => DrawnValue::Text(text.clone()),
        };
        out.insert(key.clone(), value);
    }
    Ok(out)
}

/// The reading side of one recording as a state machine: records in, [`Msg`]s out (stages 2 and 3).
pub(crate) struct RowReader<'a> {
    cfg: &'a ConvertConfig,
    /// The recording (an MCAP file or a bag directory): names errors about it as a whole.
    input: &'a Path,
    /// The file being read.
    path: std::path::PathBuf,
    /// Whether the recording is several files (damage then names the file).
    multi_file: bool,
    streams: &'a Streams,
    wanted: &'a [(&'a str, Role, &'static str)],
    /// `Some`: a part of a recording, started with what the start of the file says.
    prime: Option<Prime>,
    /// Of the file being read.
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    /// Of the file being read: channel id → index into `decoders`.
    channels: HashMap<u16, usize>,
    /// The decoders of every channel seen, kept from file to file (a bag's files repeat their channels).
    decoders: Vec<ChannelDecoders>,
    /// `--time-source header_stamp`: values wait here to be joined in the order of their stamps.
    reorder: Option<Reorder>,
    /// Per state stream: the latest latched value (a TFMessage on `tf_static`), and whether a value that is
    /// not latched has come (from then on the latched one is not used).
    latched: Vec<Option<Vec<f32>>>,
    dynamic: Vec<bool>,
    damage: Option<Damage>,
    topics_present: BTreeSet<String>,
    metadata: BTreeMap<String, String>,
    joiner: Option<Joiner<ImageData>>,
    fps: u32,
    batch: Vec<JoinedFrame<ImageData>>,
    /// Image bytes of `batch`.
    batch_bytes: usize,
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
            input: path,
            path: path.to_owned(),
            multi_file: false,
            streams,
            wanted,
            prime,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            decoders: Vec::new(),
            reorder: (cfg.time_source == TimeSource::HeaderStamp).then(Reorder::default),
            latched: vec![None; streams.count],
            dynamic: vec![false; streams.count],
            damage: None,
            topics_present: BTreeSet::new(),
            metadata: BTreeMap::new(),
            joiner: None,
            fps: cfg.fps.unwrap_or(DEFAULT_FPS),
            batch: Vec::with_capacity(ROWS_PER_MESSAGE),
            batch_bytes: 0,
            // A bag directory's whole name (rosbag2 names them `rosbag2_2024_01_31-12_00_00`), a file's stem.
            stem: if path.is_dir() {
                path.file_name()
            } else {
                path.file_stem()
            }
            .map_or_else(
                || "episode".to_owned(),
                |s| s.to_string_lossy().into_owned(),
            ),
            undecodable: 0,
            first_undecodable: None,
        }
    }

    /// Starts reading the next file of the recording (its schema and channel ids are its own).
    pub(crate) fn next_file(&mut self, path: &Path) {
        path.clone_into(&mut self.path);
        self.schemas.clear();
        self.channels.clear();
    }

    /// Notes how reading one file ended (its damage, read past).
    pub(crate) fn note_end(&mut self, end: SourceEnd) {
        let SourceEnd::Damaged { salvage } = end else {
            return;
        };
        let file = self.multi_file.then(|| {
            self.path
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        });
        let named = |detail: &str| match &file {
            Some(f) => format!("{f}: {detail}"),
            None => detail.to_owned(),
        };
        let first = salvage.spans.first();
        let error = named(&first.map_or_else(
            || {
                format!(
                    "the statistics list {} messages more than the file holds",
                    salvage.messages_unaccounted
                )
            },
            |s| s.detail.clone(),
        ));
        tracing::warn!(
            path = %self.path.display(),
            offset = first.map_or(0, |s| s.start),
            spans = salvage.spans.len(),
            messages_dropped = salvage.messages_dropped + salvage.messages_unaccounted,
            "damaged input: read past the damage, {error}"
        );
        let d = self.damage.get_or_insert_with(|| Damage {
            offset: first.map_or(0, |s| s.start),
            error,
            spans: Vec::new(),
            messages_dropped: 0,
            messages_unaccounted: 0,
            messages_undecodable: 0,
        });
        d.spans.extend(
            salvage
                .spans
                .iter()
                .map(|span| crate::layout::manifest::DamagedSpan {
                    start: span.start,
                    end: span.end,
                    kind: span.kind.name().to_owned(),
                    detail: named(&span.detail),
                    messages_dropped: span.messages_dropped,
                    messages_kept: span.messages_kept,
                    lost_data: span.dropped_anything(),
                }),
        );
        d.messages_dropped += salvage.messages_dropped;
        d.messages_unaccounted += salvage.messages_unaccounted;
    }

    /// The join, once the first message of a wanted channel created it.
    #[must_use]
    pub(crate) fn joiner(&self) -> Option<&Joiner<ImageData>> {
        self.joiner.as_ref()
    }

    /// The join, once created.
    pub(crate) fn joiner_mut(&mut self) -> Option<&mut Joiner<ImageData>> {
        self.joiner.as_mut()
    }

    /// The drawn values: the prime's, or those of the file's metadata.
    fn drawn(&self) -> Result<Drawn, ConvertError> {
        match &self.prime {
            Some(p) => Ok(p.drawn.clone()),
            None => drawn_values(self.input, &self.metadata),
        }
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
        self.batch_bytes = 0;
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
        let (cfg, streams) = (self.cfg, self.streams);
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
                if self.channels.contains_key(&id) {
                    return Ok(());
                }
                let (sname, sencoding, sdata) =
                    self.schemas.get(&schema_id).cloned().unwrap_or_default();
                let key = ChannelKey {
                    topic: topic.to_owned(),
                    schema_name: sname,
                    schema_encoding: sencoding,
                    schema_data: sdata,
                    message_encoding: message_encoding.to_owned(),
                };
                // The same channel in a later file of a bag: the same decoders (numeric names stay fixed).
                if let Some(i) = self.decoders.iter().position(|d| d.key == key) {
                    self.channels.insert(id, i);
                    return Ok(());
                }
                let roles = decoders_for(self.cfg, self.streams, self.wanted, &self.path, &key)?;
                self.channels.insert(id, self.decoders.len());
                self.decoders.push(ChannelDecoders { key, roles });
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
                let Some(&ci) = self.channels.get(&channel_id) else {
                    return Ok(());
                };
                if self.decoders[ci].roles.is_empty() {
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
                        drawn: self.drawn()?,
                    })?;
                    let join = join_config(cfg, self.fps);
                    self.joiner = Some(
                        match &self.prime {
                            Some(p) => Joiner::with_origin(join, streams.count, p.t0_ns),
                            None => Joiner::new(join, streams.count),
                        }
                        .with_views(streams.views),
                    );
                }
                let j = self
                    .joiner
                    .as_mut()
                    .expect("invariant: created at the first message");
                let path = self.path.as_path();
                for (role, decoder) in &mut self.decoders[ci].roles {
                    let decode_timer = Timer::start(Stage::Decode);
                    let (value, stamp_ns, latched) =
                        match decoder.decode(path, log_time_ns, data)? {
                            Decoded_::Nothing => continue,
                            // A message that does not decode (damage the chunk's checks did not catch, or a
                            // writer's bug) is skipped and counted as dropped: the frames around it are trusted.
                            Decoded_::Undecodable(err) => {
                                self.undecodable += 1;
                                self.first_undecodable
                                    .get_or_insert_with(|| anyhow_like(&err));
                                continue;
                            }
                            Decoded_::Value {
                                value,
                                stamp_ns,
                                latched,
                                first_names,
                            } => {
                                if let (Some(names), Role::State(stream)) = (first_names, *role) {
                                    emit(Msg::StreamNames { stream, names })?;
                                }
                                (value, stamp_ns, latched)
                            }
                        };
                    drop(decode_timer);
                    let join_timer = Timer::start(Stage::Join);
                    if latched {
                        if let Role::State(i) = *role {
                            self.latched[i] = state_values(i, value);
                        }
                        continue;
                    }
                    match &mut self.reorder {
                        None => deliver(
                            j,
                            &self.latched,
                            &mut self.dynamic,
                            *role,
                            log_time_ns,
                            value,
                        ),
                        Some(reorder) => {
                            reorder.push(
                                stamp_ns.unwrap_or(log_time_ns),
                                log_time_ns,
                                *role,
                                value,
                            );
                            while let Some(h) = reorder.pop_ready() {
                                deliver(
                                    j,
                                    &self.latched,
                                    &mut self.dynamic,
                                    h.role,
                                    h.time_ns,
                                    h.value,
                                );
                            }
                        }
                    }
                    for row in j.drain() {
                        self.batch_bytes += row.image.len_bytes()
                            + row.views.iter().map(ImageData::len_bytes).sum::<usize>();
                        self.batch.push(row);
                    }
                    drop(join_timer);
                }
                if self.batch.len() >= ROWS_PER_MESSAGE || self.batch_bytes >= BATCH_IMAGE_BYTES {
                    self.flush(emit)?;
                }
            }
        }
        Ok(())
    }

    /// The end of the recording (or of the part read; `end`: how its last file ended): the rows still held
    /// are resolved and handed on.
    pub fn finish(
        mut self,
        end: SourceEnd,
        emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
    ) -> Result<ReadEnd, ConvertError> {
        self.note_end(end);
        let input = self.input;
        let mut damage = self.damage.take();
        if damage.is_some() && self.joiner.is_none() {
            // Nothing of it could be converted: reported and skipped, not the end of the run.
            self.flush(emit)?;
            return Ok(self.end(damage));
        }
        if self.undecodable > 0 {
            let error = self.first_undecodable.take().unwrap_or_default();
            tracing::warn!(
                path = %input.display(),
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
        check_topics(input, self.wanted, &self.decoders, &self.topics_present)?;
        for d in &self.decoders {
            for (_, decoder) in &d.roles {
                if let Decoder::Ros(r) = decoder
                    && let Some((joint, present)) = r.missing_joints()
                {
                    return Err(ConvertError::MissingJoint {
                        path: input.to_owned(),
                        topic: d.key.topic.clone(),
                        joint,
                        present,
                    });
                }
            }
        }
        if let Some(j) = &mut self.joiner {
            if let Some(reorder) = &mut self.reorder {
                while let Some(h) = reorder.pop() {
                    deliver(
                        j,
                        &self.latched,
                        &mut self.dynamic,
                        h.role,
                        h.time_ns,
                        h.value,
                    );
                }
            }
            j.finish();
            self.batch.extend(j.drain());
        }
        self.flush(emit)?;
        Ok(self.end(damage))
    }

    /// Stops at a seam with a later part of the file: the rows handed on so far are this part's; the join is
    /// not finished (the later part's join goes on from the same state).
    pub(crate) fn stop_at_seam(
        mut self,
        emit: &mut dyn FnMut(Msg) -> Result<(), ConvertError>,
    ) -> Result<ReadEnd, ConvertError> {
        check_topics(
            self.input,
            self.wanted,
            &self.decoders,
            &self.topics_present,
        )?;
        self.flush(emit)?;
        Ok(self.end(None))
    }

    fn end(&self, damage: Option<Damage>) -> ReadEnd {
        let mut counts = JoinCounts::default();
        let mut no_state_by_topic = BTreeMap::new();
        if let Some(j) = &self.joiner {
            counts = j.counts;
            for &(topic, role, _) in self.wanted {
                let stream = match role {
                    Role::State(i) => i,
                    Role::View(k) => self.streams.count + k,
                    Role::Image => continue,
                };
                if let Some(&n) = j.no_state_by_stream().get(stream)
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

/// A decoded value as the state vector of stream `stream` (0: the head pose x, y, yaw).
fn state_values(stream: usize, value: Decoded) -> Option<Vec<f32>> {
    match (stream, value) {
        (0, Decoded::Poses(p)) => {
            let h = p.first().copied().unwrap_or_default();
            Some(vec![h.x_m as f32, h.y_m as f32, h.yaw_rad as f32])
        }
        (_, Decoded::Poses(p)) => Some(
            p.iter()
                .flat_map(|q| [q.x_m as f32, q.y_m as f32, q.yaw_rad as f32])
                .collect(),
        ),
        (_, Decoded::Joints(v) | Decoded::Command(v) | Decoded::Numeric(v)) => Some(v),
        (_, Decoded::Image(_)) => None,
    }
}

/// One decoded value at time `t` into the join. A frame first renews the latched values of the streams that
/// have had no other value (a static transform holds for every frame).
fn deliver(
    j: &mut Joiner<ImageData>,
    latched: &[Option<Vec<f32>>],
    dynamic: &mut [bool],
    role: Role,
    t: u64,
    value: Decoded,
) {
    match (role, value) {
        (Role::Image, Decoded::Image(img)) => {
            for (i, v) in latched.iter().enumerate() {
                if let Some(v) = v
                    && !dynamic[i]
                {
                    j.push_state(i, t, v.clone());
                }
            }
            j.push_frame(t, img);
        }
        (Role::State(i), value) => {
            if let Some(v) = state_values(i, value) {
                dynamic[i] = true;
                j.push_state(i, t, v);
            }
        }
        (Role::View(k), Decoded::Image(img)) => j.push_view(k, t, img),
        (Role::Image | Role::View(_), _) => {}
    }
}

fn check_topics(
    path: &Path,
    wanted: &[(&str, Role, &'static str)],
    decoders: &[ChannelDecoders],
    present: &BTreeSet<String>,
) -> Result<(), ConvertError> {
    for &(topic, role, role_name) in wanted {
        if !decoders
            .iter()
            .flat_map(|d| &d.roles)
            .any(|(r, _)| *r == role)
        {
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
