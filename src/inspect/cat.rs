//! Inspect, cat: one MCAP file → its messages as NDJSON, one line per message in file order, decoded through
//! the schema (protobuf via the embedded descriptor, ROS 2 CDR and ROS 1 through [`crate::ros`], JSON as is,
//! anything else as base64). Streams: memory is bounded by the largest chunk.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError};

use base64::Engine as _;
use mcap::read::ChannelAccumulator;
use mcap::records::Record;
use prost_reflect::{DynamicMessage, MessageDescriptor};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, ChunkWork, ChunkWorker, Damage, McapFile, ScanOptions,
    ScanVisitor,
};

use super::InspectError;
use super::decode::{DecodeError, Decoded, JSON, PROTOBUF, descriptor_of};
use super::protojson::{Plan, Scratch, push_u64};
use crate::ros;

/// Output formats of `cat`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CatFormat {
    /// One JSON object per line.
    #[default]
    Ndjson,
}

/// How `cat` runs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CatConfig {
    /// Only these topics (all when `None`).
    pub topics: Option<BTreeSet<String>>,
    /// Only messages with `log_time >= start_ns`.
    pub start_ns: Option<u64>,
    /// Only messages with `log_time < end_ns`.
    pub end_ns: Option<u64>,
    pub format: CatFormat,
    /// Read the file with `pread` rather than through a memory map (see
    /// [`McapFile::memory_mapped`]: a file another process shortens while it is mapped ends the reader
    /// with `SIGBUS`).
    #[serde(default)]
    pub no_mmap: bool,
}

/// What `cat` did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct CatSummary {
    pub messages_written: u64,
    /// Messages that could not be decoded and were written as base64 with a `decode_error`.
    pub decode_errors: u64,
    /// The channels of those messages, by channel id: how many, and the first one's error.
    pub decode_failures: BTreeMap<u16, ChannelFailure>,
    /// Messages skipped because their channel was unknown.
    pub messages_without_channel: u64,
    /// Damage met; reading stops at the first damage outside a chunk.
    pub damage: Vec<Damage>,
}

/// Messages of one channel that did not decode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChannelFailure {
    pub topic: String,
    pub messages: u64,
    /// Why the first of them (in file order) did not decode.
    pub first_error: String,
}

/// Notes a message of `view`'s channel that did not decode.
fn note_failure(failures: &mut BTreeMap<u16, ChannelFailure>, view: &ChannelView, error: String) {
    failures
        .entry(view.channel.id)
        .or_insert_with(|| ChannelFailure {
            topic: view.channel.topic.clone(),
            messages: 0,
            first_error: error,
        })
        .messages += 1;
}

/// Adds `part`'s failures (later in the file) to `all`'s.
fn merge_failures(
    all: &mut BTreeMap<u16, ChannelFailure>,
    part: &mut BTreeMap<u16, ChannelFailure>,
) {
    for (id, f) in std::mem::take(part) {
        all.entry(id)
            .and_modify(|a| a.messages += f.messages)
            .or_insert(f);
    }
}

/// One output line (the reference rendering; [`protojson`] writes the same bytes directly).
#[derive(Serialize)]
struct Line<'a> {
    topic: &'a str,
    log_time_ns: u64,
    publish_time_ns: u64,
    sequence: u32,
    channel_id: u16,
    schema: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    message: Option<Decoded>,
    #[serde(skip_serializing_if = "Option::is_none")]
    message_base64: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    decode_error: Option<String>,
}

/// How the messages of one schema are decoded: its descriptor (or why there is none) and the JSON plan.
struct Codec {
    descriptor: Result<MessageDescriptor, String>,
    plan: Option<Plan>,
}

impl Codec {
    fn new(schema: &mcap::Schema<'_>) -> Self {
        match descriptor_of(schema) {
            Ok(d) => Self {
                plan: Some(Plan::new(&d)),
                descriptor: Ok(d),
            },
            Err(e) => Self {
                descriptor: Err(e.to_string()),
                plan: None,
            },
        }
    }
}

