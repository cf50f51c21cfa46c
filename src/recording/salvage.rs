//! Recording, salvage: what a [`scan`](super::reader::McapFile::scan) read past damage → which records can be
//! trusted, and every damaged span of the file with its byte range and the messages lost in it. `recover`
//! (which copies what is kept into a new file) and `convert` (which reads a damaged input through
//! [`salvage_records`]) decide with the same [`Ledger`], so they keep exactly the same messages.
//!
//! The rules: a chunk whose CRC matched (or was 0), and what is left of a chunk cut off by the end of the
//! file, are kept; a chunk whose only fault is its stored CRC (its records decompress to the declared size and
//! every one parses) is kept and its span reported as [`DamageKind::BadChunkCrc`]; any other damaged chunk is
//! dropped, its lost messages counted from the message indexes that follow it. A record of an unknown opcode
//! followed by message indexes was a chunk whose opcode byte is damaged: dropped the same way. The first schema
//! and channel with each id count (the summary's first, when the summary can be read); a message whose
//! channel is unknown is dropped. When the summary's statistics list more messages than were read or counted
//! as lost, the difference is reported as unaccounted: nothing is lost silently.

use std::collections::BTreeSet;
use std::path::Path;

use mcap::records::{Record, op};
use serde::{Deserialize, Serialize};

use super::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, DamageKind, McapFile, ReadError, ScanOptions,
    ScanVisitor,
};

/// A part of a file that was damaged: its byte range (`start..end`), what was wrong, and what it cost.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DamagedSpan {
    /// First byte of the damaged record (or of the skipped bytes).
    pub start: u64,
    /// One past the last byte not read as trusted records (`start` for a fault that cost nothing, like a
    /// data section CRC).
    pub end: u64,
    pub kind: DamageKind,
    /// The reader's own words.
    pub detail: String,
    /// Messages lost in the span (read from it, or listed by the message indexes after it).
    pub messages_dropped: u64,
    /// Messages kept from it (a chunk cut off by the end of the file, or one whose only fault is its CRC).
    pub messages_kept: u64,
}

impl DamagedSpan {
    /// Whether data was lost here (not only an integrity check that failed).
    #[must_use]
    pub(crate) fn dropped_anything(&self) -> bool {
        self.messages_dropped > 0
            || (self.end > self.start
                && !matches!(
                    self.kind,
                    DamageKind::BadChunkCrc | DamageKind::BadDataCrc | DamageKind::BadSummaryCrc
                ))
    }
}

/// What to do with a chunk's records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ChunkTrust {
    /// Intact: keep its records.
    Keep,
    /// Cut off by the end of the file, or only its stored CRC is wrong: keep its records (the span is
    /// reported).
    KeepDamaged,
    /// Damaged: drop it (its messages are counted as lost).
    Drop,
}

/// What happened to a schema, channel or message record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Verdict {
    /// First of its id (or a message on a known channel): kept.
    New,
    /// Its id was kept already: the first one counts.
    Known,
    /// Cannot be kept (id 0, a channel whose schema is unknown, a message whose channel is unknown).
    Invalid,
}

/// The salvage rules and their bookkeeping (see the module docs).
#[derive(Debug, Default)]
pub(crate) struct Ledger {
    file_len: u64,
    schemas: BTreeSet<u16>,
    channels: BTreeSet<u16>,
    /// Damaged spans in file order.
    pub spans: Vec<DamagedSpan>,
    /// Messages kept.
    pub messages_kept: u64,
    /// Messages dropped because their channel is unknown.
    pub messages_without_channel: u64,
    /// Chunks dropped (damaged, or a chunk whose opcode byte was damaged).
    pub chunks_dropped: u64,
    /// Schema and channel records that could not be kept.
    pub schemas_dropped: u64,
    pub channels_dropped: u64,
    /// The span of the last dropped chunk (or unknown record) while message indexes after it are counted.
    pending: Option<Pending>,
}

