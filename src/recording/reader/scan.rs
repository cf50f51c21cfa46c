//! Recording reader, scan: any MCAP byte stream → every record in file order with its byte offset, chunks
//! expanded, damage reported (and, on request, read past by resynchronising on the next valid record).
//!
//! Framing is the `mcap` crate's sans-io [`LinearReader`]: top-level records are read with `emit_chunks`, and
//! each chunk is expanded by a second `LinearReader` over that one chunk record, so every record inside a
//! chunk comes with its exact uncompressed offset and the chunk CRC is checked before its records are handed
//! on. Resynchronisation (which the crate leaves to the application) looks for the next offset where a
//! record header is plausible, the record parses, and the record after it is plausible too.
//!
//! A file (rather than a stream: [`scan_at`], what [`super::McapFile::scan`] does) has its data section framed
//! by reading the record headers where they are (module `framed`): the pool tasks read the chunks themselves, and
//! `LinearReader` takes over at the data end record or at the first irregular record, so the visitor sees the
//! same calls either way.

use std::io::{Read, Seek, SeekFrom};

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::{Deserialize, Serialize};

use super::Location;
mod chunk;
mod framed;

use chunk::{Batch, CHUNK_FIXED_HEADER_LEN};
pub use chunk::{MAX_CHUNK_UNCOMPRESSED_BYTES, expand_chunk};
pub use framed::{MappedFile, ReadAt};

/// Opcode + record length prefix of every MCAP record.
pub(crate) const RECORD_PREFIX_LEN: u64 = 9;
/// Length of the magic bytes at each end of a file.
pub(crate) const MAGIC_LEN: u64 = 8;
/// How much the scanner reads from the source per request.
const READ_SIZE: usize = 256 * 1024;
/// Bytes examined per window while looking for the next valid record.
const RESYNC_WINDOW: usize = 1024 * 1024;

/// What a scan does besides reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ScanOptions {
    /// Check the data section, summary section and chunk CRCs.
    pub validate_crcs: bool,
    /// After damage, look for the next valid record and go on from there (recover); otherwise stop.
    pub resync: bool,
    /// Stop at the data end record: the summary section is not read.
    pub stop_at_data_end: bool,
}

impl ScanOptions {
    /// Every check, stop at the first damage, read the summary too (doctor, inspect without summary).
    pub const STRICT: Self = Self {
        validate_crcs: true,
        resync: false,
        stop_at_data_end: false,
    };
    /// Every check, read past damage, data section only (recover).
    pub(crate) const SALVAGE: Self = Self {
        validate_crcs: true,
        resync: true,
        stop_at_data_end: true,
    };
}

/// The kind of damage a scan met.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DamageKind {
    /// The file does not start with the MCAP magic.
    BadStartMagic,
    /// The file does not end with the MCAP magic after the footer.
    BadEndMagic,
    /// Bytes follow the end magic.
    BytesAfterEndMagic,
    /// The file ends inside a record, or before the footer.
    Truncated,
    /// A record's length points past the end of the file.
    RecordPastEnd,
    /// A record's framing is fine but its fields do not parse (bad length inside, bad UTF-8, ...).
    BadRecord,
    /// The data section CRC in the data end record does not match.
    BadDataCrc,
    /// The summary section CRC in the footer does not match.
    BadSummaryCrc,
    /// A chunk's uncompressed CRC does not match.
    BadChunkCrc,
    /// A chunk cannot be decompressed, or its records do not fit it.
    BadChunkData,
    /// A chunk uses a compression this reader does not have.
    UnsupportedCompression,
    /// An attachment's CRC does not match.
    BadAttachmentCrc,
}

impl DamageKind {
    /// The name serde writes (snake case), for records that keep the kind as text.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            DamageKind::BadStartMagic => "bad_start_magic",
            DamageKind::BadEndMagic => "bad_end_magic",
            DamageKind::BytesAfterEndMagic => "bytes_after_end_magic",
            DamageKind::Truncated => "truncated",
            DamageKind::RecordPastEnd => "record_past_end",
            DamageKind::BadRecord => "bad_record",
            DamageKind::BadDataCrc => "bad_data_crc",
            DamageKind::BadSummaryCrc => "bad_summary_crc",
            DamageKind::BadChunkCrc => "bad_chunk_crc",
            DamageKind::BadChunkData => "bad_chunk_data",
            DamageKind::UnsupportedCompression => "unsupported_compression",
            DamageKind::BadAttachmentCrc => "bad_attachment_crc",
        }
    }
}