/// What a line needs to know about its channel.
struct ChannelView {
    channel: Arc<mcap::Channel<'static>>,
    /// `{"topic":…,"log_time_ns":`
    head: Vec<u8>,
    /// `,"schema":…` (`null` without a schema).
    schema_json: Vec<u8>,
    /// For protobuf channels with a protobuf schema.
    codec: Option<Arc<Codec>>,
    /// For channels with a ROS schema: its codec, or why there is none (a wrong message encoding).
    ros: Option<Arc<Result<ros::Codec, String>>>,
    /// Whether the topic filter lets its messages through.
    selected: bool,
}

/// What rendering needs, shared with the pool: the filters, the channels seen so far, spare output buffers.
/// As the scan's [`ChunkWorker`], it renders whole chunks on the pool, in the task that decompressed them.
struct Renderer<'c> {
    config: &'c CatConfig,
    /// By channel id.
    views: Vec<Option<ChannelView>>,
    /// Buffers of chunks already written, for the next ones (memory already mapped).
    spare: Mutex<Vec<Rendered>>,
}

/// One chunk's lines, rendered on the pool.
#[derive(Default)]
struct Rendered {
    text: Vec<u8>,
    scratch: Scratch,
    messages: u64,
    decode_errors: u64,
    failures: BTreeMap<u16, ChannelFailure>,
}

/// Spare chunk buffers kept (about the chunks in flight).
const SPARE_RENDERED: usize = 16;

impl Renderer<'_> {
    fn view(&self, id: u16) -> Option<&ChannelView> {
        self.views.get(usize::from(id)).and_then(Option::as_ref)
    }

    /// Whether a message with `log_time` is inside the time filter.
    fn in_time(&self, log_time: u64) -> bool {
        !(self.config.start_ns.is_some_and(|s| log_time < s)
            || self.config.end_ns.is_some_and(|e| log_time >= e))
    }

    fn give_back(&self, rendered: Rendered) {
        let mut spare = self.spare.lock().unwrap_or_else(PoisonError::into_inner);
        if spare.len() < SPARE_RENDERED {
            spare.push(rendered);
        }
    }
}

impl ChunkWorker for Renderer<'_> {
    /// Renders a chunk of messages on known channels; anything else (a schema or channel record, a message
    /// on a channel not seen yet, damage) goes the ordinary way, on the calling thread.
    fn work(
        &self,
        _info: &ChunkInfo,
        items: &[ChunkItem<'_>],
        status: &ChunkStatus,
    ) -> Option<ChunkWork> {
        if *status != ChunkStatus::Ok {
            return None;
        }
        let mut r = self
            .spare
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop()
            .unwrap_or_default();
        if self.render_chunk(items, &mut r) {
            Some(Box::new(r))
        } else {
            self.give_back(r);
            None
        }
    }
}

impl Renderer<'_> {
    /// Renders `items` into `r`; `false` at the first record that is not a message on a known channel.
    fn render_chunk(&self, items: &[ChunkItem<'_>], r: &mut Rendered) -> bool {
        r.text.clear();
        r.messages = 0;
        r.decode_errors = 0;
        r.failures.clear();
        // About what the lines take (payload bytes as base64, a head per line): one allocation, not a
        // doubling series, for a buffer that is new.
        let payload: usize = items
            .iter()
            .map(|i| match &i.record {
                Record::Message { data, .. } => data.len(),
                _ => 0,
            })
            .sum();
        r.text.reserve(payload / 3 * 4 + items.len() * 192);
        for item in items {
            let Record::Message { header, data } = &item.record else {
                return false;
            };
            let Some(view) = self.view(header.channel_id) else {
                return false;
            };
            if view.selected && self.in_time(header.log_time) {
                if let Some(e) = render_line(&mut r.text, &mut r.scratch, view, header, data) {
                    r.decode_errors += 1;
                    note_failure(&mut r.failures, view, e);
                }
                r.messages += 1;
            }
        }
        true
    }
}

/// Messages rendered per parallel task.
const MESSAGES_PER_TASK: usize = 256;