#[derive(Debug)]
struct Pending {
    span: usize,
    read: u64,
    indexed: u64,
    /// A record of an unknown opcode: a dropped chunk only if message indexes follow it.
    unknown: bool,
}

impl Ledger {
    /// A ledger for a file of `file_len` bytes.
    #[must_use]
    pub fn new(file_len: u64) -> Self {
        Self {
            file_len,
            ..Self::default()
        }
    }

    /// A schema record.
    pub fn schema(&mut self, id: u16) -> Verdict {
        if self.schemas.contains(&id) {
            return Verdict::Known;
        }
        if id == 0 {
            self.schemas_dropped += 1;
            return Verdict::Invalid;
        }
        self.schemas.insert(id);
        Verdict::New
    }

    /// A channel record.
    pub fn channel(&mut self, id: u16, schema_id: u16) -> Verdict {
        if self.channels.contains(&id) {
            return Verdict::Known;
        }
        if schema_id != 0 && !self.schemas.contains(&schema_id) {
            self.channels_dropped += 1;
            return Verdict::Invalid;
        }
        self.channels.insert(id);
        Verdict::New
    }

    /// A message record (from a place that is trusted).
    pub fn message(&mut self, channel_id: u16) -> Verdict {
        if self.channels.contains(&channel_id) {
            self.messages_kept += 1;
            Verdict::New
        } else {
            self.messages_without_channel += 1;
            Verdict::Invalid
        }
    }

    /// Messages known to be lost: in dropped spans and without a channel.
    #[must_use]
    pub fn messages_dropped(&self) -> u64 {
        self.spans.iter().map(|s| s.messages_dropped).sum::<u64>() + self.messages_without_channel
    }

    /// Messages the summary's statistics list beyond those kept and those known to be lost.
    #[must_use]
    pub fn unaccounted(&self, statistics_messages: Option<u64>) -> u64 {
        statistics_messages.map_or(0, |n| {
            n.saturating_sub(self.messages_kept + self.messages_dropped())
        })
    }

    /// A chunk and its status: what to do with its records. Call [`Ledger::schema`], [`Ledger::channel`] and
    /// [`Ledger::message`] for the records of a kept chunk afterwards.
    pub fn chunk(
        &mut self,
        info: &ChunkInfo,
        items: &[ChunkItem],
        status: &ChunkStatus,
    ) -> ChunkTrust {
        self.settle();
        let messages = items
            .iter()
            .filter(|i| matches!(i.record, Record::Message { .. }))
            .count() as u64;
        let end = info.offset.saturating_add(info.record_len);
        match status {
            ChunkStatus::Ok => ChunkTrust::Keep,
            ChunkStatus::Truncated(d) => {
                self.push(d, info.offset, end, 0, messages);
                ChunkTrust::KeepDamaged
            }
            ChunkStatus::Bad(d) if d.kind == DamageKind::BadChunkCrc => {
                self.push(d, info.offset, end, 0, messages);
                ChunkTrust::KeepDamaged
            }
            ChunkStatus::Bad(d) => {
                self.chunks_dropped += 1;
                let span = self.push(d, info.offset, end, messages, 0);
                self.pending = Some(Pending {
                    span,
                    read: messages,
                    indexed: 0,
                    unknown: false,
                });
                ChunkTrust::Drop
            }
        }
    }

    /// A record outside any chunk. Returns whether it is one to keep (not a message index, not an unknown
    /// record).
    pub fn record(&mut self, offset: u64, len: u64, record: &Record<'_>) -> bool {
        match record {
            Record::MessageIndex(index) => {
                if let Some(p) = self.pending.as_mut() {
                    p.indexed += index.records.len() as u64;
                }
                false
            }
            Record::Unknown { opcode, .. } => {
                self.settle();
                let end = offset
                    .saturating_add(super::reader::scan::RECORD_PREFIX_LEN)
                    .saturating_add(len);
                self.spans.push(DamagedSpan {
                    start: offset,
                    end,
                    kind: DamageKind::BadRecord,
                    detail: format!(
                        "a record of unknown opcode {opcode:#04x} followed by message indexes: a chunk whose opcode byte is damaged"
                    ),
                    messages_dropped: 0,
                    messages_kept: 0,
                });
                self.pending = Some(Pending {
                    span: self.spans.len() - 1,
                    read: 0,
                    indexed: 0,
                    unknown: true,
                });
                false
            }
            _ => {
                self.settle();
                !matches!(record.opcode(), op::CHUNK_INDEX | op::DATA_END)
            }
        }
    }

