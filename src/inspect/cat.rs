//! Inspect, cat: one MCAP file → its messages as NDJSON, one line per message in file order, decoded through
//! the schema (protobuf via the embedded descriptor, JSON as is, anything else as base64). Streams: memory is
//! bounded by the largest chunk.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::Path;

use base64::Engine as _;
use mcap::read::ChannelAccumulator;
use mcap::records::Record;
use serde::{Deserialize, Serialize};

use crate::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, McapFile, ScanOptions, ScanVisitor,
};

use super::InspectError;
use super::decode::{Decoded, Decoder};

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
}

/// What `cat` did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct CatSummary {
    pub messages_written: u64,
    /// Messages that could not be decoded and were written as base64 with a `decode_error`.
    pub decode_errors: u64,
    /// Messages skipped because their channel was unknown.
    pub messages_without_channel: u64,
    /// Damage met; reading stops at the first damage outside a chunk.
    pub damage: Vec<Damage>,
}

/// One output line.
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

/// Writes the messages of `path` selected by `config` to `out`.
pub fn cat_file(
    path: &Path,
    config: &CatConfig,
    out: &mut impl Write,
) -> Result<CatSummary, InspectError> {
    let mut file = McapFile::open(path)?;
    let mut cat = Cat {
        config,
        out,
        channels: ChannelAccumulator::default(),
        decoder: Decoder::default(),
        summary: CatSummary::default(),
        error: None,
        line: Vec::with_capacity(4096),
    };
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
    config: &'c CatConfig,
    out: &'c mut W,
    channels: ChannelAccumulator<'static>,
    decoder: Decoder,
    summary: CatSummary,
    error: Option<std::io::Error>,
    line: Vec<u8>,
}

impl<W: Write> Cat<'_, W> {
    fn take(&mut self, record: &Record<'_>) {
        if self.error.is_some() {
            return;
        }
        match record {
            Record::Schema { header, data } => {
                // A conflicting or invalid schema is doctor's business; cat keeps the first definition.
                let _ = self.channels.add_schema_from_slice(header.clone(), data);
            }
            Record::Channel(c) => {
                let _ = self.channels.add_channel(c.clone());
            }
            Record::Message { header, data } => self.message(header, data),
            _ => {}
        }
    }

    fn message(&mut self, header: &mcap::records::MessageHeader, data: &[u8]) {
        let t = header.log_time;
        if self.config.start_ns.is_some_and(|s| t < s) || self.config.end_ns.is_some_and(|e| t >= e)
        {
            return;
        }
        let Some(channel) = self.channels.get(header.channel_id) else {
            self.summary.messages_without_channel += 1;
            return;
        };
        if self
            .config
            .topics
            .as_ref()
            .is_some_and(|topics| !topics.contains(&channel.topic))
        {
            return;
        }
        let schema = channel.schema.as_deref();
        let (message, decode_error) =
            match self.decoder.decode(&channel.message_encoding, schema, data) {
                Ok(m) => (m, None),
                Err(e) => (None, Some(e.to_string())),
            };
        let message_base64 = message
            .is_none()
            .then(|| base64::engine::general_purpose::STANDARD.encode(data));
        if decode_error.is_some() {
            self.summary.decode_errors += 1;
        }
        let line = Line {
            topic: &channel.topic,
            log_time_ns: t,
            publish_time_ns: header.publish_time,
            sequence: header.sequence,
            channel_id: header.channel_id,
            schema: schema.map(|s| s.name.as_str()),
            message,
            message_base64,
            decode_error,
        };
        self.line.clear();
        serde_json::to_writer(&mut self.line, &line)
            .expect("invariant: a line serializes to a Vec");
        self.line.push(b'\n');
        if let Err(e) = self.out.write_all(&self.line) {
            self.error = Some(e);
            return;
        }
        self.summary.messages_written += 1;
    }
}

impl<W: Write> ScanVisitor for Cat<'_, W> {
    fn record(&mut self, _offset: u64, _len: u64, record: &Record<'_>) {
        self.take(record);
    }

    fn chunk(&mut self, _info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        match status {
            ChunkStatus::Ok | ChunkStatus::Truncated(_) => {
                for item in items {
                    self.take(&item.record);
                }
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
}