/// Damage met while scanning, where it is, and what the scan did about it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Damage {
    pub kind: DamageKind,
    /// Where the damaged record (or byte) is.
    pub at: Location,
    /// The reader's own words.
    pub detail: String,
    /// Where reading went on, if it did.
    pub resumed_at: Option<u64>,
    /// Bytes between the damage and the place reading went on that were not read as records.
    pub skipped_bytes: u64,
}

impl Damage {
    /// Why a file with this damage is not an MCAP file at all (rather than a damaged one): it is empty, or
    /// its first bytes are not the MCAP magic. `inspect`, `doctor`, `cat` and `recover` fail on such a file
    /// (exit 1) when nothing could be read past it.
    #[must_use]
    pub fn not_mcap(file_len: u64, damage: &[Damage]) -> Option<&'static str> {
        if file_len == 0 {
            return Some("the file is empty (0 bytes)");
        }
        if damage.iter().any(|d| d.kind == DamageKind::BadStartMagic) {
            return Some("it does not start with the MCAP magic");
        }
        damage
            .iter()
            .any(|d| d.kind == DamageKind::Truncated && d.at.offset < 16)
            .then_some("it ends inside the MCAP header")
    }

    /// Whether a file with this damage has no sign of being MCAP at all: it is empty or does not start with
    /// the magic (a file cut inside its header still has the magic, and `recover` makes a valid empty file
    /// of it).
    #[must_use]
    pub(crate) fn no_magic(file_len: u64, damage: &[Damage]) -> bool {
        file_len == 0 || damage.iter().any(|d| d.kind == DamageKind::BadStartMagic)
    }
}

/// A chunk as the scan saw it.
#[derive(Debug, Clone)]
pub struct ChunkInfo {
    /// Offset of the chunk record (its opcode byte).
    pub offset: u64,
    /// Length of the whole record, prefix included, as far as it is in the file.
    pub record_len: u64,
    /// The header, when it parsed.
    pub header: Option<mcap::records::ChunkHeader>,
}

/// A record inside a chunk with its offset in the chunk's uncompressed records (borrowed from the chunk's
/// decompressed bytes for as long as the visitor call lasts).
#[derive(Debug)]
pub struct ChunkItem<'a> {
    pub at: Location,
    /// Length of the record body (without the 9-byte prefix).
    pub len: u64,
    pub record: Record<'a>,
}

/// Whether a chunk's records can be trusted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChunkStatus {
    /// The CRC matched (or was 0) and every record parsed.
    Ok,
    /// The chunk is cut off by the end of the file; the records given were decoded from the bytes that are
    /// there (a prefix of the chunk's records, exact, but its CRC could not be checked).
    Truncated(Damage),
    /// The chunk is damaged; the records given (if any) are not to be trusted. For
    /// [`DamageKind::BadChunkCrc`], the records given are every record of the chunk, each of which parsed:
    /// only the stored CRC may be wrong (salvage keeps them, see [`crate::recording::salvage`]).
    Bad(Damage),
}

/// What a [`ChunkWorker`] made of one chunk, handed back to its visitor in file order
/// ([`ScanVisitor::worked_chunk`]); the visitor downcasts it to the type its worker returns.
pub type ChunkWork = Box<dyn std::any::Any + Send>;