    /// Damage outside a chunk's contents (from [`ScanVisitor::damage`]).
    pub fn damage(&mut self, damage: &Damage) {
        self.settle();
        let start = damage.at.offset;
        let end = match damage.kind {
            DamageKind::BadDataCrc | DamageKind::BadSummaryCrc => start,
            _ => damage
                .resumed_at
                .unwrap_or(self.file_len)
                .max(start.saturating_add(damage.skipped_bytes)),
        };
        self.push(damage, start, end, 0, 0);
    }

    /// Ends the scan: settles the last dropped chunk's count.
    pub fn finish(&mut self) {
        self.settle();
    }

    fn push(&mut self, d: &Damage, start: u64, end: u64, dropped: u64, kept: u64) -> usize {
        self.spans.push(DamagedSpan {
            start,
            end: end.min(self.file_len).max(start),
            kind: d.kind,
            detail: d.detail.clone(),
            messages_dropped: dropped,
            messages_kept: kept,
        });
        self.spans.len() - 1
    }

    /// The message indexes after a dropped chunk have all been seen: its count is final.
    fn settle(&mut self) {
        if let Some(p) = self.pending.take() {
            if p.unknown && p.indexed == 0 {
                // A private record of the writer's own, not a damaged chunk.
                self.spans.remove(p.span);
                return;
            }
            if p.unknown {
                self.chunks_dropped += 1;
            }
            self.spans[p.span].messages_dropped = p.read.max(p.indexed);
        }
    }
}

/// A record handed on by [`salvage_records`]: from the file (in file order) or, first, a schema or channel of
/// the summary (so that messages whose channel record was in a damaged chunk can still be kept).
#[derive(Debug)]
pub(crate) enum Salvaged<'a, 'r> {
    /// A record of the file, and whether the rules keep it (a repeated schema or channel, a message without
    /// channel and the like are handed on with `kept = false`: a reader counting records sees them all).
    File { record: &'a Record<'r>, kept: bool },
    /// A schema or channel of the summary, handed on before anything of the file.
    Seed(&'a Record<'r>),
}

/// How [`salvage_records`] ended.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub(crate) struct SalvageEnd {
    /// Damaged spans, in file order.
    pub spans: Vec<DamagedSpan>,
    /// Messages kept.
    pub messages_kept: u64,
    /// Messages known to be lost (in the spans, and without a channel).
    pub messages_dropped: u64,
    /// Messages the summary's statistics list beyond those kept and lost.
    pub messages_unaccounted: u64,
    /// The statistics' message count, when the summary could be read.
    pub statistics_messages: Option<u64>,
    /// Whether the consumer stopped the reading.
    #[serde(skip)]
    pub stopped: bool,
}

/// Reads `path` past any damage with the salvage rules and hands each record to `on_record` in file order
/// (summary schemas and channels first) until it returns `false`.
pub(crate) fn salvage_records(
    path: &Path,
    mut on_record: impl FnMut(Salvaged<'_, '_>) -> bool,
) -> Result<SalvageEnd, ReadError> {
    let mut file = McapFile::open(path)?;
    let summary = file.read_summary().ok().and_then(|s| s.summary);
    let mut visitor = Reader {
        ledger: Ledger::new(file.len()),
        on_record: &mut on_record,
        stopped: false,
    };
    if let Some(summary) = &summary {
        visitor.seed(summary);
    }
    file.scan(ScanOptions::SALVAGE, &mut visitor)?;
    visitor.ledger.finish();
    let statistics_messages = summary
        .as_ref()
        .and_then(|s| s.stats.as_ref())
        .map(|s| s.message_count);
    let ledger = visitor.ledger;
    Ok(SalvageEnd {
        messages_unaccounted: ledger.unaccounted(statistics_messages),
        messages_kept: ledger.messages_kept,
        messages_dropped: ledger.messages_dropped(),
        spans: ledger.spans,
        statistics_messages,
        stopped: visitor.stopped,
    })
}