/// Writes the messages of `path` selected by `config` to `out`.
///
/// Messages are decoded and formatted in parallel on the rayon pool, a chunk at a time, and written in file
/// order.
pub fn cat_file(
    path: &Path,
    config: &CatConfig,
    out: &mut impl Write,
) -> Result<CatSummary, InspectError> {
    cat_with(path, config, out, true)
}

/// [`cat_file`], with whole chunks rendered on the pool (`pooled`, what `cat` does) or every chunk handed to
/// the calling thread (the serial path; also what a chunk takes after an output error). Both give the same
/// bytes.
fn cat_with(
    path: &Path,
    config: &CatConfig,
    out: &mut impl Write,
    pooled: bool,
) -> Result<CatSummary, InspectError> {
    let mut file = McapFile::open(path)?.memory_mapped(!config.no_mmap);
    let mut cat = Cat::new(config, out, pooled);
    file.scan(
        ScanOptions {
            validate_crcs: true,
            resync: false,
            stop_at_data_end: true,
        },
        &mut cat,
    )?;
    if let Some(source) = cat.error.take() {
        return Err(InspectError::Output(source));
    }
    cat.out.flush().map_err(InspectError::Output)?;
    Ok(cat.summary)
}

struct Cat<'c, W> {
    /// Whether whole chunks are rendered by the scan's pool tasks ([`Renderer`] as its worker).
    pooled: bool,
    renderer: Renderer<'c>,
    out: &'c mut W,
    channels: ChannelAccumulator<'static>,
    codecs: HashMap<u16, Arc<Codec>>,
    /// ROS codecs by schema id and message encoding.
    ros_codecs: HashMap<(u16, String), Arc<Result<ros::Codec, String>>>,
    summary: CatSummary,
    error: Option<std::io::Error>,
    line: Vec<u8>,
    /// Output buffers of the parallel tasks, kept from one run to the next (memory already mapped).
    buffers: Vec<(Vec<u8>, Scratch)>,
}

/// Appends a line's fields up to `"message":`.
fn line_head(out: &mut Vec<u8>, view: &ChannelView, header: &mcap::records::MessageHeader) {
    out.extend_from_slice(&view.head);
    push_u64(out, header.log_time);
    out.extend_from_slice(b",\"publish_time_ns\":");
    push_u64(out, header.publish_time);
    out.extend_from_slice(b",\"sequence\":");
    push_u64(out, u64::from(header.sequence));
    out.extend_from_slice(b",\"channel_id\":");
    push_u64(out, u64::from(header.channel_id));
    out.extend_from_slice(&view.schema_json);
    out.extend_from_slice(b",\"message\":");
}

/// Appends one NDJSON line for a message; returns why it could not be decoded, if it could not.
fn render_line(
    out: &mut Vec<u8>,
    scratch: &mut Scratch,
    view: &ChannelView,
    header: &mcap::records::MessageHeader,
    data: &[u8],
) -> Option<String> {
    if let Some(ros) = &view.ros {
        let error = match &**ros {
            Ok(codec) => {
                let start = out.len();
                line_head(out, view, header);
                match codec.write_json(data, out) {
                    Ok(()) => {
                        out.extend_from_slice(b"}\n");
                        return None;
                    }
                    Err(e) => {
                        out.truncate(start);
                        format!("message does not decode as {}: {e}", schema_name(view))
                    }
                }
            }
            Err(e) => e.clone(),
        };
        return render_reference(out, view, header, data, Some(error));
    }
    if let Some(plan) = view.codec.as_ref().and_then(|c| c.plan.as_ref()) {
        let start = out.len();
        line_head(out, view, header);
        if plan.write_json_with(data, out, scratch) {
            out.extend_from_slice(b"}\n");
            return None;
        }
        out.truncate(start);
    }
    render_reference(out, view, header, data, None)
}

fn schema_name(view: &ChannelView) -> &str {
    view.channel
        .schema
        .as_deref()
        .map_or("", |s| s.name.as_str())
}