/// The part of a visitor's work on a chunk that runs on the rayon pool, in the same task that decompressed
/// and parsed the chunk, several chunks at once (a visitor offers one through [`ScanVisitor::chunk_worker`]).
/// It sees the visitor as it was when the chunks of the current batch were read: everything before them has
/// been handed on, nothing of them.
pub trait ChunkWorker: Sync {
    /// Works on one expanded chunk. `None` (with no effect) when the chunk has to go the ordinary way, through
    /// [`ScanVisitor::chunk_record`] on the calling thread, in file order: for records the worker cannot
    /// handle without what the chunks before it in the batch hold (a channel defined there), or damage.
    fn work(
        &self,
        info: &ChunkInfo,
        items: &[ChunkItem<'_>],
        status: &ChunkStatus,
    ) -> Option<ChunkWork>;
}

/// Receives what a scan reads, in file order.
pub trait ScanVisitor {
    /// A record outside any chunk (never a chunk itself). `len` is the body length.
    fn record(&mut self, offset: u64, len: u64, record: &Record<'_>);
    /// A chunk, its records, and whether they can be trusted.
    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus);
    /// A chunk with its whole record as it is in the file (`record`: opcode, length and body; cut short for a
    /// chunk cut off by the end of the file). Calls [`ScanVisitor::chunk`] unless overridden.
    fn chunk_record(
        &mut self,
        info: &ChunkInfo,
        record: &[u8],
        items: &[ChunkItem],
        status: &ChunkStatus,
    ) {
        let _ = record;
        self.chunk(info, items, status);
    }
    /// Damage outside a chunk's contents.
    fn damage(&mut self, damage: &Damage);
    /// Whether the visitor has what it wants: the scan then ends early (not clean). `false` unless
    /// overridden.
    fn stopped(&self) -> bool {
        false
    }
    /// Whether the chunk `info` (whose header parsed, when `info.header` is set) is to be decompressed, CRC
    /// checked and read. A visitor that already knows what a chunk holds (recover's read-back of the chunks it
    /// copied) declines and gets the record's bytes in [`ScanVisitor::unexpanded_chunk`] instead. `true`
    /// unless overridden.
    fn expand(&mut self, info: &ChunkInfo) -> bool {
        let _ = info;
        true
    }
    /// A chunk [`ScanVisitor::expand`] declined, with its whole record as it is in the file (opcode, length
    /// and body), in file order like everything else. Nothing was checked but its framing and header.
    fn unexpanded_chunk(&mut self, info: &ChunkInfo, record: &[u8]) {
        let _ = (info, record);
    }
    /// The worker that does part of this visitor's work on each chunk on the pool (see [`ChunkWorker`]).
    /// `None` unless overridden: every chunk goes to [`ScanVisitor::chunk_record`].
    fn chunk_worker(&self) -> Option<&dyn ChunkWorker> {
        None
    }
    /// A chunk [`ChunkWorker::work`] took, with what it made of it, in file order instead of
    /// [`ScanVisitor::chunk_record`]. Only called for visitors that have a worker.
    fn worked_chunk(&mut self, info: &ChunkInfo, work: ChunkWork) {
        let _ = (info, work);
    }
}

/// How a scan ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ScanEnd {
    /// Bytes in the file.
    pub file_len: u64,
    /// The end magic was read and nothing followed it unexpectedly.
    pub clean: bool,
    /// The scan stopped at the data end record as asked.
    pub stopped_at_data_end: bool,
}

/// Scans `source` (of `file_len` bytes) from the start, calling `visitor` for everything in it.
///
/// Errors are only I/O failures of the source; damage in the bytes goes to [`ScanVisitor::damage`] (or to the
/// chunk's status).
pub fn scan<R: Read + Seek>(
    source: &mut R,
    file_len: u64,
    options: ScanOptions,
    visitor: &mut impl ScanVisitor,
) -> Result<ScanEnd, std::io::Error> {
    let mut scanner = Scanner {
        source,
        at: None,
        file_len,
        options,
    };
    scanner.run(visitor)
}

/// [`scan`], for a source that `at` also reads at offsets from any thread (the same file): the data section
/// is framed by reading record headers at their offsets, and the pool tasks that expand the chunks read them
/// (see the module `framed`); what is left after the first irregularity (and after the data end record) is read as
/// [`scan`] reads it. Both give the visitor the same calls.
pub fn scan_at<R: Read + Seek>(
    source: &mut R,
    at: &dyn ReadAt,
    file_len: u64,
    options: ScanOptions,
    visitor: &mut impl ScanVisitor,
) -> Result<ScanEnd, std::io::Error> {
    let mut scanner = Scanner {
        source,
        at: Some(at),
        file_len,
        options,
    };
    scanner.run(visitor)
}

struct Scanner<'s, R> {
    source: &'s mut R,
    /// The same bytes, read at offsets (the framed pass).
    at: Option<&'s dyn ReadAt>,
    file_len: u64,
    options: ScanOptions,
}