struct Reader<'f, F> {
    ledger: Ledger,
    on_record: &'f mut F,
    stopped: bool,
}

impl<F: FnMut(Salvaged<'_, '_>) -> bool> Reader<'_, F> {
    fn seed(&mut self, summary: &mcap::Summary) {
        let mut schemas: Vec<_> = summary.schemas.values().collect();
        schemas.sort_by_key(|s| s.id);
        for s in schemas {
            if self.ledger.schema(s.id) == Verdict::New {
                let record = Record::Schema {
                    header: mcap::records::SchemaHeader {
                        id: s.id,
                        name: s.name.clone(),
                        encoding: s.encoding.clone(),
                    },
                    data: std::borrow::Cow::Borrowed(&s.data[..]),
                };
                self.hand_on_seed(&record);
            }
        }
        let mut channels: Vec<_> = summary.channels.values().collect();
        channels.sort_by_key(|c| c.id);
        for c in channels {
            let schema_id = c.schema.as_ref().map_or(0, |s| s.id);
            if self.ledger.channel(c.id, schema_id) == Verdict::New {
                let record = Record::Channel(mcap::records::Channel {
                    id: c.id,
                    schema_id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    metadata: c.metadata.clone(),
                });
                self.hand_on_seed(&record);
            }
        }
    }

    fn hand_on_seed(&mut self, record: &Record<'_>) {
        if !self.stopped && !(self.on_record)(Salvaged::Seed(record)) {
            self.stopped = true;
        }
    }

    /// Applies the rules to one trusted record and hands it on.
    fn trusted(&mut self, record: &Record<'_>) {
        let kept = match record {
            Record::Schema { header, .. } => self.ledger.schema(header.id) == Verdict::New,
            Record::Channel(c) => self.ledger.channel(c.id, c.schema_id) == Verdict::New,
            Record::Message { header, .. } => {
                self.ledger.message(header.channel_id) == Verdict::New
            }
            _ => true,
        };
        if !self.stopped && !(self.on_record)(Salvaged::File { record, kept }) {
            self.stopped = true;
        }
    }
}

impl<F: FnMut(Salvaged<'_, '_>) -> bool> ScanVisitor for Reader<'_, F> {
    fn record(&mut self, offset: u64, len: u64, record: &Record<'_>) {
        if self.ledger.record(offset, len, record) {
            self.trusted(record);
        }
    }

    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        if self.ledger.chunk(info, items, status) != ChunkTrust::Drop {
            for item in items {
                self.trusted(&item.record);
            }
        }
    }

    fn damage(&mut self, damage: &Damage) {
        self.ledger.damage(damage);
    }

    fn stopped(&self) -> bool {
        self.stopped
    }
}

/// Messages on `topic` by the statistics of the file's summary (0 when the summary has none for it).
pub fn count_messages_on(path: &Path, topic: &str) -> Result<u64, ReadError> {
    let mut file = McapFile::open(path)?;
    let Some(summary) = file.read_summary()?.summary else {
        return Ok(0);
    };
    let Some(stats) = &summary.stats else {
        return Ok(0);
    };
    Ok(summary
        .channels
        .values()
        .filter(|c| c.topic == topic)
        .map(|c| {
            stats
                .channel_message_counts
                .get(&c.id)
                .copied()
                .unwrap_or(0)
        })
        .sum())
}
