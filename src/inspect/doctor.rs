//! Inspect, doctor: one MCAP file → a [`DoctorReport`]: the structural checks upstream `mcap doctor` makes,
//! with every CRC validated and every problem at its byte offset.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use mcap::records::{ChunkIndex, Record, op};
use serde::{Deserialize, Serialize};

use crate::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, DamageKind, Location, McapFile, ScanOptions,
    ScanVisitor, opcode_name,
};

use super::InspectError;
use super::census::Census;

/// How `doctor` runs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoctorConfig {
    /// Count decreasing log times within a channel as errors, not warnings (the spec allows them).
    pub strict_order: bool,
    /// Also decode every message with its channel's schema (ROS, protobuf, JSON).
    #[serde(default)]
    pub decode: bool,
}

/// Which check found a problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    /// Magic bytes, header first, data end, footer, nothing after the end magic.
    Structure,
    /// Reserved opcodes, records in places they may not be.
    Opcode,
    /// A record that does not parse (lengths, UTF-8 strings, maps).
    RecordFormat,
    /// Schema ids: 0 is invalid, redefinitions must match.
    SchemaIds,
    /// Channels: redefinitions must match, the schema must exist.
    ChannelIds,
    /// A message on a channel not defined before it.
    MessageChannel,
    /// Log times that go backwards within a channel.
    MessageOrder,
    /// Chunk decompression, size, CRC and time bounds.
    Chunk,
    /// The data section CRC.
    DataCrc,
    /// The summary section CRC.
    SummaryCrc,
    /// Attachment CRCs and the attachment index.
    Attachment,
    /// The metadata index.
    MetadataIndex,
    /// Chunk index records against the chunks read.
    ChunkIndex,
    /// Message index records against the messages in their chunk.
    MessageIndex,
    /// The statistics record against what was read.
    Statistics,
    /// Footer and summary offset records against the summary section.
    SummaryOffset,
    /// Messages that do not decode with their channel's schema (`--decode`).
    Decode,
}

/// How bad a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    Error,
    Warning,
}

/// One problem at one place.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Problem {
    pub severity: Severity,
    pub check: Check,
    pub at: Option<Location>,
    pub message: String,
}

/// What doctor found.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct DoctorReport {
    pub path: PathBuf,
    pub file_size_bytes: u64,
    pub records: u64,
    pub chunks: u64,
    pub messages: u64,
    pub error_count: u64,
    pub warning_count: u64,
    /// Errors first, then warnings, each in file order.
    pub problems: Vec<Problem>,
}

impl DoctorReport {
    /// Whether the file is well-formed (warnings allowed).
    #[must_use]
    pub fn is_healthy(&self) -> bool {
        self.error_count == 0
    }
}

/// Runs every check on the file at `path`.
pub fn doctor_file(path: &Path, config: &DoctorConfig) -> Result<DoctorReport, InspectError> {
    let mut file = McapFile::open(path)?;
    let mut doctor = Doctor {
        config: config.clone(),
        ..Doctor::default()
    };
    let end = file.scan(ScanOptions::STRICT, &mut doctor)?;
    if !end.clean && !doctor.census.damage.iter().any(|d| is_fatal(d.kind)) {
        doctor.error(
            Check::Structure,
            Some(Location::file(end.file_len)),
            "the file ends before its footer and end magic".into(),
        );
    }
    doctor.finish();
    if config.decode {
        doctor
            .problems
            .extend(super::decode_check::decode_problems(path)?);
    }
    let mut problems = doctor.problems;
    problems.sort_by_key(|p| (p.severity, p.at));
    let error_count = problems
        .iter()
        .filter(|p| p.severity == Severity::Error)
        .count() as u64;
    Ok(DoctorReport {
        path: path.to_owned(),
        file_size_bytes: end.file_len,
        records: doctor.records,
        chunks: doctor.census.chunks.len() as u64,
        messages: doctor.census.message_count,
        error_count,
        warning_count: problems.len() as u64 - error_count,
        problems,
    })
}

