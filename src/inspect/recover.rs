//! Inspect, recover: a damaged MCAP file → a valid, indexed MCAP file (zstd chunks) holding every intact
//! schema, channel, message, attachment and metadata record, verified by reading it back, and a
//! [`RecoverReport`] saying what was dropped.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{ChunkHeader, Record, SchemaHeader};
use serde::{Deserialize, Serialize};

use crate::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, McapFile, ScanOptions, ScanVisitor,
};
use crate::recording::rewriter::{RewriteOptions, Rewriter};
use crate::recording::salvage::{ChunkTrust, DamagedSpan, Ledger, Verdict};
use crate::schema::topics::RECOVER_METADATA_NAME;

use super::InspectError;
pub(crate) use super::verify::RecordCounts;
use super::verify::verify;

/// How `recover` runs (written into the output as the `snakefarm.recover` metadata record).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecoverConfig {
    pub input: PathBuf,
    pub output: PathBuf,
    /// zstd level of the output's chunks.
    pub zstd_level: u32,
    /// Target uncompressed chunk size of the output, in bytes.
    pub chunk_size_bytes: u64,
}

/// What could not be kept.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Dropped {
    /// Chunks whose CRC or decompression failed.
    pub chunks: u64,
    /// Messages known to be lost: those read from damaged chunks (or listed by the message indexes after
    /// them, when that is more), and messages whose channel was lost.
    pub messages: u64,
    /// Of those, messages whose channel definition was lost or conflicting.
    pub messages_without_channel: u64,
    /// Schema and channel records that could not be added (id 0, conflicting, unknown schema).
    pub schemas: u64,
    pub channels: u64,
    /// Top-level records that did not parse (attachments with bad CRCs included).
    pub records: u64,
    /// Bytes that were skipped while looking for the next valid record.
    pub bytes_skipped: u64,
    /// Messages the input's statistics list beyond those kept and those known to be lost (a chunk that was
    /// read past without any trace of its messages).
    pub messages_unaccounted: u64,
    /// The file was cut off: whatever followed the cut is unknown.
    pub truncated: bool,
}

impl Dropped {
    /// Whether anything was lost.
    #[must_use]
    pub fn any(&self) -> bool {
        *self != Dropped::default()
    }
}

/// What recover did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecoverReport {
    pub config: RecoverConfig,
    /// Records written to the output (the `snakefarm.recover` metadata record not counted).
    pub kept: RecordCounts,
    /// Messages kept from a chunk cut off by the end of the file (exact, but without a CRC to check).
    pub messages_from_truncated_chunks: u64,
    pub dropped: Dropped,
    /// Message count of the input's statistics record, when its summary could be read.
    pub input_statistics_messages: Option<u64>,
    /// Damage met in the input, in file order.
    pub damage: Vec<Damage>,
    /// The damaged byte ranges of the input and what each cost (the salvage rules' account, shared with
    /// `convert`).
    pub damaged_spans: Vec<DamagedSpan>,
    /// What reading the output back found (equal to `kept`, or recover fails).
    pub verified: RecordCounts,
}

/// Recovers `config.input` into `config.output`.
///
/// Intact chunks are copied as they are (no recompression); only the records salvaged from damaged chunks
/// and records outside chunks are chunked anew. The output is read back before it takes its name: chunks
/// built here are decompressed again, copied ones are compared with the input's bytes (see [`verify`]).
pub fn recover_file(config: &RecoverConfig) -> Result<RecoverReport, InspectError> {
    recover_with(config, |_| Ok(()))
}