/// A chunk cut off by the end of the file: its info, its bytes, its records, their status, and the first
/// offset after the records that were read as plain bytes.
type TruncatedChunk = (
    ChunkInfo,
    Vec<u8>,
    Vec<ChunkItem<'static>>,
    ChunkStatus,
    u64,
);

/// Where a pass of the top-level reader starts, and how.
#[derive(Debug, Clone, Copy)]
struct Pass {
    offset: u64,
    start_magic: bool,
    data_crc: bool,
    summary_crc: bool,
    /// Where the record length limit (the bytes left in the file) is counted from: the pass's offset, or for
    /// the rest of a framed pass, where that pass started.
    limit_base: u64,
}

/// How one pass of the top-level reader ended.
enum PassEnd {
    Clean,
    /// The visitor asked to stop.
    Stopped,
    DataEnd,
    Failed {
        offset: u64,
        error: McapError,
    },
    /// A record parsed badly but its framing was fine: go on after it.
    SkipRecord {
        next: u64,
    },
}

impl Pass {
    /// A pass that starts at a record found by resynchronisation (no CRCs can be checked from there).
    fn resumed(offset: u64) -> Self {
        Self {
            offset,
            start_magic: false,
            data_crc: false,
            summary_crc: false,
            limit_base: offset,
        }
    }
}