/// The reference rendering: prost-reflect's `DynamicMessage` (or `serde_json::Value`) through serde; with
/// `failure` (a ROS message that did not decode), the raw bytes and why.
fn render_reference(
    out: &mut Vec<u8>,
    view: &ChannelView,
    header: &mcap::records::MessageHeader,
    data: &[u8],
    failure: Option<String>,
) -> Option<String> {
    let channel = &view.channel;
    let schema = channel.schema.as_deref();
    let decoded: Result<Option<Decoded>, String> = match failure {
        Some(e) => Err(e),
        None => match (&view.codec, channel.message_encoding.as_str()) {
            (Some(codec), _) => match &codec.descriptor {
                Err(e) => Err(e.clone()),
                Ok(d) => DynamicMessage::decode(d.clone(), data)
                    .map(|m| Some(Decoded::Protobuf(m)))
                    .map_err(|source| {
                        DecodeError::Protobuf {
                            name: schema.map_or_else(String::new, |s| s.name.clone()),
                            source,
                        }
                        .to_string()
                    }),
            },
            (None, JSON) => serde_json::from_slice(data)
                .map(|v| Some(Decoded::Json(v)))
                .map_err(|e| DecodeError::Json(e).to_string()),
            (None, _) => Ok(None),
        },
    };
    let (message, decode_error) = match decoded {
        Ok(m) => (m, None),
        Err(e) => (None, Some(e)),
    };
    let mut line = Line {
        topic: &channel.topic,
        log_time_ns: header.log_time,
        publish_time_ns: header.publish_time,
        sequence: header.sequence,
        channel_id: header.channel_id,
        schema: schema.map(|s| s.name.as_str()),
        message_base64: message
            .is_none()
            .then(|| base64::engine::general_purpose::STANDARD.encode(data)),
        message,
        decode_error,
    };
    let start = out.len();
    if let Err(e) = serde_json::to_writer(&mut *out, &line) {
        // A decoded message that has no JSON form (a timestamp out of range): raw bytes, and why.
        out.truncate(start);
        line.message = None;
        line.message_base64 = Some(base64::engine::general_purpose::STANDARD.encode(data));
        line.decode_error = Some(format!("message has no JSON form: {e}"));
        serde_json::to_writer(&mut *out, &line)
            .expect("invariant: a line without a message serializes");
    }
    out.push(b'\n');
    line.decode_error
}

impl<'c, W: Write> Cat<'c, W> {
    fn new(config: &'c CatConfig, out: &'c mut W, pooled: bool) -> Self {
        Self {
            pooled,
            renderer: Renderer {
                config,
                views: Vec::new(),
                spare: Mutex::new(Vec::new()),
            },
            out,
            channels: ChannelAccumulator::default(),
            codecs: HashMap::new(),
            ros_codecs: HashMap::new(),
            summary: CatSummary::default(),
            error: None,
            line: Vec::with_capacity(64 * 1024),
            buffers: Vec::new(),
        }
    }

    fn take(&mut self, record: &Record<'_>) {
        if self.error.is_some() {
            return;
        }
        match record {
            Record::Schema { header, data } => {
                // A conflicting or invalid schema is doctor's business; cat keeps the first definition.
                let _ = self.channels.add_schema_from_slice(header.clone(), data);
            }
            Record::Channel(c)
                if self.channels.add_channel(c.clone()).is_ok()
                    && self.renderer.view(c.id).is_none() =>
            {
                self.add_view(c.id);
            }
            Record::Message { header, data } if self.select(header) => {
                self.line.clear();
                let view = self
                    .renderer
                    .view(header.channel_id)
                    .expect("invariant: a selected message has a view");
                if let Some(e) =
                    render_line(&mut self.line, &mut Scratch::default(), view, header, data)
                {
                    self.summary.decode_errors += 1;
                    note_failure(&mut self.summary.decode_failures, view, e);
                }
                self.write_line_buffer(1);
            }
            _ => {}
        }
    }