fn is_fatal(kind: DamageKind) -> bool {
    matches!(
        kind,
        DamageKind::Truncated
            | DamageKind::RecordPastEnd
            | DamageKind::BadRecord
            | DamageKind::BadStartMagic
            | DamageKind::BadEndMagic
    )
}

/// A message index entry, with where the index record was.
#[derive(Debug, Clone)]
struct IndexedMessages {
    at: u64,
    channel_id: u16,
    entries: Vec<(u64, u64)>,
}

#[derive(Debug, Default)]
struct Doctor {
    config: DoctorConfig,
    census: Census,
    problems: Vec<Problem>,
    records: u64,
    first_record_seen: bool,
    /// Last log time per channel (order check).
    last_log_time: HashMap<u16, u64>,
    /// Message offsets (in uncompressed records) and log times per chunk offset and channel.
    chunk_messages: BTreeMap<u64, HashMap<u16, Vec<(u64, u64)>>>,
    /// Message index records after each chunk (chunk offset → records).
    message_indexes: BTreeMap<u64, Vec<IndexedMessages>>,
    last_chunk: Option<u64>,
    /// Summary records, with offsets.
    statistics: Option<(u64, mcap::records::Statistics)>,
    chunk_indexes: Vec<(u64, ChunkIndex)>,
    attachment_indexes: Vec<(u64, mcap::records::AttachmentIndex)>,
    metadata_indexes: Vec<(u64, mcap::records::MetadataIndex)>,
    summary_offsets: Vec<(u64, mcap::records::SummaryOffset)>,
    /// Group start and length per opcode in the summary.
    summary_groups: BTreeMap<u8, (u64, u64)>,
    summary_start: Option<u64>,
    footer: Option<(u64, mcap::records::Footer)>,
    attachment_offsets: HashMap<u64, (String, u64)>,
    metadata_offsets: HashMap<u64, (String, u64)>,
    /// Schemas and channels of the summary section.
    summary_schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    summary_channels: BTreeMap<u16, mcap::records::Channel>,
}

impl Doctor {
    fn error(&mut self, check: Check, at: Option<Location>, message: String) {
        self.problems.push(Problem {
            severity: Severity::Error,
            check,
            at,
            message,
        });
    }

    fn warn(&mut self, check: Check, at: Option<Location>, message: String) {
        self.problems.push(Problem {
            severity: Severity::Warning,
            check,
            at,
            message,
        });
    }

