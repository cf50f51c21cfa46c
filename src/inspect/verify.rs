//! Inspect, recover read-back: the file `recover` wrote + what its rewriter says it wrote ([`Written`]) →
//! the record counts read back from the file, or the first way the file disagrees.
//!
//! Every record of the output is read again, with the data section and summary CRCs checked. Chunks the
//! rewriter built from loose records are decompressed, CRC checked and read record by record. Chunks it
//! copied as they were are not decompressed a second time: their bytes were decompressed and CRC checked when
//! they were read from the input, so the read-back checks that the record in the output is those bytes — its
//! header, its length and the CRC-32 of the whole record — and takes what they hold from the input's reading.
//! The message indexes after each chunk, the statistics and the chunk, attachment and metadata indexes of the
//! summary must be what was written.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use mcap::records::{Record, op};
use serde::Serialize;

use crate::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, McapFile, ScanOptions, ScanVisitor,
};
use crate::recording::rewriter::{Written, WrittenChunk, message_index_body};

use super::InspectError;

/// Records of each kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct RecordCounts {
    pub schemas: u64,
    pub channels: u64,
    pub messages: u64,
    pub attachments: u64,
    pub metadata: u64,
}

/// Reads the output `path` back and checks it against `written` (what the rewriter wrote) and `kept` (what
/// recover counted): the counts must match, plus the recover metadata record.
pub(super) fn verify(
    path: &Path,
    written: &Written,
    kept: &RecordCounts,
) -> Result<RecordCounts, InspectError> {
    let fail = |what: String| InspectError::Verify {
        path: path.to_owned(),
        what,
    };
    let mut file = McapFile::open(path)?;
    let summary = file
        .read_summary()?
        .summary
        .ok_or_else(|| fail("the output has no summary".into()))?;
    let mut reading = ReadBack::new(written);
    let end = file.scan(ScanOptions::STRICT, &mut reading)?;
    reading.end_of_data();
    if let Some(what) = reading.problem {
        return Err(fail(what));
    }
    if !end.clean {
        return Err(fail(
            "reading it back did not end cleanly at the end magic".into(),
        ));
    }
    let got = RecordCounts {
        schemas: reading.schemas.len() as u64,
        channels: reading.channels.len() as u64,
        messages: reading.message_counts.values().sum(),
        attachments: reading.attachment_offsets.len() as u64,
        // Without the recover metadata record the counts cannot match: `u64::MAX` makes sure they do not.
        metadata: (reading.metadata_offsets.len() as u64)
            .checked_sub(1)
            .unwrap_or(u64::MAX),
    };
    if got != *kept {
        return Err(fail(format!("wrote {kept:?}, read back {got:?}")));
    }
    let stats = summary
        .stats
        .as_ref()
        .ok_or_else(|| fail("the output has no statistics in its summary".into()))?;
    let mismatch = |what: &str| fail(format!("the summary's {what} are not what was written"));
    if *stats != written.statistics || stats.channel_message_counts != reading.message_counts {
        return Err(fail(format!(
            "the summary's statistics ({} messages) are not what was written or read back ({} messages)",
            stats.message_count, got.messages
        )));
    }
    if summary.chunk_indexes != written.chunk_indexes {
        return Err(mismatch("chunk indexes"));
    }
    let offsets = |indexes: &mut dyn Iterator<Item = u64>| indexes.collect::<Vec<_>>();
    if summary.attachment_indexes != written.attachment_indexes
        || offsets(&mut summary.attachment_indexes.iter().map(|a| a.offset))
            != reading.attachment_offsets
    {
        return Err(mismatch("attachment indexes"));
    }
    if summary.metadata_indexes != written.metadata_indexes
        || offsets(&mut summary.metadata_indexes.iter().map(|m| m.offset))
            != reading.metadata_offsets
    {
        return Err(mismatch("metadata indexes"));
    }
    if summary.schemas.len() as u64 != got.schemas || summary.channels.len() as u64 != got.channels
    {
        return Err(mismatch("schemas and channels"));
    }
    Ok(got)
}

/// The visitor of the read-back scan.
struct ReadBack<'w> {
    written: &'w Written,
    /// Chunks met so far (they must come in the order they were written).
    chunks_seen: usize,
    /// CRC of the message index bodies since the last chunk.
    indexes_crc: crc32fast::Hasher,
    body: Vec<u8>,
    in_summary: bool,
    schemas: BTreeSet<u16>,
    channels: BTreeSet<u16>,
    message_counts: BTreeMap<u16, u64>,
    attachment_offsets: Vec<u64>,
    metadata_offsets: Vec<u64>,
    /// The first disagreement.
    problem: Option<String>,
}

impl<'w> ReadBack<'w> {
    fn new(written: &'w Written) -> Self {
        Self {
            written,
            chunks_seen: 0,
            indexes_crc: crc32fast::Hasher::new(),
            body: Vec::new(),
            in_summary: false,
            schemas: BTreeSet::new(),
            channels: BTreeSet::new(),
            message_counts: BTreeMap::new(),
            attachment_offsets: Vec::new(),
            metadata_offsets: Vec::new(),
            problem: None,
        }
    }

