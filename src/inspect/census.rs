//! Inspect, census: the records of one scan → counts, time bounds, chunks, channels, schemas, attachments,
//! metadata and damage (what `inspect` reports when a file has no usable summary, and what `doctor` compares
//! the summary against).

use std::collections::BTreeMap;

use mcap::records::{ChunkHeader, Record, op};

use crate::recording::reader::{ChunkInfo, ChunkItem, ChunkStatus, Damage, Location, ScanVisitor};

use super::decode::is_image_schema;

/// A schema as first seen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaSeen {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
    pub at: Location,
}

/// A channel as first seen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSeen {
    pub topic: String,
    pub schema_id: u16,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    pub at: Location,
}

/// Messages of one channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChannelCount {
    pub message_count: u64,
    pub first_log_time_ns: u64,
    pub last_log_time_ns: u64,
}

/// A chunk as read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkSeen {
    pub offset: u64,
    pub record_len: u64,
    pub header: Option<ChunkHeader>,
    /// Messages read from it.
    pub message_count: u64,
    /// Smallest and largest log time of the messages read from it.
    pub log_time_bounds_ns: Option<(u64, u64)>,
    /// Sum of the lengths of its records (prefix included).
    pub records_len: u64,
    /// Whether its records were kept (CRC good, or exact prefix of a truncated chunk).
    pub trusted: bool,
}

/// An attachment as read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachmentSeen {
    pub offset: u64,
    pub name: String,
    pub media_type: String,
    pub log_time_ns: u64,
    pub data_bytes: u64,
}

/// A metadata record as read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetadataSeen {
    pub offset: u64,
    pub name: String,
    pub metadata: BTreeMap<String, String>,
}

/// Everything one scan of the data section found (records of the summary section are not counted).
#[derive(Debug, Default)]
pub struct Census {
    pub header: Option<mcap::records::Header>,
    pub schemas: BTreeMap<u16, SchemaSeen>,
    pub channels: BTreeMap<u16, ChannelSeen>,
    pub per_channel: BTreeMap<u16, ChannelCount>,
    pub message_count: u64,
    pub log_time_bounds_ns: Option<(u64, u64)>,
    pub chunks: Vec<ChunkSeen>,
    pub attachments: Vec<AttachmentSeen>,
    pub metadata: Vec<MetadataSeen>,
    /// Offset of the data end record.
    pub data_end: Option<u64>,
    /// The first message of each image channel (see [`is_image_schema`]), to describe its frames.
    pub first_image_message: BTreeMap<u16, Vec<u8>>,
    /// Damage met, in file order (damaged chunks included).
    pub damage: Vec<Damage>,
    /// Messages in chunks that could not be trusted (as far as they could be read).
    pub untrusted_messages: u64,
}

impl Census {
    /// Whether the data end record was passed: later records are the summary.
    #[must_use]
    pub(crate) fn in_summary(&self) -> bool {
        self.data_end.is_some()
    }

    /// Takes in one record of the data section.
    pub(crate) fn data_record(&mut self, at: Location, record: &Record<'_>) {
        match record {
            Record::Header(h) if self.header.is_none() => self.header = Some(h.clone()),
            Record::Schema { header, data } => {
                self.schemas.entry(header.id).or_insert_with(|| SchemaSeen {
                    name: header.name.clone(),
                    encoding: header.encoding.clone(),
                    data: data.to_vec(),
                    at,
                });
            }
            Record::Channel(c) => {
                self.channels.entry(c.id).or_insert_with(|| ChannelSeen {
                    topic: c.topic.clone(),
                    schema_id: c.schema_id,
                    message_encoding: c.message_encoding.clone(),
                    metadata: c.metadata.clone(),
                    at,
                });
            }
            Record::Message { header, data } => {
                self.message_count += 1;
                let t = header.log_time;
                self.log_time_bounds_ns = Some(match self.log_time_bounds_ns {
                    None => (t, t),
                    Some((a, b)) => (a.min(t), b.max(t)),
                });
                let count = self
                    .per_channel
                    .entry(header.channel_id)
                    .or_insert(ChannelCount {
                        message_count: 0,
                        first_log_time_ns: t,
                        last_log_time_ns: t,
                    });
                count.message_count += 1;
                count.first_log_time_ns = count.first_log_time_ns.min(t);
                count.last_log_time_ns = count.last_log_time_ns.max(t);
                if !self.first_image_message.contains_key(&header.channel_id)
                    && self.is_image_channel(header.channel_id)
                {
                    self.first_image_message
                        .insert(header.channel_id, data.to_vec());
                }
            }
            Record::Attachment { header, data, .. } => self.attachments.push(AttachmentSeen {
                offset: at.offset,
                name: header.name.clone(),
                media_type: header.media_type.clone(),
                log_time_ns: header.log_time,
                data_bytes: data.len() as u64,
            }),
            Record::Metadata(m) => self.metadata.push(MetadataSeen {
                offset: at.offset,
                name: m.name.clone(),
                metadata: m.metadata.clone(),
            }),
            Record::DataEnd(_) => self.data_end = Some(at.offset),
            _ => {}
        }
    }

    fn is_image_channel(&self, channel_id: u16) -> bool {
        self.channels
            .get(&channel_id)
            .and_then(|c| self.schemas.get(&c.schema_id))
            .is_some_and(|s| is_image_schema(&s.name, &s.encoding))
    }

    /// Takes in one chunk and its records.
    pub(crate) fn data_chunk(
        &mut self,
        info: &ChunkInfo,
        items: &[ChunkItem],
        status: &ChunkStatus,
    ) {
        let trusted = !matches!(status, ChunkStatus::Bad(_));
        let mut seen = ChunkSeen {
            offset: info.offset,
            record_len: info.record_len,
            header: info.header.clone(),
            message_count: 0,
            log_time_bounds_ns: None,
            records_len: items.iter().map(|i| 9 + i.len).sum(),
            trusted,
        };
        for item in items {
            if let Record::Message { header, .. } = &item.record {
                seen.message_count += 1;
                let t = header.log_time;
                seen.log_time_bounds_ns = Some(match seen.log_time_bounds_ns {
                    None => (t, t),
                    Some((a, b)) => (a.min(t), b.max(t)),
                });
            }
            if trusted {
                self.data_record(item.at, &item.record);
            }
        }
        if !trusted {
            self.untrusted_messages += seen.message_count;
        }
        match status {
            ChunkStatus::Ok => {}
            ChunkStatus::Truncated(d) | ChunkStatus::Bad(d) => self.damage.push(d.clone()),
        }
        self.chunks.push(seen);
    }
}

/// A census is itself a visitor (inspect's scan); doctor wraps it.
impl ScanVisitor for Census {
    fn record(&mut self, offset: u64, _len: u64, record: &Record<'_>) {
        if !self.in_summary() || record.opcode() == op::DATA_END {
            self.data_record(Location::file(offset), record);
        }
    }

    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        self.data_chunk(info, items, status);
    }

    fn damage(&mut self, damage: &Damage) {
        self.damage.push(damage.clone());
    }
}
