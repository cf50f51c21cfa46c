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

mod decode;
mod summary;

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
    /// Which of the file's bytes its CRCs cover.
    pub crcs: CrcCoverage,
}

/// Which CRCs a file saves: a CRC of 0 means "not computed" (rosbag2's writer, `rosbags` and the MCAP
/// libraries' no-CRC options write none), and damage inside what no CRC covers is found only where it breaks
/// the structure (or, with `--decode`, a message).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CrcCoverage {
    /// Chunks whose header saves the CRC of their records.
    pub chunks_with_crc: u64,
    pub chunks_without_crc: u64,
    /// Whether the data end record saves the data section's CRC (`None`: no data end record was read).
    pub data_section_crc: Option<bool>,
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
        doctor.problems.extend(decode::decode_problems(path)?);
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
        crcs: doctor.crcs,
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
    crcs: CrcCoverage,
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
            Record::DataEnd(end) => self.crcs.data_section_crc = Some(end.data_section_crc != 0),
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
        match info.header.as_ref().map(|h| h.uncompressed_crc) {
            Some(0) => self.crcs.chunks_without_crc += 1,
            Some(_) => self.crcs.chunks_with_crc += 1,
            None => {}
        }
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