impl<R: Read + Seek> Scanner<'_, R> {
    fn run(&mut self, visitor: &mut impl ScanVisitor) -> Result<ScanEnd, std::io::Error> {
        if self.file_len == 0 {
            visitor.damage(&Damage {
                kind: DamageKind::Truncated,
                at: Location::file(0),
                detail: "the file is empty (0 bytes)".to_owned(),
                resumed_at: None,
                skipped_bytes: 0,
            });
            return Ok(self.end(false, false));
        }
        let mut pass = Pass {
            offset: 0,
            start_magic: true,
            data_crc: self.options.validate_crcs,
            summary_crc: self.options.validate_crcs,
            limit_base: 0,
        };
        let mut passes = 0u64;
        loop {
            passes += 1;
            assert!(passes < 10_000_000, "invariant: every pass moves forward");
            if visitor.stopped() {
                return Ok(self.end(false, false));
            }
            match self.pass(pass, visitor)? {
                PassEnd::Clean => {
                    return Ok(self.end(true, false));
                }
                PassEnd::DataEnd => return Ok(self.end(false, true)),
                PassEnd::Stopped => return Ok(self.end(false, false)),
                PassEnd::SkipRecord { next } => {
                    pass = Pass {
                        offset: next,
                        start_magic: false,
                        data_crc: false,
                        limit_base: next,
                        ..pass
                    };
                }
                PassEnd::Failed { offset, error } => {
                    match self.after_failure(offset, &error, pass, visitor)? {
                        Some(next) => pass = next,
                        None => return Ok(self.end(false, false)),
                    }
                }
            }
        }
    }

    fn end(&self, clean: bool, stopped_at_data_end: bool) -> ScanEnd {
        ScanEnd {
            file_len: self.file_len,
            clean,
            stopped_at_data_end,
        }
    }

    /// Reads top-level records from `pass.offset` until the end, the data end (if asked) or an error.
    fn pass(
        &mut self,
        pass: Pass,
        visitor: &mut impl ScanVisitor,
    ) -> Result<PassEnd, std::io::Error> {
        let pass = match self.at {
            Some(at) => match self.framed(pass, at, visitor)? {
                framed::Framed::End(end) => return Ok(end),
                framed::Framed::Rest(rest) => rest,
            },
            None => pass,
        };
        self.source.seek(SeekFrom::Start(pass.offset))?;
        let remaining =
            usize::try_from(self.file_len.saturating_sub(pass.limit_base)).unwrap_or(usize::MAX);
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(!pass.start_magic)
                .with_emit_chunks(true)
                .with_validate_data_section_crc(pass.data_crc)
                .with_validate_summary_section_crc(pass.summary_crc)
                .with_check_finishes_after_end_magic(true)
                .with_record_length_limit(remaining.max(1)),
        );
        // Offset of the next record the reader will yield.
        let mut next = if pass.start_magic {
            MAGIC_LEN
        } else {
            pass.offset
        };
        let mut records_seen = 0u64;
        let mut batch = Batch::new();
        loop {
            let event = match reader.next_event() {
                None => {
                    batch.flush(visitor)?;
                    return Ok(PassEnd::Clean);
                }
                Some(Err(error)) => {
                    batch.flush(visitor)?;
                    let start_magic_failed = matches!(error, McapError::BadMagic)
                        && pass.start_magic
                        && records_seen == 0;
                    let offset = if start_magic_failed { 0 } else { next };
                    return Ok(PassEnd::Failed { offset, error });
                }
                Some(Ok(event)) => event,
            };
            if visitor.stopped() {
                return Ok(PassEnd::Stopped);
            }
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = reader.insert(need.max(READ_SIZE));
                    let n = read_retrying(self.source, buf)?;
                    reader.notify_read(n);
                }
                LinearReadEvent::Record { data, opcode } => {
                    let offset = next;
                    let len = data.len() as u64;
                    next = offset + RECORD_PREFIX_LEN + len;
                    records_seen += 1;
                    if opcode == op::CHUNK {
                        let mut bytes = batch.buffer();
                        bytes.reserve(data.len() + RECORD_PREFIX_LEN as usize);
                        bytes.push(op::CHUNK);
                        bytes.extend_from_slice(&len.to_le_bytes());
                        bytes.extend_from_slice(data);
                        let header = match crate::recording::parse_record(op::CHUNK, data) {
                            Ok(Record::Chunk { header, .. }) => Some(header),
                            _ => None,
                        };
                        let info = ChunkInfo {
                            offset,
                            record_len: RECORD_PREFIX_LEN + len,
                            header,
                        };
                        let expand = visitor.expand(&info);
                        batch.push_chunk(info, bytes, expand, visitor)?;
                        continue;
                    }
                    match crate::recording::parse_record(opcode, data) {
                        Ok(record) => {
                            batch.push_record(offset, len, record, None, visitor);
                            if opcode == op::DATA_END && self.options.stop_at_data_end {
                                batch.flush(visitor)?;
                                return Ok(PassEnd::DataEnd);
                            }
                        }
                        Err(error) => {
                            batch.flush(visitor)?;
                            visitor.damage(&record_damage(opcode, offset, next, &error));
                            return Ok(PassEnd::SkipRecord { next });
                        }
                    }
                }
            }
        }
    }

    /// Reports a failed pass and decides where (if anywhere) the next one starts.
    fn after_failure(
        &mut self,
        offset: u64,
        error: &McapError,
        pass: Pass,
        visitor: &mut impl ScanVisitor,
    ) -> Result<Option<Pass>, std::io::Error> {
        let prefix = self.peek_prefix(offset)?;
        let past_end = prefix.is_some_and(|(_, len)| {
            offset
                .checked_add(RECORD_PREFIX_LEN)
                .and_then(|o| o.checked_add(len))
                .is_none_or(|end| end > self.file_len)
        });
        let kind = match error {
            McapError::BadDataCrc { .. } => DamageKind::BadDataCrc,
            McapError::BadSummaryCrc { .. } => DamageKind::BadSummaryCrc,
            McapError::BytesAfterEndMagic => DamageKind::BytesAfterEndMagic,
            McapError::BadMagic if offset == 0 => DamageKind::BadStartMagic,
            McapError::BadMagic => DamageKind::BadEndMagic,
            McapError::UnexpectedEof | McapError::RecordTooLarge { .. } if past_end => {
                DamageKind::RecordPastEnd
            }
            McapError::UnexpectedEof => DamageKind::Truncated,
            _ => DamageKind::BadRecord,
        };
        let mut damage = Damage {
            kind,
            at: Location::file(offset),
            detail: error.to_string(),
            resumed_at: None,
            skipped_bytes: 0,
        };
        match kind {
            DamageKind::BadDataCrc | DamageKind::BadSummaryCrc => {
                // The record itself is fine: read it again without the CRC that failed.
                damage.resumed_at = Some(offset);
                visitor.damage(&damage);
                return Ok(Some(Pass {
                    offset,
                    start_magic: false,
                    data_crc: false,
                    summary_crc: pass.summary_crc && kind != DamageKind::BadSummaryCrc,
                    limit_base: offset,
                }));
            }
            DamageKind::BadEndMagic | DamageKind::BytesAfterEndMagic => {
                // Nothing that could be read comes after the footer.
                visitor.damage(&damage);
                return Ok(None);
            }
            _ => {}
        }
        let mut search_from = if kind == DamageKind::BadStartMagic {
            MAGIC_LEN
        } else {
            offset.saturating_add(1)
        };
        if kind == DamageKind::RecordPastEnd
            && prefix.is_some_and(|(opcode, _)| opcode == op::CHUNK)
        {
            // A chunk cut off by the end of the file: its records up to the cut are exact. The chunk's status
            // carries the damage.
            let (info, bytes, items, status, floor) =
                self.salvage_truncated_chunk(offset, &damage)?;
            visitor.chunk_record(&info, &bytes, &items, &status);
            if !self.options.resync {
                return Ok(None);
            }
            search_from = search_from.max(floor);
            let found = self.find_next_record(search_from)?;
            return Ok(found.map(Pass::resumed));
        }
        if !self.options.resync {
            visitor.damage(&damage);
            return Ok(None);
        }
        let found = self.find_next_record(search_from)?;
        damage.resumed_at = found;
        damage.skipped_bytes = found.unwrap_or(self.file_len).saturating_sub(offset);
        visitor.damage(&damage);
        Ok(found.map(Pass::resumed))
    }

    /// The opcode and length at `offset`, if 9 bytes are there.
    fn peek_prefix(&mut self, offset: u64) -> Result<Option<(u8, u64)>, std::io::Error> {
        if offset.saturating_add(RECORD_PREFIX_LEN) > self.file_len {
            return Ok(None);
        }
        let mut prefix = [0u8; RECORD_PREFIX_LEN as usize];
        self.source.seek(SeekFrom::Start(offset))?;
        self.source.read_exact(&mut prefix)?;
        Ok(Some(split_prefix(&prefix)))
    }

    /// Decodes what is left of a chunk that runs past the end of the file. Returns the chunk, its records, its
    /// status, and the first offset after the records that were read as plain bytes (for an uncompressed
    /// chunk, so that resynchronisation does not read them twice).
    fn salvage_truncated_chunk(
        &mut self,
        offset: u64,
        damage: &Damage,
    ) -> Result<TruncatedChunk, std::io::Error> {
        let tail_len = self.file_len - offset;
        let mut bytes = vec![0u8; usize::try_from(tail_len).unwrap_or(usize::MAX)];
        self.source.seek(SeekFrom::Start(offset))?;
        self.source.read_exact(&mut bytes)?;
        let (items, status) = expand_chunk(offset, &bytes, true);
        let status = match status {
            ChunkStatus::Ok | ChunkStatus::Truncated(_) => ChunkStatus::Truncated(Damage {
                kind: damage.kind,
                at: damage.at,
                detail: damage.detail.clone(),
                resumed_at: None,
                skipped_bytes: 0,
            }),
            bad @ ChunkStatus::Bad(_) => bad,
        };
        let uncompressed = bytes
            .get(9 + 28..9 + 32)
            .is_some_and(|b| b.iter().all(|&byte| byte == 0));
        let floor = if uncompressed {
            offset
                + RECORD_PREFIX_LEN
                + CHUNK_FIXED_HEADER_LEN
                + items.iter().map(|i| RECORD_PREFIX_LEN + i.len).sum::<u64>()
        } else {
            offset + 1
        };
        let info = ChunkInfo {
            offset,
            record_len: tail_len,
            header: None,
        };
        Ok((info, bytes, items, status, floor))
    }

    /// The first offset at or after `from` where a valid record starts (see the module docs).
    fn find_next_record(&mut self, from: u64) -> Result<Option<u64>, std::io::Error> {
        let mut window = vec![0u8; RESYNC_WINDOW];
        let mut start = from;
        while start.saturating_add(RECORD_PREFIX_LEN) <= self.file_len {
            let want = usize::try_from((self.file_len - start).min(RESYNC_WINDOW as u64))
                .expect("invariant: window fits in usize");
            self.source.seek(SeekFrom::Start(start))?;
            self.source.read_exact(&mut window[..want])?;
            let scannable = want.saturating_sub(RECORD_PREFIX_LEN as usize - 1);
            for i in 0..scannable {
                let at = start + i as u64;
                let (opcode, len) = split_prefix(&window[i..i + RECORD_PREFIX_LEN as usize]);
                if !self.plausible_prefix(at, opcode, len) {
                    continue;
                }
                if self.valid_record_at(at)? {
                    return Ok(Some(at));
                }
            }
            if scannable == 0 {
                break;
            }
            start += scannable as u64;
        }
        Ok(None)
    }

    /// A known opcode and a length that fits in the file (cheap filter).
    fn plausible_prefix(&self, at: u64, opcode: u8, len: u64) -> bool {
        let known = matches!(opcode, op::HEADER..=op::DATA_END);
        let fits = at
            .checked_add(RECORD_PREFIX_LEN)
            .and_then(|o| o.checked_add(len))
            .is_some_and(|end| end <= self.file_len);
        // `fits` rules out overflow of the sums below.
        let footer_ok = opcode != op::FOOTER
            || (fits && at + RECORD_PREFIX_LEN + len + MAGIC_LEN == self.file_len);
        let header_ok = opcode != op::HEADER || at == MAGIC_LEN;
        known && fits && footer_ok && header_ok
    }

    /// The record at `at` parses (a chunk: expands cleanly) and what follows it is plausible too.
    fn valid_record_at(&mut self, at: u64) -> Result<bool, std::io::Error> {
        let Some((opcode, len)) = self.peek_prefix(at)? else {
            return Ok(false);
        };
        let body_len = usize::try_from(len).unwrap_or(usize::MAX);
        let mut record = vec![0u8; RECORD_PREFIX_LEN as usize + body_len];
        self.source.seek(SeekFrom::Start(at))?;
        self.source.read_exact(&mut record)?;
        let body = &record[RECORD_PREFIX_LEN as usize..];
        let parses = if opcode == op::CHUNK {
            matches!(expand_chunk(at, &record, false).1, ChunkStatus::Ok)
        } else {
            crate::recording::parse_record(opcode, body).is_ok()
        };
        if !parses {
            return Ok(false);
        }
        let end = at + RECORD_PREFIX_LEN + len;
        if end == self.file_len || (opcode == op::FOOTER && end + MAGIC_LEN == self.file_len) {
            return Ok(true);
        }
        Ok(match self.peek_prefix(end)? {
            Some((next_opcode, next_len)) => self.plausible_prefix(end, next_opcode, next_len),
            None => true,
        })
    }
}