/// [`recover_file`], calling `before_read_back` on the finished temporary output before it is read back (the
/// tests damage it there).
fn recover_with(
    config: &RecoverConfig,
    before_read_back: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<RecoverReport, InspectError> {
    let mut input = McapFile::open(&config.input)?;
    let summary = input.read_summary().ok().and_then(|s| s.summary);
    let header = input.read_header().ok();
    let tmp = temp_path(&config.output);
    let write_err = |source: std::io::Error| InspectError::Write {
        path: tmp.clone(),
        source: source.into(),
    };
    let out = fs_err::File::create(&tmp).map_err(write_err)?;
    let result = (|| {
        let writer = Rewriter::new(
            BufWriter::with_capacity(1 << 20, out),
            RewriteOptions {
                profile: header.as_ref().map_or(String::new(), |h| h.profile.clone()),
                library: format!("snakefarm {} recover", env!("CARGO_PKG_VERSION")),
                zstd_level: i32::try_from(config.zstd_level).unwrap_or(i32::MAX),
                chunk_size_bytes: config.chunk_size_bytes,
            },
        )
        .map_err(write_err)?;
        let mut salvage = Salvage {
            writer,
            ledger: Ledger::new(input.len()),
            report_counts: RecordCounts::default(),
            from_truncated: 0,
            dropped: Dropped::default(),
            damage: Vec::new(),
            error: None,
        };
        if let Some(summary) = &summary {
            salvage.seed(summary);
        }
        input.scan(ScanOptions::SALVAGE, &mut salvage)?;
        if salvage.report_counts == RecordCounts::default()
            && Damage::no_magic(input.len(), &salvage.damage)
            && let Some(what) = Damage::not_mcap(input.len(), &salvage.damage)
        {
            return Err(InspectError::NotMcap {
                path: config.input.clone(),
                what,
            });
        }
        salvage.ledger.finish();
        let statistics_messages = summary
            .as_ref()
            .and_then(|s| s.stats.as_ref())
            .map(|s| s.message_count);
        salvage.settle_dropped(statistics_messages);
        if let Some(source) = salvage.error.take() {
            return Err(write_err(source));
        }
        let mut meta = BTreeMap::new();
        meta.insert(
            "config".to_owned(),
            serde_json::to_string(config).expect("invariant: the config serializes"),
        );
        meta.insert(
            "snakefarm_version".to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        );
        salvage
            .writer
            .metadata(&mcap::records::Metadata {
                name: RECOVER_METADATA_NAME.to_owned(),
                metadata: meta,
            })
            .map_err(write_err)?;
        let (out, written) = salvage.writer.finish().map_err(write_err)?;
        out.into_inner()
            .map_err(|e| write_err(e.into_error()))?
            .sync_all()
            .map_err(write_err)?;
        before_read_back(&tmp).map_err(write_err)?;
        let verified = verify(&tmp, &written, &salvage.report_counts)?;
        Ok(RecoverReport {
            config: config.clone(),
            kept: salvage.report_counts,
            messages_from_truncated_chunks: salvage.from_truncated,
            dropped: salvage.dropped,
            input_statistics_messages: statistics_messages,
            damage: salvage.damage,
            damaged_spans: salvage.ledger.spans,
            verified,
        })
    })();
    match result {
        Ok(report) => {
            if let Err(source) = fs_err::rename(&tmp, &config.output) {
                let _ = fs_err::remove_file(&tmp);
                return Err(InspectError::Write {
                    path: config.output.clone(),
                    source: source.into(),
                });
            }
            Ok(report)
        }
        Err(e) => {
            let _ = fs_err::remove_file(&tmp);
            Err(e)
        }
    }
}

/// The temporary file next to `output` that becomes `output` once verified (those of dead runs are removed
/// first).
fn temp_path(output: &Path) -> PathBuf {
    crate::scratch::remove_dead(output, "recover", ".tmp");
    crate::scratch::sibling(output, "recover", ".tmp")
}

struct Salvage<W: std::io::Write + std::io::Seek> {
    writer: Rewriter<W>,
    /// What is kept and what is lost (the rules `convert` reads damaged files by, too).
    ledger: Ledger,
    report_counts: RecordCounts,
    from_truncated: u64,
    dropped: Dropped,
    damage: Vec<Damage>,
    error: Option<std::io::Error>,
}

impl<W: std::io::Write + std::io::Seek> Salvage<W> {
    /// Adds the schemas and channels of the input's summary first, so that messages whose channel record was
    /// in a damaged chunk can still be kept.
    fn seed(&mut self, summary: &mcap::Summary) {
        let mut schemas: Vec<_> = summary.schemas.values().collect();
        schemas.sort_by_key(|s| s.id);
        for s in schemas {
            let header = SchemaHeader {
                id: s.id,
                name: s.name.clone(),
                encoding: s.encoding.clone(),
            };
            self.add_schema(&header, &s.data);
        }
        let mut channels: Vec<_> = summary.channels.values().collect();
        channels.sort_by_key(|c| c.id);
        for c in channels {
            let record = mcap::records::Channel {
                id: c.id,
                schema_id: c.schema.as_ref().map_or(0, |s| s.id),
                topic: c.topic.clone(),
                message_encoding: c.message_encoding.clone(),
                metadata: c.metadata.clone(),
            };
            self.add_channel(&record);
        }
    }

    /// Keeps the first schema with each id (id 0 is invalid).
    fn add_schema(&mut self, header: &SchemaHeader, data: &[u8]) {
        if self.ledger.schema(header.id) == Verdict::New {
            self.writer.declare_schema(header, data);
            self.report_counts.schemas += 1;
        }
    }

    /// Keeps the first channel with each id, when its schema is known (or 0).
    fn add_channel(&mut self, c: &mcap::records::Channel) {
        if self.ledger.channel(c.id, c.schema_id) == Verdict::New {
            self.writer.declare_channel(c);
            self.report_counts.channels += 1;
        }
    }

    /// The ledger's account of what was lost, in the report's terms.
    fn settle_dropped(&mut self, statistics_messages: Option<u64>) {
        let l = &self.ledger;
        self.dropped.chunks = l.chunks_dropped;
        self.dropped.messages_unaccounted = l.unaccounted(statistics_messages);
        self.dropped.messages = l.messages_dropped() + self.dropped.messages_unaccounted;
        self.dropped.messages_without_channel = l.messages_without_channel;
        self.dropped.schemas = l.schemas_dropped;
        self.dropped.channels = l.channels_dropped;
    }

    fn keep(&mut self, record: &Record<'_>) -> bool {
        if self.error.is_some() {
            return false;
        }
        let result = match record {
            Record::Schema { header, data } => {
                self.add_schema(header, data);
                Ok(())
            }
            Record::Channel(c) => {
                self.add_channel(c);
                Ok(())
            }
            Record::Message { header, data } => {
                if self.ledger.message(header.channel_id) != Verdict::New {
                    return false;
                }
                self.report_counts.messages += 1;
                self.writer.message(header, data)
            }
            Record::Attachment { header, data, .. } => {
                self.report_counts.attachments += 1;
                self.writer.attachment(header, data)
            }
            Record::Metadata(m) => {
                self.report_counts.metadata += 1;
                self.writer.metadata(m)
            }
            _ => return false,
        };
        if let Err(e) = result {
            self.error = Some(e);
            return false;
        }
        matches!(record, Record::Message { .. })
    }

    /// Whether an intact chunk can be copied as it is: every schema and channel it defines is new and valid
    /// or the same as the one already kept, every message's channel is known when the message comes, and the
    /// header's time bounds are those of its messages. Anything else goes record by record.
    fn copyable(&self, header: Option<&ChunkHeader>, items: &[ChunkItem]) -> bool {
        let Some(header) = header else {
            return false;
        };
        let mut schemas: Vec<(&SchemaHeader, &[u8])> = Vec::new();
        let mut channels: Vec<&mcap::records::Channel> = Vec::new();
        let mut bounds: Option<(u64, u64)> = None;
        for item in items {
            match &item.record {
                Record::Schema { header, data } => {
                    let known = self
                        .writer
                        .schema(header.id)
                        .or_else(|| schemas.iter().find(|(h, _)| h.id == header.id).copied());
                    match known {
                        Some((h, d)) if h == header && d == &data[..] => {}
                        Some(_) => return false,
                        None if header.id == 0 => return false,
                        None => schemas.push((header, data)),
                    }
                }
                Record::Channel(c) => {
                    let known = self
                        .writer
                        .channel(c.id)
                        .or_else(|| channels.iter().find(|k| k.id == c.id).copied());
                    match known {
                        Some(k) if k == c => {}
                        Some(_) => return false,
                        None => {
                            let schema_known = c.schema_id == 0
                                || self.writer.has_schema(c.schema_id)
                                || schemas.iter().any(|(h, _)| h.id == c.schema_id);
                            if !schema_known {
                                return false;
                            }
                            channels.push(c);
                        }
                    }
                }
                Record::Message { header, .. } => {
                    let known = self.writer.channel(header.channel_id).is_some()
                        || channels.iter().any(|c| c.id == header.channel_id);
                    if !known {
                        return false;
                    }
                    let t = header.log_time;
                    bounds = Some(bounds.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                }
                _ => return false,
            }
        }
        bounds.is_none_or(|(a, b)| a == header.message_start_time && b == header.message_end_time)
    }

    /// Copies an intact chunk as it is (see [`Salvage::copyable`]).
    fn copy_chunk(&mut self, header: &ChunkHeader, record: &[u8], items: &[ChunkItem]) {
        for item in items {
            match &item.record {
                Record::Schema { header, data } => self.add_schema(header, data),
                Record::Channel(c) => self.add_channel(c),
                Record::Message { header, .. } => {
                    let verdict = self.ledger.message(header.channel_id);
                    debug_assert_eq!(verdict, Verdict::New, "invariant: copyable");
                    self.report_counts.messages += 1;
                }
                _ => {}
            }
        }
        if let Err(e) = self.writer.copy_chunk(record, header, items) {
            self.error = Some(e);
        }
    }
}

impl<W: std::io::Write + std::io::Seek> ScanVisitor for Salvage<W> {
    fn record(&mut self, offset: u64, len: u64, record: &Record<'_>) {
        if self.ledger.record(offset, len, record) {
            self.keep(record);
        }
    }

    fn chunk_record(
        &mut self,
        info: &ChunkInfo,
        record: &[u8],
        items: &[ChunkItem],
        status: &ChunkStatus,
    ) {
        if *status == ChunkStatus::Ok
            && self.error.is_none()
            && self.copyable(info.header.as_ref(), items)
        {
            let trust = self.ledger.chunk(info, items, status);
            debug_assert_eq!(trust, ChunkTrust::Keep, "invariant: the status is Ok");
            let header = info
                .header
                .as_ref()
                .expect("invariant: copyable chunks have a header");
            self.copy_chunk(header, record, items);
            return;
        }
        self.chunk(info, items, status);
    }

    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        let trust = self.ledger.chunk(info, items, status);
        if trust != ChunkTrust::Drop {
            let truncated = matches!(status, ChunkStatus::Truncated(_));
            for item in items {
                if self.keep(&item.record) && truncated {
                    self.from_truncated += 1;
                }
            }
        }
        match status {
            ChunkStatus::Ok => {}
            ChunkStatus::Truncated(d) => {
                self.dropped.truncated = true;
                self.damage.push(d.clone());
            }
            ChunkStatus::Bad(d) => self.damage.push(d.clone()),
        }
    }
    fn damage(&mut self, damage: &Damage) {
        use crate::recording::reader::DamageKind as K;
        self.ledger.damage(damage);
        self.dropped.bytes_skipped += damage.skipped_bytes;
        match damage.kind {
            K::Truncated | K::RecordPastEnd => self.dropped.truncated = true,
            K::BadRecord | K::BadAttachmentCrc => self.dropped.records += 1,
            _ => {}
        }
        self.damage.push(damage.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mcap::records::MessageHeader;

    /// Two channels, 2,000 messages, in 8 KiB zstd chunks (`chunked`) or all outside chunks.
    fn sample(path: &Path, chunked: bool) {
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .use_chunks(chunked)
            .chunk_size(Some(8 * 1024))
            .create(std::io::BufWriter::new(
                std::fs::File::create(path).unwrap(),
            ))
            .unwrap();
        let schema = w.add_schema("Blob", "jsonschema", b"{}").unwrap();
        let none = BTreeMap::new();
        let channels = [
            w.add_channel(schema, "/a", "json", &none).unwrap(),
            w.add_channel(schema, "/b", "json", &none).unwrap(),
        ];
        for i in 0..2000u32 {
            let t = u64::from(i) * 1_000;
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: channels[(i % 2) as usize],
                    sequence: i,
                    log_time: t,
                    publish_time: t,
                },
                format!(r#"{{"i":{i},"pad":"{}"}}"#, "x".repeat((i % 50) as usize)).as_bytes(),
            )
            .unwrap();
        }
        w.finish().unwrap();
    }

    fn config(dir: &Path, input: &Path) -> RecoverConfig {
        RecoverConfig {
            input: input.to_owned(),
            output: dir.join("out.mcap"),
            zstd_level: 1,
            chunk_size_bytes: 16 * 1024,
        }
    }

    /// The output's summary, and the offset of its data end record.
    fn layout(path: &Path) -> (mcap::Summary, u64) {
        let bytes = std::fs::read(path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let footer_at = bytes.len() - 8 - 29;
        let summary_start =
            u64::from_le_bytes(bytes[footer_at + 9..footer_at + 17].try_into().unwrap());
        (summary, summary_start - 13)
    }

    fn flip(path: &Path, offset: u64) {
        let mut bytes = std::fs::read(path).unwrap();
        bytes[usize::try_from(offset).unwrap()] ^= 0x5a;
        std::fs::write(path, bytes).unwrap();
    }

    /// Rewrites the data end record's CRC so that it matches the (damaged) data section again: only the
    /// read-back's own checks can then tell.
    fn fix_data_crc(path: &Path) {
        let (_, data_end) = layout(path);
        let mut bytes = std::fs::read(path).unwrap();
        let at = usize::try_from(data_end).unwrap();
        assert_eq!(bytes[at], mcap::records::op::DATA_END);
        let crc = crc32fast::hash(&bytes[..at]);
        bytes[at + 9..at + 13].copy_from_slice(&crc.to_le_bytes());
        std::fs::write(path, bytes).unwrap();
    }

    fn verify_error(r: Result<RecoverReport, InspectError>) -> String {
        match r {
            Err(InspectError::Verify { what, .. }) => what,
            other => panic!("expected a verification failure, got {other:?}"),
        }
    }

    #[test]
    fn copied_chunks_are_verified_without_decompressing_them() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap");
        sample(&input, true);
        let config = config(dir.path(), &input);
        let mut chunks = 0;
        let r = recover_with(&config, |tmp| {
            chunks = layout(tmp).0.chunk_indexes.len();
            Ok(())
        })
        .unwrap();
        assert!(chunks > 5, "the sample has many chunks, got {chunks}");
        assert_eq!(r.kept, r.verified);
        assert_eq!(r.verified.messages, 2000);
        assert_eq!((r.verified.schemas, r.verified.channels), (1, 2));
        assert!(!r.dropped.any());
        // Every chunk of the output is the input's, byte for byte.
        let input_bytes = std::fs::read(&input).unwrap();
        let output_bytes = std::fs::read(&config.output).unwrap();
        let (summary, _) = layout(&config.output);
        for ci in &summary.chunk_indexes {
            let at = usize::try_from(ci.chunk_start_offset).unwrap();
            let record = &output_bytes[at..at + usize::try_from(ci.chunk_length).unwrap()];
            assert!(
                input_bytes.windows(record.len()).any(|w| w == record),
                "chunk at {at} was copied"
            );
        }
    }

    #[test]
    fn a_flipped_byte_in_a_copied_chunk_fails_the_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap");
        sample(&input, true);
        let config = config(dir.path(), &input);
        let damage = |fix_crc: bool| {
            move |tmp: &Path| {
                let (summary, _) = layout(tmp);
                let ci = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
                // Inside the compressed bytes, past the header.
                flip(tmp, ci.chunk_start_offset + ci.chunk_length - 20);
                if fix_crc {
                    fix_data_crc(tmp);
                }
                Ok(())
            }
        };
        // The comparison with the input's bytes comes before the data section CRC (checked at its end) ...
        let what = verify_error(recover_with(&config, damage(false)));
        assert!(
            what.contains("is not the bytes copied from the input"),
            "{what}"
        );
        // ... and does not lean on it: with that CRC made to match, the flip is still found.
        let what = verify_error(recover_with(&config, damage(true)));
        assert!(
            what.contains("is not the bytes copied from the input"),
            "{what}"
        );
        assert!(
            !config.output.exists(),
            "a failed read-back leaves no output"
        );
    }

    #[test]
    fn a_changed_chunk_header_or_message_index_fails_the_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap");
        sample(&input, true);
        let config = config(dir.path(), &input);
        // The chunk's message end time (bytes 9 + 8 .. 9 + 16 of the record).
        let what = verify_error(recover_with(&config, |tmp| {
            let (summary, _) = layout(tmp);
            flip(tmp, summary.chunk_indexes[1].chunk_start_offset + 9 + 8);
            fix_data_crc(tmp);
            Ok(())
        }));
        assert!(what.contains("is not the chunk written there"), "{what}");
        // A log time in the first message index after a chunk.
        let what = verify_error(recover_with(&config, |tmp| {
            let (summary, _) = layout(tmp);
            let ci = &summary.chunk_indexes[2];
            let index_at = ci.message_index_offsets.values().min().unwrap();
            flip(tmp, index_at + 9 + 2 + 4);
            fix_data_crc(tmp);
            Ok(())
        }));
        assert!(what.contains("message indexes after the chunk"), "{what}");
    }

    #[test]
    fn chunks_built_from_loose_messages_are_read_back_in_full() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("loose.mcap");
        sample(&input, false);
        let config = config(dir.path(), &input);
        let r = recover_file(&config).unwrap();
        assert_eq!(r.verified.messages, 2000);
        assert!(layout(&config.output).0.chunk_indexes.len() > 1);
        let what = verify_error(recover_with(&config, |tmp| {
            let (summary, _) = layout(tmp);
            let ci = &summary.chunk_indexes[0];
            flip(tmp, ci.chunk_start_offset + ci.chunk_length / 2);
            fix_data_crc(tmp);
            Ok(())
        }));
        assert!(
            what.contains("BadChunkCrc") || what.contains("BadChunkData"),
            "{what}"
        );
    }
}