    /// Checks of one record of the data section (top level or inside a chunk), before the census takes it.
    fn check_data_record(&mut self, at: Location, record: &Record<'_>) {
        let in_chunk = at.chunk_offset.is_some();
        match record {
            Record::Schema { header, data } => {
                if header.id == 0 {
                    self.error(
                        Check::SchemaIds,
                        Some(at),
                        format!("schema `{}` has id 0, which is invalid", header.name),
                    );
                } else if let Some(first) = self.census.schemas.get(&header.id)
                    && (first.name != header.name
                        || first.encoding != header.encoding
                        || first.data != data.as_ref())
                {
                    let first_at = first.at;
                    self.error(
                        Check::SchemaIds,
                        Some(at),
                        format!(
                            "schema {} is redefined differently (first at {first_at})",
                            header.id
                        ),
                    );
                }
            }
            Record::Channel(c) => {
                if c.schema_id != 0 && !self.census.schemas.contains_key(&c.schema_id) {
                    self.error(
                        Check::ChannelIds,
                        Some(at),
                        format!(
                            "channel {} `{}` refers to schema {}, which is not defined before it",
                            c.id, c.topic, c.schema_id
                        ),
                    );
                }
                if let Some(first) = self.census.channels.get(&c.id)
                    && (first.topic != c.topic
                        || first.schema_id != c.schema_id
                        || first.message_encoding != c.message_encoding
                        || first.metadata != c.metadata)
                {
                    let first_at = first.at;
                    self.error(
                        Check::ChannelIds,
                        Some(at),
                        format!(
                            "channel {} is redefined differently (first at {first_at})",
                            c.id
                        ),
                    );
                }
            }
            Record::Message { header, .. } => {
                if !self.census.channels.contains_key(&header.channel_id) {
                    self.error(
                        Check::MessageChannel,
                        Some(at),
                        format!(
                            "message (sequence {}) on channel {}, which is not defined before it",
                            header.sequence, header.channel_id
                        ),
                    );
                }
                if let Some(&last) = self.last_log_time.get(&header.channel_id)
                    && header.log_time < last
                {
                    let message = format!(
                        "log time {} on channel {} is before the previous one ({last})",
                        header.log_time, header.channel_id
                    );
                    if self.config.strict_order {
                        self.error(Check::MessageOrder, Some(at), message);
                    } else {
                        self.warn(Check::MessageOrder, Some(at), message);
                    }
                }
                self.last_log_time
                    .insert(header.channel_id, header.log_time);
            }
            Record::Header(_) if self.first_record_seen || in_chunk => {
                self.error(
                    Check::Structure,
                    Some(at),
                    "a header record that is not the first record".into(),
                );
            }
            Record::Chunk { .. }
            | Record::DataEnd(_)
            | Record::Footer(_)
            | Record::Attachment { .. }
            | Record::Metadata(_)
            | Record::MessageIndex(_)
                if in_chunk =>
            {
                self.error(
                    Check::Opcode,
                    Some(at),
                    format!("a {} record inside a chunk", opcode_name(record.opcode())),
                );
            }
            Record::Unknown { opcode, .. } if *opcode < 0x80 => {
                self.error(
                    Check::Opcode,
                    Some(at),
                    format!("reserved opcode {opcode:#04x}"),
                );
            }
            Record::ChunkIndex(_)
            | Record::AttachmentIndex(_)
            | Record::MetadataIndex(_)
            | Record::Statistics(_)
            | Record::SummaryOffset(_) => {
                self.warn(
                    Check::Opcode,
                    Some(at),
                    format!(
                        "a {} record in the data section",
                        opcode_name(record.opcode())
                    ),
                );
            }
            _ => {}
        }
        if !self.first_record_seen && !in_chunk {
            self.first_record_seen = true;
            if !matches!(record, Record::Header(_)) {
                self.error(
                    Check::Structure,
                    Some(at),
                    format!(
                        "the first record is a {}, not a header",
                        opcode_name(record.opcode())
                    ),
                );
            }
        }
    }

    fn summary_record(&mut self, offset: u64, len: u64, record: &Record<'_>) {
        let opcode = record.opcode();
        if !matches!(opcode, op::FOOTER) {
            self.summary_start.get_or_insert(offset);
            let contiguous = {
                let group = self.summary_groups.entry(opcode).or_insert((offset, 0));
                let contiguous = group.0 + group.1 == offset;
                group.1 = offset + 9 + len - group.0;
                contiguous
            };
            if !contiguous {
                self.warn(
                    Check::SummaryOffset,
                    Some(Location::file(offset)),
                    format!(
                        "{} records of the summary are not all in one group",
                        opcode_name(opcode)
                    ),
                );
            }
        }
        match record {
            Record::Schema { header, data } => {
                self.summary_schemas.insert(
                    header.id,
                    (header.name.clone(), header.encoding.clone(), data.to_vec()),
                );
            }
            Record::Channel(c) => {
                self.summary_channels.insert(c.id, c.clone());
            }
            Record::Statistics(s) => self.statistics = Some((offset, s.clone())),
            Record::ChunkIndex(i) => self.chunk_indexes.push((offset, i.clone())),
            Record::AttachmentIndex(i) => self.attachment_indexes.push((offset, i.clone())),
            Record::MetadataIndex(i) => self.metadata_indexes.push((offset, i.clone())),
            Record::SummaryOffset(s) => self.summary_offsets.push((offset, *s)),
            Record::Footer(f) => self.footer = Some((offset, *f)),
            Record::Message { .. }
            | Record::Chunk { .. }
            | Record::Attachment { .. }
            | Record::Metadata(_)
            | Record::MessageIndex(_)
            | Record::Header(_)
            | Record::DataEnd(_) => {
                self.error(
                    Check::Opcode,
                    Some(Location::file(offset)),
                    format!("a {} record in the summary section", opcode_name(opcode)),
                );
            }
            Record::Unknown { opcode, .. } if *opcode < 0x80 => {
                self.error(
                    Check::Opcode,
                    Some(Location::file(offset)),
                    format!("reserved opcode {opcode:#04x}"),
                );
            }
            Record::Unknown { .. } => {}
        }
    }