/// A top-level record whose framing is fine but whose fields do not parse; reading goes on at `next`.
fn record_damage(opcode: u8, offset: u64, next: u64, error: &McapError) -> Damage {
    let kind = match error {
        McapError::BadAttachmentCrc { .. } => DamageKind::BadAttachmentCrc,
        _ => DamageKind::BadRecord,
    };
    Damage {
        kind,
        at: Location::file(offset),
        detail: format!("{} record: {error}", opcode_name(opcode)),
        resumed_at: Some(next),
        skipped_bytes: 0,
    }
}

fn split_prefix(prefix: &[u8]) -> (u8, u64) {
    let len = u64::from_le_bytes(prefix[1..9].try_into().expect("invariant: 9-byte prefix"));
    (prefix[0], len)
}

fn read_retrying<R: Read>(source: &mut R, buf: &mut [u8]) -> Result<usize, std::io::Error> {
    loop {
        match source.read(buf) {
            Err(err) if err.kind() == std::io::ErrorKind::Interrupted => {}
            other => return other,
        }
    }
}

/// The record type name used in reports (the spec's names).
#[must_use]
pub fn opcode_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "Header",
        op::FOOTER => "Footer",
        op::SCHEMA => "Schema",
        op::CHANNEL => "Channel",
        op::MESSAGE => "Message",
        op::CHUNK => "Chunk",
        op::MESSAGE_INDEX => "MessageIndex",
        op::CHUNK_INDEX => "ChunkIndex",
        op::ATTACHMENT => "Attachment",
        op::ATTACHMENT_INDEX => "AttachmentIndex",
        op::STATISTICS => "Statistics",
        op::METADATA => "Metadata",
        op::METADATA_INDEX => "MetadataIndex",
        op::SUMMARY_OFFSET => "SummaryOffset",
        op::DATA_END => "DataEnd",
        0x80..=0xFF => "private",
        _ => "reserved",
    }
}