    fn add_view(&mut self, id: u16) {
        let Some(channel) = self.channels.get(id) else {
            return;
        };
        let schema = channel.schema.as_deref();
        let codec = match schema {
            Some(s) if channel.message_encoding == PROTOBUF && s.encoding == PROTOBUF => Some(
                self.codecs
                    .entry(s.id)
                    .or_insert_with(|| Arc::new(Codec::new(s)))
                    .clone(),
            ),
            _ => None,
        };
        let ros = match schema {
            Some(s) if ros::is_ros_schema(&s.encoding) => Some(
                self.ros_codecs
                    .entry((s.id, channel.message_encoding.clone()))
                    .or_insert_with(|| {
                        Arc::new(
                            ros::Codec::new(
                                &s.name,
                                &s.encoding,
                                &s.data,
                                &channel.message_encoding,
                            )
                            .map_err(|e| format!("schema {} ({}): {e}", s.id, s.name)),
                        )
                    })
                    .clone(),
            ),
            _ => None,
        };
        let mut head = b"{\"topic\":".to_vec();
        serde_json::to_writer(&mut head, channel.topic.as_str())
            .expect("invariant: a str serializes");
        head.extend_from_slice(b",\"log_time_ns\":");
        let mut schema_json = b",\"schema\":".to_vec();
        serde_json::to_writer(&mut schema_json, &schema.map(|s| s.name.as_str()))
            .expect("invariant: a str serializes");
        let selected = self
            .renderer
            .config
            .topics
            .as_ref()
            .is_none_or(|topics| topics.contains(&channel.topic));
        let views = &mut self.renderer.views;
        let slot = usize::from(id);
        if views.len() <= slot {
            views.resize_with(slot + 1, || None);
        }
        views[slot] = Some(ChannelView {
            channel,
            head,
            schema_json,
            codec,
            ros,
            selected,
        });
    }

    /// The channel of a message `cat` prints, after the time, channel and topic filters.
    fn select(&mut self, header: &mcap::records::MessageHeader) -> bool {
        if !self.renderer.in_time(header.log_time) {
            return false;
        }
        let Some(view) = self.renderer.view(header.channel_id) else {
            self.summary.messages_without_channel += 1;
            return false;
        };
        view.selected
    }

    fn write_line_buffer(&mut self, lines: u64) {
        if let Err(e) = self.out.write_all(&self.line) {
            self.error = Some(e);
            return;
        }
        self.summary.messages_written += lines;
    }

    /// Renders the selected messages `run` (indexes into `items`) in parallel and writes them in order.
    fn flush_run(&mut self, items: &[ChunkItem], run: &[usize]) {
        if run.is_empty() || self.error.is_some() {
            return;
        }
        let renderer = &self.renderer;
        let render = |indexes: &[usize], (buf, scratch): &mut (Vec<u8>, Scratch)| {
            buf.clear();
            let mut failures = BTreeMap::new();
            for &i in indexes {
                if let Record::Message { header, data } = &items[i].record {
                    let view = renderer
                        .view(header.channel_id)
                        .expect("invariant: a selected message has a view");
                    if let Some(e) = render_line(buf, scratch, view, header, data) {
                        note_failure(&mut failures, view, e);
                    }
                }
            }
            failures
        };
        let tasks = run.len().div_ceil(MESSAGES_PER_TASK);
        if self.buffers.len() < tasks {
            self.buffers.resize_with(tasks, Default::default);
        }
        let buffers = &mut self.buffers[..tasks];
        let failed: Vec<BTreeMap<u16, ChannelFailure>> = if tasks == 1 {
            vec![render(run, &mut buffers[0])]
        } else {
            run.par_chunks(MESSAGES_PER_TASK)
                .zip(buffers.par_iter_mut())
                .map(|(indexes, buffer)| render(indexes, buffer))
                .collect()
        };
        for (i, (part, mut failed)) in run.chunks(MESSAGES_PER_TASK).zip(failed).enumerate() {
            self.summary.decode_errors += failed.values().map(|f| f.messages).sum::<u64>();
            merge_failures(&mut self.summary.decode_failures, &mut failed);
            if let Err(e) = self.out.write_all(&self.buffers[i].0) {
                self.error = Some(e);
                return;
            }
            self.summary.messages_written += part.len() as u64;
        }
    }
}