    fn check_chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        let at = Some(Location::file(info.offset));
        if let ChunkStatus::Bad(d) | ChunkStatus::Truncated(d) = status {
            let check = if d.kind == DamageKind::BadRecord {
                Check::RecordFormat
            } else {
                Check::Chunk
            };
            self.error(check, Some(d.at), format!("chunk: {}", d.detail));
        }
        let Some(header) = &info.header else { return };
        if !matches!(status, ChunkStatus::Ok) {
            return;
        }
        let records_len: u64 = items.iter().map(|i| 9 + i.len).sum();
        if records_len != header.uncompressed_size {
            self.error(
                Check::Chunk,
                at,
                format!(
                    "chunk records take {records_len} bytes, its header says {}",
                    header.uncompressed_size
                ),
            );
        }
        let bounds = items.iter().filter_map(|i| match &i.record {
            Record::Message { header, .. } => Some(header.log_time),
            _ => None,
        });
        let (min, max) = bounds.fold((None::<u64>, None::<u64>), |(a, b), t| {
            (
                Some(a.map_or(t, |a| a.min(t))),
                Some(b.map_or(t, |b| b.max(t))),
            )
        });
        if let (Some(min), Some(max)) = (min, max)
            && (min != header.message_start_time || max != header.message_end_time)
        {
            self.error(
                Check::Chunk,
                at,
                format!(
                    "chunk messages span log times {min}..={max}, its header says {}..={}",
                    header.message_start_time, header.message_end_time
                ),
            );
        }
        let mut per_channel: HashMap<u16, Vec<(u64, u64)>> = HashMap::new();
        for item in items {
            if let Record::Message { header, .. } = &item.record {
                per_channel.entry(header.channel_id).or_default().push((
                    header.log_time,
                    item.at
                        .chunk_offset
                        .expect("invariant: records of a chunk have an inner offset"),
                ));
            }
        }
        self.chunk_messages.insert(info.offset, per_channel);
    }

    /// Checks that need the whole file: indexes, statistics, footer.
    fn finish(&mut self) {
        if let Some(chunk) = self.last_chunk {
            self.check_message_indexes_of(chunk);
        }
        self.check_chunk_indexes();
        self.check_statistics();
        self.check_attachment_and_metadata_indexes();
        self.check_footer();
        self.check_summary_repeats();
    }

    /// Compares the message index records after `chunk` with its messages, then forgets both (memory stays
    /// bounded by one chunk; only the index records' offsets are kept for the chunk index check).
    fn check_message_indexes_of(&mut self, chunk: u64) {
        let actual = self.chunk_messages.remove(&chunk);
        let Some(indexes) = self.message_indexes.get_mut(&chunk) else {
            return;
        };
        let mut problems = Vec::new();
        if let Some(actual) = actual {
            for index in indexes.iter() {
                let mut expected: Vec<(u64, u64)> =
                    actual.get(&index.channel_id).cloned().unwrap_or_default();
                let mut got = index.entries.clone();
                expected.sort_unstable();
                got.sort_unstable();
                if expected != got {
                    problems.push((index.at, format!("message index for channel {} lists {} messages that do not match the {} in chunk at byte offset {chunk}", index.channel_id, got.len(), expected.len())));
                }
            }
        }
        for index in indexes.iter_mut() {
            index.entries = Vec::new();
        }
        for (at, message) in problems {
            self.error(Check::MessageIndex, Some(Location::file(at)), message);
        }
    }

    fn check_chunk_indexes(&mut self) {
        let chunks: HashMap<u64, &crate::inspect::census::ChunkSeen> =
            self.census.chunks.iter().map(|c| (c.offset, c)).collect();
        let mut problems = Vec::new();
        for (at, index) in &self.chunk_indexes {
            let Some(chunk) = chunks.get(&index.chunk_start_offset) else {
                problems.push((
                    *at,
                    format!(
                        "chunk index points to byte offset {}, where no chunk was read",
                        index.chunk_start_offset
                    ),
                ));
                continue;
            };
            if let Some(h) = &chunk.header {
                let agrees = index.chunk_length == chunk.record_len
                    && index.compression == h.compression
                    && index.compressed_size == h.compressed_size
                    && index.uncompressed_size == h.uncompressed_size
                    && index.message_start_time == h.message_start_time
                    && index.message_end_time == h.message_end_time;
                if !agrees {
                    problems.push((*at, format!("chunk index for the chunk at byte offset {} disagrees with the chunk's header", index.chunk_start_offset)));
                }
            }
            let listed: Vec<u64> = self
                .message_indexes
                .get(&index.chunk_start_offset)
                .map(|v| v.iter().map(|m| m.at).collect())
                .unwrap_or_default();
            for (channel, offset) in &index.message_index_offsets {
                if !listed.contains(offset) {
                    problems.push((*at, format!("chunk index says the message index of channel {channel} is at byte offset {offset}, where there is none")));
                }
            }
        }
        if !self.chunk_indexes.is_empty() {
            let indexed: Vec<u64> = self
                .chunk_indexes
                .iter()
                .map(|(_, i)| i.chunk_start_offset)
                .collect();
            for c in &self.census.chunks {
                if !indexed.contains(&c.offset) {
                    problems.push((c.offset, "chunk has no chunk index in the summary".into()));
                }
            }
        }
        for (at, message) in problems {
            self.error(Check::ChunkIndex, Some(Location::file(at)), message);
        }
    }

    fn check_statistics(&mut self) {
        let Some((at, s)) = self.statistics.clone() else {
            return;
        };
        let c = &self.census;
        let mut wrong = Vec::new();
        let mut cmp = |name: &str, said: u64, read: u64| {
            if said != read {
                wrong.push(format!("{name}: says {said}, read {read}"));
            }
        };
        cmp("message_count", s.message_count, c.message_count);
        cmp(
            "schema_count",
            u64::from(s.schema_count),
            c.schemas.len() as u64,
        );
        cmp(
            "channel_count",
            u64::from(s.channel_count),
            c.channels.len() as u64,
        );
        cmp(
            "attachment_count",
            u64::from(s.attachment_count),
            c.attachments.len() as u64,
        );
        cmp(
            "metadata_count",
            u64::from(s.metadata_count),
            c.metadata.len() as u64,
        );
        cmp(
            "chunk_count",
            u64::from(s.chunk_count),
            c.chunks.len() as u64,
        );
        if let Some((start, end)) = c.log_time_bounds_ns {
            cmp("message_start_time", s.message_start_time, start);
            cmp("message_end_time", s.message_end_time, end);
        }
        let read: BTreeMap<u16, u64> = c
            .per_channel
            .iter()
            .map(|(k, v)| (*k, v.message_count))
            .collect();
        let said: BTreeMap<u16, u64> = s
            .channel_message_counts
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(k, v)| (*k, *v))
            .collect();
        if said != read {
            wrong.push(format!(
                "channel_message_counts: says {said:?}, read {read:?}"
            ));
        }
        for w in wrong {
            self.error(
                Check::Statistics,
                Some(Location::file(at)),
                format!("statistics disagree with the data: {w}"),
            );
        }
    }

    fn check_attachment_and_metadata_indexes(&mut self) {
        let mut problems = Vec::new();
        for (at, index) in &self.attachment_indexes {
            match self.attachment_offsets.get(&index.offset) {
                Some((name, len)) if *name == index.name && *len == index.length => {}
                _ => problems.push((Check::Attachment, *at, format!("attachment index `{}` does not point to that attachment (byte offset {}, {} bytes)", index.name, index.offset, index.length))),
            }
        }
        for (at, index) in &self.metadata_indexes {
            match self.metadata_offsets.get(&index.offset) {
                Some((name, len)) if *name == index.name && *len == index.length => {}
                _ => problems.push((Check::MetadataIndex, *at, format!("metadata index `{}` does not point to that metadata record (byte offset {}, {} bytes)", index.name, index.offset, index.length))),
            }
        }
        for (check, at, message) in problems {
            self.error(check, Some(Location::file(at)), message);
        }
    }

    fn check_footer(&mut self) {
        let Some((at, footer)) = self.footer else {
            return;
        };
        let loc = Some(Location::file(at));
        let expected_start = self.summary_start.unwrap_or(0);
        if footer.summary_start != expected_start
            && !(footer.summary_start == 0 && self.summary_start.is_none())
        {
            self.error(Check::SummaryOffset, loc, format!("footer says the summary starts at byte offset {}, it starts at {expected_start}", footer.summary_start));
        }
        let first_offset_record = self.summary_offsets.first().map_or(0, |(o, _)| *o);
        if footer.summary_offset_start != first_offset_record {
            self.error(Check::SummaryOffset, loc, format!("footer says the summary offsets start at byte offset {}, they start at {first_offset_record}", footer.summary_offset_start));
        }
        let mut problems = Vec::new();
        for (o, s) in &self.summary_offsets {
            match self.summary_groups.get(&s.group_opcode) {
                Some(&(start, len)) if start == s.group_start && len == s.group_length => {}
                // An empty group (some writers, e.g. Python's, list those too).
                None if s.group_length == 0 => {}
                _ => problems.push((*o, format!("summary offset for {} records says {} bytes at byte offset {}, which is not where that group is", opcode_name(s.group_opcode), s.group_length, s.group_start))),
            }
        }
        for (o, m) in problems {
            self.error(Check::SummaryOffset, Some(Location::file(o)), m);
        }
    }

    fn check_summary_repeats(&mut self) {
        // The spec asks a schema to be in the data section before any channel that uses it, and a channel
        // before any message on it; one that nothing in the data section uses may be in the summary only
        // (rosbag2 lists every type it knows). Absent and used is an error, absent and unused a warning,
        // present but different an error.
        let mut problems = Vec::new();
        let mut summary_only = Vec::new();
        for (id, (name, encoding, data)) in &self.summary_schemas {
            match self.census.schemas.get(id) {
                Some(s) if s.name == *name && s.encoding == *encoding && s.data == *data => {}
                Some(_) => problems.push((
                    Check::SchemaIds,
                    format!("schema {id} of the summary differs from the data section's"),
                )),
                None => {
                    let users: Vec<u16> = self
                        .census
                        .channels
                        .iter()
                        .filter(|(_, c)| c.schema_id == *id)
                        .map(|(cid, _)| *cid)
                        .collect();
                    if users.is_empty() {
                        summary_only.push((
                            Check::SchemaIds,
                            format!("schema {id} ({name:?}) is in the summary only: no channel of the data section uses it, which the spec allows"),
                        ));
                    } else {
                        problems.push((
                            Check::SchemaIds,
                            format!("schema {id} ({name:?}) of the summary is absent from the data section, where channels {users:?} use it"),
                        ));
                    }
                }
            }
        }
        for (id, c) in &self.summary_channels {
            match self.census.channels.get(id) {
                Some(s)
                    if s.topic == c.topic
                        && s.schema_id == c.schema_id
                        && s.message_encoding == c.message_encoding
                        && s.metadata == c.metadata => {}
                Some(_) => problems.push((
                    Check::ChannelIds,
                    format!("channel {id} of the summary differs from the data section's"),
                )),
                None if self.census.per_channel.get(id).is_none_or(|n| n.message_count == 0) => {
                    summary_only.push((
                        Check::ChannelIds,
                        format!("channel {id} ({:?}) is in the summary only: no message of the data section is on it, which the spec allows", c.topic),
                    ));
                }
                None => problems.push((
                    Check::ChannelIds,
                    format!("channel {id} ({:?}) of the summary is absent from the data section, which has messages on it", c.topic),
                )),
            }
        }
        let at = self.summary_start.map(Location::file);
        for (check, m) in problems {
            self.error(check, at, m);
        }
        for (check, m) in summary_only {
            self.warn(check, at, m);
        }
    }
}