    fn fail(&mut self, what: String) {
        self.problem.get_or_insert(what);
    }

    /// The chunk written at `offset`, if one was.
    fn written_at(&self, offset: u64) -> Option<&'w WrittenChunk> {
        let chunks = &self.written.chunks;
        chunks
            .binary_search_by_key(&offset, |c| c.offset)
            .ok()
            .map(|i| &chunks[i])
    }

    /// Checks the message indexes since the last chunk, then takes `info` as the next chunk: it must be the
    /// next one written, at the same offset, of the same length, with the same header.
    fn next_chunk(&mut self, info: &ChunkInfo) -> Option<&'w WrittenChunk> {
        self.check_message_indexes();
        let expected = self.written.chunks.get(self.chunks_seen);
        self.chunks_seen += 1;
        match expected {
            Some(w)
                if w.offset == info.offset
                    && w.record_len == info.record_len
                    && info.header.as_ref() == Some(&w.header) =>
            {
                Some(w)
            }
            _ => {
                self.fail(format!(
                    "the chunk at byte offset {} is not the chunk written there",
                    info.offset
                ));
                None
            }
        }
    }

    /// The message index records after the previous chunk must be the ones written after it.
    fn check_message_indexes(&mut self) {
        let crc = std::mem::take(&mut self.indexes_crc).finalize();
        if let Some(previous) = self.chunks_seen.checked_sub(1)
            && let Some(w) = self.written.chunks.get(previous)
            && w.message_indexes_crc != crc
        {
            let offset = w.offset;
            self.fail(format!(
                "the message indexes after the chunk at byte offset {offset} are not what was written"
            ));
        }
    }

    /// The end of the data section (or of the scan): the last chunk's message indexes, and every chunk met.
    fn end_of_data(&mut self) {
        if self.in_summary {
            return;
        }
        self.in_summary = true;
        self.check_message_indexes();
        if self.chunks_seen != self.written.chunks.len() {
            let (seen, expected) = (self.chunks_seen, self.written.chunks.len());
            self.fail(format!("read back {seen} chunks, wrote {expected}"));
        }
    }

    fn take(&mut self, offset: u64, record: &Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id);
            }
            Record::Channel(c) => {
                self.channels.insert(c.id);
            }
            Record::Message { header, .. } => {
                *self.message_counts.entry(header.channel_id).or_default() += 1;
            }
            Record::Attachment { .. } => self.attachment_offsets.push(offset),
            Record::Metadata(_) => self.metadata_offsets.push(offset),
            _ => {}
        }
    }
}

impl ScanVisitor for ReadBack<'_> {
    fn record(&mut self, offset: u64, _len: u64, record: &Record<'_>) {
        if self.in_summary {
            return;
        }
        match record {
            Record::MessageIndex(index) => {
                self.body.clear();
                message_index_body(&mut self.body, index);
                self.indexes_crc.update(&self.body);
            }
            Record::DataEnd(_) => {
                if offset != self.written.data_end_offset {
                    self.fail(format!(
                        "the data end record is at byte offset {offset}, it was written at {}",
                        self.written.data_end_offset
                    ));
                }
                self.end_of_data();
            }
            other => self.take(offset, other),
        }
    }

    fn expand(&mut self, info: &ChunkInfo) -> bool {
        // Copied chunks are checked by their bytes; anything else (a built chunk, or a chunk that was not
        // written there at all) is read in full.
        self.written_at(info.offset)
            .is_none_or(|w| w.copied.is_none())
    }

    fn unexpanded_chunk(&mut self, info: &ChunkInfo, record: &[u8]) {
        let Some(w) = self.next_chunk(info) else {
            return;
        };
        let copied = w
            .copied
            .as_ref()
            .expect("invariant: only copied chunks are left unexpanded");
        if crc32fast::hash(record) != copied.record_crc {
            self.fail(format!(
                "the chunk at byte offset {} is not the bytes copied from the input",
                info.offset
            ));
            return;
        }
        self.schemas.extend(&copied.schema_ids);
        self.channels.extend(&copied.channel_ids);
        for (&id, &n) in &copied.message_counts {
            *self.message_counts.entry(id).or_default() += n;
        }
    }

    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        if self.next_chunk(info).is_none() {
            return;
        }
        if let ChunkStatus::Truncated(d) | ChunkStatus::Bad(d) = status {
            self.fail(format!("{:?} at {}: {}", d.kind, d.at, d.detail));
            return;
        }
        for item in items {
            if item.record.opcode() == op::MESSAGE_INDEX {
                continue;
            }
            self.take(item.at.offset, &item.record);
        }
    }

    fn damage(&mut self, damage: &Damage) {
        self.fail(format!(
            "reading it back met damage: {:?} at {}: {}",
            damage.kind, damage.at, damage.detail
        ));
    }
}