impl<W: Write> ScanVisitor for Cat<'_, W> {
    fn record(&mut self, _offset: u64, _len: u64, record: &Record<'_>) {
        self.take(record);
    }

    fn chunk(&mut self, _info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        match status {
            ChunkStatus::Ok | ChunkStatus::Truncated(_) => {
                let mut run = Vec::new();
                for (i, item) in items.iter().enumerate() {
                    match &item.record {
                        Record::Message { header, .. } => {
                            if self.select(header) {
                                run.push(i);
                            }
                        }
                        other => {
                            self.flush_run(items, &run);
                            run.clear();
                            self.take(other);
                        }
                    }
                }
                self.flush_run(items, &run);
            }
            ChunkStatus::Bad(_) => {}
        }
        if let ChunkStatus::Truncated(d) | ChunkStatus::Bad(d) = status {
            self.summary.damage.push(d.clone());
        }
    }

    fn damage(&mut self, damage: &Damage) {
        self.summary.damage.push(damage.clone());
    }

    fn chunk_worker(&self) -> Option<&dyn ChunkWorker> {
        (self.pooled && self.error.is_none()).then_some(&self.renderer as &dyn ChunkWorker)
    }

    fn worked_chunk(&mut self, _info: &ChunkInfo, work: ChunkWork) {
        let mut rendered = *work
            .downcast::<Rendered>()
            .expect("invariant: cat's worker renders chunks into `Rendered`");
        if self.error.is_none() {
            self.summary.decode_errors += rendered.decode_errors;
            merge_failures(&mut self.summary.decode_failures, &mut rendered.failures);
            match self.out.write_all(&rendered.text) {
                Ok(()) => self.summary.messages_written += rendered.messages,
                Err(e) => self.error = Some(e),
            }
        }
        self.renderer.give_back(rendered);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::messages::{PoseInFrame, RawImage, foxglove_schema, timestamp_from_ns};
    use prost::Message as _;
    use std::collections::BTreeMap;

    /// Protobuf (direct and prost-reflect paths), JSON, an undecodable message, a schemaless binary channel,
    /// in zstd chunks small enough that runs are rendered in parallel and across chunk boundaries.
    fn sample_file(path: &Path) {
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(16 * 1024))
            .create(std::io::BufWriter::new(
                std::fs::File::create(path).unwrap(),
            ))
            .unwrap();
        let pose = foxglove_schema::<PoseInFrame>();
        let raw = foxglove_schema::<RawImage>();
        let ps = w
            .add_schema(&pose.name, &pose.encoding, &pose.data)
            .unwrap();
        let rs = w.add_schema(&raw.name, &raw.encoding, &raw.data).unwrap();
        let none = BTreeMap::new();
        let mut channels = [
            w.add_channel(ps, "/pose", "protobuf", &none).unwrap(),
            w.add_channel(rs, "/camera", "protobuf", &none).unwrap(),
            w.add_channel(0, "/json", "json", &none).unwrap(),
            w.add_channel(0, "/cdr", "cdr", &none).unwrap(),
        ];
        for i in 0..3000u32 {
            let t = u64::from(i) * 1_000_000;
            if i == 1700 {
                // A channel first seen deep in the file: the chunk that defines it takes the calling
                // thread's path, the chunks after it the pool's.
                channels[3] = w.add_channel(0, "/cdr-late", "cdr", &none).unwrap();
            }
            let (channel, data) = match i % 7 {
                0 => (
                    channels[1],
                    RawImage {
                        timestamp: Some(timestamp_from_ns(t)),
                        width: 4,
                        height: 1,
                        encoding: "mono8".into(),
                        data: vec![i as u8; 4].into(),
                        ..RawImage::default()
                    }
                    .encode_to_vec(),
                ),
                1 => (
                    channels[2],
                    format!(r#"{{"z":{i},"a":[1,2]}}"#).into_bytes(),
                ),
                2 => (channels[3], vec![0xde, 0xad, i as u8]),
                // A singular field twice: prost-reflect's path.
                3 => {
                    let one = PoseInFrame {
                        frame_id: format!("f{i}"),
                        ..PoseInFrame::default()
                    }
                    .encode_to_vec();
                    (channels[0], [one.clone(), one].concat())
                }
                4 if i % 5 == 0 => (channels[0], vec![0xff, 0x01]),
                _ => (
                    channels[0],
                    PoseInFrame {
                        timestamp: Some(timestamp_from_ns(t)),
                        frame_id: "world".into(),
                        ..PoseInFrame::default()
                    }
                    .encode_to_vec(),
                ),
            };
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: i,
                    log_time: t,
                    publish_time: t + 1,
                },
                &data,
            )
            .unwrap();
        }
        w.finish().unwrap();
    }

    /// The sample's chunks: how many, and how many of them a pooled `cat` rendered on the pool.
    #[test]
    fn most_chunks_are_rendered_on_the_pool() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        sample_file(&path);
        let config = CatConfig::default();
        let mut sink = std::io::sink();
        let mut cat = Cat::new(&config, &mut sink, true);
        let mut counting = Counting {
            cat: &mut cat,
            worked: 0,
            ordinary: 0,
        };
        McapFile::open(&path)
            .unwrap()
            .scan(ScanOptions::STRICT, &mut counting)
            .unwrap();
        let (worked, ordinary) = (counting.worked, counting.ordinary);
        // The first chunk defines the channels and the one at message 1700 the late one: those two go the
        // ordinary way, and so do the chunks after the second one in its batch (of at most 16) that use the
        // late channel; every other chunk is rendered on the pool.
        assert!((2..=2 + 15).contains(&ordinary), "{ordinary} ordinary");
        assert!(
            worked >= 5 && worked > ordinary,
            "{worked} worked, {ordinary} ordinary"
        );
        assert_eq!(cat.summary.messages_written, 3000);
    }

    /// Cat, counting the chunks that went each way.
    struct Counting<'a, 'c, W> {
        cat: &'a mut Cat<'c, W>,
        worked: usize,
        ordinary: usize,
    }

    impl<W: Write> ScanVisitor for Counting<'_, '_, W> {
        fn record(&mut self, offset: u64, len: u64, record: &Record<'_>) {
            self.cat.record(offset, len, record);
        }
        fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
            self.ordinary += 1;
            self.cat.chunk(info, items, status);
        }
        fn damage(&mut self, damage: &Damage) {
            self.cat.damage(damage);
        }
        fn chunk_worker(&self) -> Option<&dyn ChunkWorker> {
            self.cat.chunk_worker()
        }
        fn worked_chunk(&mut self, info: &ChunkInfo, work: ChunkWork) {
            self.worked += 1;
            self.cat.worked_chunk(info, work);
        }
    }

    #[test]
    fn the_pooled_and_the_serial_path_give_the_same_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        sample_file(&path);
        for config in [
            CatConfig::default(),
            CatConfig {
                topics: Some(["/pose".to_owned(), "/cdr".to_owned()].into()),
                start_ns: Some(5_000_000),
                end_ns: Some(2_500_000_000),
                ..CatConfig::default()
            },
        ] {
            let (mut pooled, mut serial) = (Vec::new(), Vec::new());
            let a = cat_with(&path, &config, &mut pooled, true).unwrap();
            let c = cat_with(&path, &config, &mut serial, false).unwrap();
            assert_eq!(a, c);
            assert!(a.messages_written > 100);
            assert!(a.decode_errors > 0, "the sample has undecodable messages");
            let pooled = String::from_utf8(pooled).unwrap();
            assert_eq!(pooled, String::from_utf8(serial).unwrap());
            assert!(
                config.topics.is_some() || pooled.contains(r#"{"topic":"/cdr-late","#),
                "the late channel is printed"
            );
            // Read with pread instead of through the map: the same bytes.
            let unmapped = CatConfig {
                no_mmap: true,
                ..config.clone()
            };
            let mut read = Vec::new();
            assert_eq!(cat_with(&path, &unmapped, &mut read, true).unwrap(), a);
            assert_eq!(pooled, String::from_utf8(read).unwrap());
        }
    }
}