impl ScanVisitor for Doctor {
    fn record(&mut self, offset: u64, len: u64, record: &Record<'_>) {
        self.records += 1;
        let at = Location::file(offset);
        if self.census.in_summary() {
            self.summary_record(offset, len, record);
            return;
        }
        match record {
            Record::MessageIndex(index) => {
                match self.last_chunk {
                    Some(chunk) => {
                        self.message_indexes
                            .entry(chunk)
                            .or_default()
                            .push(IndexedMessages {
                                at: offset,
                                channel_id: index.channel_id,
                                entries: index
                                    .records
                                    .iter()
                                    .map(|e| (e.log_time, e.offset))
                                    .collect(),
                            });
                    }
                    None => self.error(
                        Check::MessageIndex,
                        Some(at),
                        "a message index record before any chunk".into(),
                    ),
                }
                return;
            }
            Record::Attachment { header, .. } => {
                self.attachment_offsets
                    .insert(offset, (header.name.clone(), 9 + len));
            }
            Record::Metadata(m) => {
                self.metadata_offsets
                    .insert(offset, (m.name.clone(), 9 + len));
            }
            _ => {}
        }
        self.check_data_record(at, record);
        self.census.record(offset, len, record);
    }

    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        self.records += 1 + items.len() as u64;
        if let Some(previous) = self.last_chunk {
            self.check_message_indexes_of(previous);
        }
        self.last_chunk = Some(info.offset);
        if !self.first_record_seen {
            self.first_record_seen = true;
            self.error(
                Check::Structure,
                Some(Location::file(info.offset)),
                "the first record is a Chunk, not a header".into(),
            );
        }
        if self.census.in_summary() {
            self.error(
                Check::Opcode,
                Some(Location::file(info.offset)),
                "a Chunk record in the summary section".into(),
            );
        }
        if matches!(status, ChunkStatus::Ok) {
            for item in items {
                self.check_data_record(item.at, &item.record);
                // The census takes the chunk as a whole below; keep its channel table current for the next check.
                if let Record::Schema { .. } | Record::Channel(_) = &item.record {
                    self.census.data_record(item.at, &item.record);
                }
            }
        }
        self.check_chunk(info, items, status);
        self.census.chunk(info, items, status);
    }

    fn damage(&mut self, damage: &Damage) {
        let check = match damage.kind {
            DamageKind::BadDataCrc => Check::DataCrc,
            DamageKind::BadSummaryCrc => Check::SummaryCrc,
            DamageKind::BadAttachmentCrc => Check::Attachment,
            DamageKind::BadRecord => Check::RecordFormat,
            DamageKind::BadChunkCrc
            | DamageKind::BadChunkData
            | DamageKind::UnsupportedCompression => Check::Chunk,
            _ => Check::Structure,
        };
        let message = match damage.kind {
            DamageKind::BadStartMagic => format!(
                "the file does not start with the MCAP magic ({})",
                damage.detail
            ),
            DamageKind::Truncated => format!(
                "the file ends inside a record or before the footer ({})",
                damage.detail
            ),
            DamageKind::RecordPastEnd => {
                format!("a record runs past the end of the file ({})", damage.detail)
            }
            _ => damage.detail.clone(),
        };
        self.error(check, Some(damage.at), message);
        self.census.damage(damage);
    }
}
