//! Recording reader, chunks: one chunk record's bytes → its records with their offsets in the chunk's
//! uncompressed records, CRC checked; several chunks at once on the rayon pool ([`Batch`]), handed on in file
//! order.
//!
//! Uncompressed and zstd chunks are read here directly (zstd through one bulk call, the records borrowed from
//! the decompressed buffer, no copy per record); other compressions and chunks cut off by the end of the file
//! go through the `mcap` crate's sans-io reader.

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use rayon::prelude::*;

use super::super::Location;
use super::{
    ChunkInfo, ChunkItem, ChunkStatus, ChunkWork, ChunkWorker, Damage, DamageKind,
    RECORD_PREFIX_LEN, ReadAt, ScanVisitor, opcode_name,
};

/// Fixed part of a chunk record body before its compression string and data (times, sizes, CRC, lengths).
pub(in crate::recording::reader) const CHUNK_FIXED_HEADER_LEN: u64 = 8 + 8 + 8 + 4 + 4 + 8;

/// The largest uncompressed chunk this reader accepts: memory is bounded by the largest chunk, and a corrupt
/// header must not make it allocate more than this.
pub const MAX_CHUNK_UNCOMPRESSED_BYTES: u64 = 1 << 30;

/// Expands one chunk record (`bytes`: opcode, length and body, possibly cut short) into its records.
///
/// `truncated` says the bytes stop before the record's end; the records read up to the cut are returned
/// with [`ChunkStatus::Ok`] (the caller turns it into `Truncated`).
#[must_use]
pub fn expand_chunk(
    offset: u64,
    bytes: &[u8],
    truncated: bool,
) -> (Vec<ChunkItem<'static>>, ChunkStatus) {
    if truncated {
        if let Some(records) = uncompressed_records(bytes, true) {
            let (items, status) = parse_records(offset, records, true);
            return (owned(items), status);
        }
        return expand_compressed(offset, bytes, true);
    }
    match prepare(offset, bytes, Vec::new(), false).0 {
        Prepared::Plain { start, end } => {
            let (items, status) = parse_records(offset, &bytes[start..end], false);
            (owned(items), status)
        }
        Prepared::Decompressed(buf) => {
            let (items, status) = parse_records(offset, &buf, false);
            (owned(items), status)
        }
        Prepared::Expanded(items, status) => (items, status),
    }
}

fn owned(items: Vec<ChunkItem<'_>>) -> Vec<ChunkItem<'static>> {
    items
        .into_iter()
        .map(|i| ChunkItem {
            at: i.at,
            len: i.len,
            record: i.record.into_owned(),
        })
        .collect()
}

/// A chunk ready to have its records parsed.
enum Prepared {
    /// Uncompressed, CRC checked: its records are `bytes[start..end]`.
    Plain { start: usize, end: usize },
    /// zstd, decompressed and CRC checked.
    Decompressed(Vec<u8>),
    /// Expanded already (another compression, or damaged).
    Expanded(Vec<ChunkItem<'static>>, ChunkStatus),
}

fn damage_at(offset: u64, kind: DamageKind, detail: String, inner: Option<u64>) -> ChunkStatus {
    ChunkStatus::Bad(Damage {
        kind,
        at: Location {
            offset,
            chunk_offset: inner,
        },
        detail,
        resumed_at: None,
        skipped_bytes: 0,
    })
}

thread_local! {
    /// One zstd context per thread, kept from one chunk to the next (a context is a few hundred KiB of
    /// tables: made anew per chunk, it costs an allocation and its page faults every time).
    static DECOMPRESSOR: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> =
        const { std::cell::RefCell::new(None) };
}

/// Checks and decompresses the whole chunk record `bytes` (not cut short); a zstd chunk is decompressed into
/// `buf` (reused from an earlier chunk). With `record_crc`, also the CRC-32 of the whole record (for the data
/// section CRC): for an uncompressed chunk, from the same pass over its records as the chunk CRC.
fn prepare(offset: u64, bytes: &[u8], buf: Vec<u8>, record_crc: bool) -> (Prepared, Option<u32>) {
    let (prepared, records_crc) = prepare_with(offset, bytes, buf, record_crc);
    let crc = record_crc.then(|| match records_crc {
        Some((crc, start, end)) => {
            let mut h = crc32fast::Hasher::new();
            h.update(&bytes[..start]);
            h.combine(&crc32fast::Hasher::new_with_initial_len(
                crc,
                (end - start) as u64,
            ));
            h.update(&bytes[end..]);
            h.finalize()
        }
        None => crc32fast::hash(bytes),
    });
    (prepared, crc)
}

/// [`prepare`], and the CRC of `bytes[start..end]` (an uncompressed chunk's records) when that was computed.
/// A chunk whose header saves no CRC (0: "not computed", as `rosbags` and the MCAP writers' no-CRC options
/// write) is not hashed unless the caller wants the record's CRC (`record_crc`).
fn prepare_with(
    offset: u64,
    bytes: &[u8],
    buf: Vec<u8>,
    record_crc: bool,
) -> (Prepared, Option<(u32, usize, usize)>) {
    let mut records_crc = None;
    let prepared = prepare_chunk(offset, bytes, buf, record_crc, &mut records_crc);
    (prepared, records_crc)
}

fn prepare_chunk(
    offset: u64,
    bytes: &[u8],
    mut buf: Vec<u8>,
    record_crc: bool,
    records_crc: &mut Option<(u32, usize, usize)>,
) -> Prepared {
    let failed = |kind, detail: String| {
        Prepared::Expanded(Vec::new(), damage_at(offset, kind, detail, None))
    };
    let body = &bytes[RECORD_PREFIX_LEN as usize..];
    let (header, data) = match crate::recording::parse_record(op::CHUNK, body) {
        Ok(Record::Chunk { header, data }) => (header, data),
        Ok(_) => unreachable!("invariant: a chunk opcode parses as a chunk"),
        Err(e) => return failed(DamageKind::BadChunkData, e.to_string()),
    };
    let check_crc = |records: &[u8], calculated: u32| {
        if header.uncompressed_crc != 0 && header.uncompressed_crc != calculated {
            let e = McapError::BadChunkCrc {
                saved: header.uncompressed_crc,
                calculated,
            };
            return Err(crc_mismatch(offset, records, &e.to_string()));
        }
        Ok(())
    };
    match header.compression.as_str() {
        "" => {
            let start = (RECORD_PREFIX_LEN + CHUNK_FIXED_HEADER_LEN) as usize;
            let end = start + data.len();
            if header.uncompressed_crc != 0 || record_crc {
                let calculated = crc32fast::hash(&bytes[start..end]);
                *records_crc = Some((calculated, start, end));
                if let Err(bad) = check_crc(&bytes[start..end], calculated) {
                    return bad;
                }
            }
            Prepared::Plain { start, end }
        }
        "zstd" => {
            let declared = header.uncompressed_size;
            if declared > MAX_CHUNK_UNCOMPRESSED_BYTES {
                return failed(
                    DamageKind::BadChunkData,
                    format!(
                        "declared uncompressed size {declared} is over the limit of {MAX_CHUNK_UNCOMPRESSED_BYTES}"
                    ),
                );
            }
            // A frame that says how big it is must agree with the header before anything is allocated.
            if let Ok(Some(frame)) = zstd::zstd_safe::get_frame_content_size(&data)
                && frame != declared
            {
                return failed(
                    DamageKind::BadChunkData,
                    format!("zstd frame holds {frame} bytes, the chunk header says {declared}"),
                );
            }
            buf.clear();
            buf.reserve(usize::try_from(declared).expect("invariant: at most 1 GiB"));
            let result = DECOMPRESSOR.with_borrow_mut(|d| {
                if d.is_none() {
                    *d = Some(zstd::bulk::Decompressor::new()?);
                }
                d.as_mut()
                    .expect("invariant: set just above")
                    .decompress_to_buffer(&data[..], &mut buf)
            });
            match result {
                Err(e) => failed(DamageKind::BadChunkData, format!("zstd: {e}")),
                Ok(n) if n as u64 != declared => failed(
                    DamageKind::BadChunkData,
                    format!("decompressed to {n} bytes, the chunk header says {declared}"),
                ),
                Ok(_) if header.uncompressed_crc == 0 => Prepared::Decompressed(buf),
                Ok(_) => match check_crc(&buf, crc32fast::hash(&buf)) {
                    Err(bad) => bad,
                    Ok(()) => Prepared::Decompressed(buf),
                },
            }
        }
        _ => {
            let (items, status) = expand_compressed(offset, bytes, false);
            Prepared::Expanded(items, status)
        }
    }
}

/// A chunk whose records field decompressed to its declared size but fails its CRC: its records are parsed
/// anyway and given with [`DamageKind::BadChunkCrc`] when every one of them parses (the stored CRC may be the
/// only damaged bytes: salvage keeps them and says the CRC was wrong); when they do not all parse, the chunk
/// is [`DamageKind::BadChunkData`] and none is given.
fn crc_mismatch(offset: u64, records: &[u8], crc_detail: &str) -> Prepared {
    let (items, status) = parse_records(offset, records, false);
    let (items, kind, detail) = if status == ChunkStatus::Ok {
        let detail = format!("{crc_detail}; its {} records parse", items.len());
        (owned(items), DamageKind::BadChunkCrc, detail)
    } else {
        let detail = format!("{crc_detail}, and its records do not parse");
        (Vec::new(), DamageKind::BadChunkData, detail)
    };
    Prepared::Expanded(items, damage_at(offset, kind, detail, None))
}

/// Parses the run of records `records` (a chunk's uncompressed records field). With `truncated`, a record cut
/// off at the end is not damage: the records before it are returned as [`ChunkStatus::Ok`].
fn parse_records(
    offset: u64,
    records: &[u8],
    truncated: bool,
) -> (Vec<ChunkItem<'_>>, ChunkStatus) {
    let mut items = Vec::new();
    let mut at = 0usize;
    while at < records.len() {
        let inner = at as u64;
        let rest = &records[at..];
        let fits = rest.len() >= RECORD_PREFIX_LEN as usize && {
            let len = u64::from_le_bytes(rest[1..9].try_into().expect("invariant: 8 bytes"));
            len <= (rest.len() - RECORD_PREFIX_LEN as usize) as u64
        };
        if !fits {
            if truncated {
                break;
            }
            let detail = format!(
                "records do not fit the chunk: the record at {inner} needs more than the {} bytes left",
                rest.len()
            );
            return (
                items,
                damage_at(offset, DamageKind::BadChunkData, detail, Some(inner)),
            );
        }
        let opcode = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().expect("invariant: 8 bytes"));
        let body_end = RECORD_PREFIX_LEN as usize + usize::try_from(len).expect("invariant: fits");
        match crate::recording::parse_record(opcode, &rest[RECORD_PREFIX_LEN as usize..body_end]) {
            Ok(record) => items.push(ChunkItem {
                at: Location {
                    offset,
                    chunk_offset: Some(inner),
                },
                len,
                record,
            }),
            Err(error) => {
                let detail = format!("{} record inside chunk: {error}", opcode_name(opcode));
                return (
                    items,
                    damage_at(offset, DamageKind::BadRecord, detail, Some(inner)),
                );
            }
        }
        at += body_end;
    }
    (items, ChunkStatus::Ok)
}

/// The records field of an uncompressed chunk (cut at the end of `bytes`), or `None` for a compressed chunk.
///
/// mcap 0.26's `LinearReader` subtracts an inner record's length from the chunk's remaining bytes without a
/// check (an overflow panic in debug builds, garbage in release) when a record claims more bytes than the
/// chunk's records field holds; the fuzz target found it. Uncompressed chunks are therefore read as a plain
/// run of records, bounded by this field: the compression string length and the compressed size are read at
/// their fixed offsets (`opcode, length, start, end, size, crc, string length = 0, compressed size`).
fn uncompressed_records(bytes: &[u8], truncated: bool) -> Option<&[u8]> {
    let le = |range: std::ops::Range<usize>| {
        bytes.get(range).map(|b| {
            b.iter()
                .rev()
                .fold(0u64, |acc, &byte| (acc << 8) | u64::from(byte))
        })
    };
    if le(9 + 28..9 + 32)? != 0 {
        return None;
    }
    let start = (RECORD_PREFIX_LEN + CHUNK_FIXED_HEADER_LEN) as usize;
    let declared = le(9 + 32..9 + 40)?;
    let available = bytes.len().saturating_sub(start) as u64;
    let len = if truncated {
        declared.min(available)
    } else {
        declared
    };
    if len > available {
        // Not truncated but the records field does not fit the record: the compressed path reports it.
        return None;
    }
    Some(&bytes[start..start + usize::try_from(len).expect("invariant: fits the bytes")])
}

/// A compressed chunk, expanded by the crate's reader (which decompresses and checks the CRC).
fn expand_compressed(
    offset: u64,
    bytes: &[u8],
    truncated: bool,
) -> (Vec<ChunkItem<'static>>, ChunkStatus) {
    expand_compressed_with(offset, bytes, truncated, true)
}

/// [`expand_compressed`], the CRC checked or (`validate_crc = false`) not.
fn expand_compressed_with(
    offset: u64,
    bytes: &[u8],
    truncated: bool,
    validate_crc: bool,
) -> (Vec<ChunkItem<'static>>, ChunkStatus) {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_emit_chunks(false)
            .with_validate_chunk_crcs(validate_crc)
            .with_record_length_limit(chunk_record_limit(bytes)),
    );
    let mut rest = bytes;
    let mut items = Vec::new();
    let mut inner_offset = 0u64;
    loop {
        match reader.next_event() {
            None => return (items, ChunkStatus::Ok),
            Some(Ok(LinearReadEvent::ReadRequest(need))) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Some(Ok(LinearReadEvent::Record { data, opcode })) => {
                let len = data.len() as u64;
                let at = Location {
                    offset,
                    chunk_offset: Some(inner_offset),
                };
                inner_offset += RECORD_PREFIX_LEN + len;
                match crate::recording::parse_record(opcode, data) {
                    Ok(record) => items.push(ChunkItem {
                        at,
                        len,
                        record: record.into_owned(),
                    }),
                    Err(error) => {
                        let detail =
                            format!("{} record inside chunk: {error}", opcode_name(opcode));
                        return (
                            items,
                            damage_at(offset, DamageKind::BadRecord, detail, at.chunk_offset),
                        );
                    }
                }
            }
            Some(Err(error)) => {
                if truncated && matches!(error, McapError::UnexpectedEof) {
                    return (items, ChunkStatus::Ok);
                }
                let kind = match error {
                    McapError::BadChunkCrc { .. } => DamageKind::BadChunkCrc,
                    McapError::UnsupportedCompression(_) => DamageKind::UnsupportedCompression,
                    _ => DamageKind::BadChunkData,
                };
                if kind == DamageKind::BadChunkCrc && validate_crc {
                    // As for zstd chunks: the records may be whole and only the stored CRC wrong.
                    let (again, status) = expand_compressed_with(offset, bytes, truncated, false);
                    if status == ChunkStatus::Ok {
                        let detail = format!("{error}; its {} records parse", again.len());
                        return (again, damage_at(offset, kind, detail, None));
                    }
                    let detail = format!("{error}, and its records do not parse");
                    return (
                        Vec::new(),
                        damage_at(offset, DamageKind::BadChunkData, detail, None),
                    );
                }
                let inner = (kind != DamageKind::BadChunkCrc).then_some(inner_offset);
                return (items, damage_at(offset, kind, error.to_string(), inner));
            }
        }
    }
}

/// An upper bound for any record inside a chunk, so that a corrupt length cannot make the reader allocate more
/// than the chunk can hold: the record bytes for an uncompressed chunk, else its declared uncompressed size
/// (at most [`MAX_CHUNK_UNCOMPRESSED_BYTES`]).
fn chunk_record_limit(bytes: &[u8]) -> usize {
    let field = |range: std::ops::Range<usize>| {
        bytes.get(range).map_or(0, |b| {
            b.iter()
                .rev()
                .fold(0u64, |acc, &byte| (acc << 8) | u64::from(byte))
        })
    };
    let limit = field(9 + 16..9 + 24).clamp(bytes.len() as u64, MAX_CHUNK_UNCOMPRESSED_BYTES);
    usize::try_from(limit.max(1)).unwrap_or(usize::MAX)
}

/// A chunk record waiting in a [`Batch`].
struct PendingChunk<'s> {
    info: ChunkInfo,
    /// Holds the record (opcode, length and body) at `start..start + len`, unless it is `mapped`.
    bytes: Vec<u8>,
    /// The record, borrowed from a source in memory (a memory map) instead of read into `bytes`.
    mapped: Option<&'s [u8]>,
    start: usize,
    len: usize,
    /// Whether the record is still to be read from the batch's source (by the pool task that expands it).
    unread: bool,
    /// Whether the visitor wants its records (see [`ScanVisitor::expand`]).
    expand: bool,
    /// Where it is decompressed to, until it is.
    records_buf: Vec<u8>,
    prepared: Option<Prepared>,
    /// CRC-32 of the record, when the batch computes the data section CRC.
    crc: Option<u32>,
    read_error: Option<std::io::Error>,
}

impl<'s> PendingChunk<'s> {
    fn record(&self) -> &[u8] {
        match self.mapped {
            Some(record) => record,
            None => &self.bytes[self.start..self.start + self.len],
        }
    }

    /// Borrows the record from `source` when it is in memory; otherwise reads it into a 64-byte aligned
    /// place of its buffer (the kernel copies into an unaligned destination several times slower on some
    /// CPUs). The buffer is only zeroed where it grows.
    fn load(&mut self, source: &'s dyn ReadAt) -> std::io::Result<()> {
        if let Some(all) = source.in_memory() {
            let at = usize::try_from(self.info.offset).unwrap_or(usize::MAX);
            let record = at
                .checked_add(self.len)
                .and_then(|end| all.get(at..end))
                .ok_or(std::io::ErrorKind::UnexpectedEof)?;
            self.mapped = Some(record);
            self.unread = false;
            return Ok(());
        }
        if self.bytes.len() < self.len + READ_ALIGN {
            self.bytes.resize(self.len + READ_ALIGN, 0);
        }
        self.start = self.bytes.as_ptr().align_offset(READ_ALIGN);
        if self.start >= READ_ALIGN {
            self.start = 0;
        }
        let at = self.info.offset;
        let len = self.len;
        source.read_exact_at(&mut self.bytes[self.start..self.start + len], at)?;
        self.unread = false;
        Ok(())
    }
}

/// Alignment of the place chunk records are read to.
const READ_ALIGN: usize = 64;

/// What a batch holds, in file order.
enum Queued<'s> {
    Chunk(PendingChunk<'s>),
    Record {
        offset: u64,
        len: u64,
        record: Record<'static>,
        /// CRC-32 and length of the record's bytes, when the batch computes the data section CRC.
        crc: Option<(u32, u64)>,
    },
}

/// Chunks (and the records between them) waiting to be expanded together on the rayon pool. Visitors see
/// everything in file order, on the calling thread; memory is bounded by `capacity` chunks.
///
/// The first batches are small (1, 2, 4, … chunks): a file's schemas and channels are mostly in its first
/// chunk, and a [`ChunkWorker`] only knows what the visitor saw before the batch.
///
/// A batch of the framed pass ([`Batch::framed`]) has a source its pool tasks read the chunks from, and
/// keeps the CRC of everything handed on, for the data end record's check.
pub(super) struct Batch<'s> {
    queue: Vec<Queued<'s>>,
    chunks: usize,
    capacity: usize,
    /// Batches handed on so far (while the first ones are small).
    flushed: u32,
    /// Byte buffers of chunks already handed on, reused for the next ones.
    spare: Vec<Vec<u8>>,
    /// Decompression buffers of chunks already handed on (memory that is already mapped: decompressing into
    /// fresh allocations costs a page fault every 4 KiB).
    spare_records: Vec<Vec<u8>>,
    source: Option<&'s dyn ReadAt>,
    data_crc: Option<crc32fast::Hasher>,
}

impl<'s> Batch<'s> {
    /// A batch of about two chunks per thread of the current rayon pool.
    pub(super) fn new() -> Self {
        let capacity = (2 * rayon::current_num_threads()).clamp(1, 16);
        Self {
            queue: Vec::with_capacity(4 * capacity),
            chunks: 0,
            capacity,
            flushed: 0,
            spare: Vec::new(),
            spare_records: Vec::new(),
            source: None,
            data_crc: None,
        }
    }

    /// A batch whose chunks the pool tasks read from `source` ([`Batch::push_unread_chunk`]); with
    /// `data_crc`, it keeps the CRC of the bytes handed on ([`Batch::add_crc`] for those it is not given).
    pub(super) fn framed(source: &'s dyn ReadAt, data_crc: bool) -> Self {
        Self {
            source: Some(source),
            data_crc: data_crc.then(crc32fast::Hasher::new),
            ..Self::new()
        }
    }

    /// Whether the batch keeps the data section CRC.
    pub(super) fn keeps_crc(&self) -> bool {
        self.data_crc.is_some()
    }

    /// Adds bytes handed on outside the batch (the magic) to the data section CRC.
    pub(super) fn add_crc(&mut self, bytes: &[u8]) {
        if let Some(h) = &mut self.data_crc {
            h.update(bytes);
        }
    }

    /// The CRC of the bytes handed on so far (flush first), when the batch keeps it.
    pub(super) fn data_crc(&self) -> Option<crc32fast::Hasher> {
        self.data_crc.clone()
    }

    fn combine_crc(&mut self, crc: Option<(u32, u64)>) {
        if let (Some(h), Some((crc, len))) = (&mut self.data_crc, crc) {
            h.combine(&crc32fast::Hasher::new_with_initial_len(crc, len));
        }
    }

    /// A buffer for the next chunk's bytes.
    pub(super) fn buffer(&mut self) -> Vec<u8> {
        let mut buf = self.spare.pop().unwrap_or_default();
        buf.clear();
        buf
    }

    /// Adds a chunk record (`bytes` = opcode, length, body), to be expanded or (`expand = false`) handed on
    /// as it is; expands the batch when it is full.
    pub(super) fn push_chunk(
        &mut self,
        info: ChunkInfo,
        bytes: Vec<u8>,
        expand: bool,
        visitor: &mut impl ScanVisitor,
    ) -> std::io::Result<()> {
        let len = bytes.len();
        self.push(info, bytes, len, false, expand, visitor)
    }

    /// Adds the chunk record `info` (`info.record_len` bytes at `info.offset`), to be read from the batch's
    /// source by the pool task that expands it.
    pub(super) fn push_unread_chunk(
        &mut self,
        info: ChunkInfo,
        expand: bool,
        visitor: &mut impl ScanVisitor,
    ) -> std::io::Result<()> {
        debug_assert!(self.source.is_some(), "invariant: a framed batch");
        let len = usize::try_from(info.record_len).expect("invariant: the record fits in memory");
        let bytes = self.spare.pop().unwrap_or_default();
        self.push(info, bytes, len, true, expand, visitor)
    }

    fn push(
        &mut self,
        info: ChunkInfo,
        bytes: Vec<u8>,
        len: usize,
        unread: bool,
        expand: bool,
        visitor: &mut impl ScanVisitor,
    ) -> std::io::Result<()> {
        self.queue.push(Queued::Chunk(PendingChunk {
            info,
            bytes,
            mapped: None,
            start: 0,
            len,
            unread,
            expand,
            records_buf: Vec::new(),
            prepared: None,
            crc: None,
            read_error: None,
        }));
        self.chunks += 1;
        let ramp = 1usize << self.flushed.min(16);
        if self.chunks >= self.capacity.min(ramp) {
            self.flush(visitor)?;
        }
        Ok(())
    }

    /// Adds a record outside any chunk (handed on directly when nothing is waiting); `crc` is the CRC-32 and
    /// length of its bytes, for a batch that keeps the data section CRC.
    pub(super) fn push_record(
        &mut self,
        offset: u64,
        len: u64,
        record: Record<'_>,
        crc: Option<(u32, u64)>,
        visitor: &mut impl ScanVisitor,
    ) {
        if self.queue.is_empty() {
            self.combine_crc(crc);
            visitor.record(offset, len, &record);
        } else {
            self.queue.push(Queued::Record {
                offset,
                len,
                record: record.into_owned(),
                crc,
            });
        }
    }

    /// Expands the waiting chunks in parallel and hands everything on in file order. Errors are failures to
    /// read the source.
    pub(super) fn flush(&mut self, visitor: &mut impl ScanVisitor) -> std::io::Result<()> {
        if self.queue.is_empty() {
            return Ok(());
        }
        for q in &mut self.queue {
            if let Queued::Chunk(c) = q
                && c.expand
            {
                c.records_buf = self.spare_records.pop().unwrap_or_default();
            }
        }
        // Read (framed batches), decompressed, CRC checked and (for a visitor with a worker) worked on in one
        // task per chunk.
        let worker = visitor.chunk_worker();
        let source = self.source;
        let want_crc = self.data_crc.is_some();
        let mut works: Vec<Option<ChunkWork>> = self
            .queue
            .par_iter_mut()
            .map(|q| match q {
                Queued::Chunk(c) => {
                    if c.unread
                        && let Err(e) = c.load(source.expect("invariant: a framed batch"))
                    {
                        c.read_error = Some(e);
                        return None;
                    }
                    if c.expand {
                        let buf = std::mem::take(&mut c.records_buf);
                        let (prepared, crc) = prepare(c.info.offset, c.record(), buf, want_crc);
                        c.crc = crc;
                        let work = worker.and_then(|w| work_on(w, c, &prepared));
                        if work.is_some()
                            && let (Some(_), Some(source)) = (c.mapped, source)
                        {
                            // Its records are worked on and nothing reads them again.
                            source.release(c.info.offset, c.len);
                        }
                        c.prepared = Some(prepared);
                        work
                    } else {
                        c.crc = want_crc.then(|| crc32fast::hash(c.record()));
                        None
                    }
                }
                Queued::Record { .. } => None,
            })
            .collect();
        for q in &mut self.queue {
            if let Queued::Chunk(c) = q
                && let Some(e) = c.read_error.take()
            {
                return Err(e);
            }
        }
        let worked: Vec<bool> = works.iter().map(Option::is_some).collect();
        let parsed: Vec<Option<(Vec<ChunkItem<'_>>, ChunkStatus)>> = self
            .queue
            .par_iter()
            .zip(&worked)
            .map(|(q, &worked)| match q {
                Queued::Chunk(_) if worked => None,
                Queued::Chunk(c) => match c.prepared.as_ref() {
                    Some(Prepared::Plain { start, end }) => Some(parse_records(
                        c.info.offset,
                        &c.record()[*start..*end],
                        false,
                    )),
                    Some(Prepared::Decompressed(buf)) => {
                        Some(parse_records(c.info.offset, buf, false))
                    }
                    Some(Prepared::Expanded(..)) | None => None,
                },
                Queued::Record { .. } => None,
            })
            .collect();
        let mut data_crc = self.data_crc.take();
        for ((q, parsed), work) in self.queue.iter().zip(&parsed).zip(&mut works) {
            if let Some(h) = &mut data_crc {
                let (crc, len) = match q {
                    Queued::Record { crc, .. } => crc.expect("invariant: given with the record"),
                    Queued::Chunk(c) => (
                        c.crc.expect("invariant: computed by its task"),
                        c.len as u64,
                    ),
                };
                h.combine(&crc32fast::Hasher::new_with_initial_len(crc, len));
            }
            match q {
                Queued::Record {
                    offset,
                    len,
                    record,
                    ..
                } => visitor.record(*offset, *len, record),
                Queued::Chunk(c) if !c.expand => visitor.unexpanded_chunk(&c.info, c.record()),
                Queued::Chunk(c) if work.is_some() => visitor
                    .worked_chunk(&c.info, work.take().expect("invariant: checked just above")),
                Queued::Chunk(c) => {
                    let (items, status) = match (parsed, &c.prepared) {
                        (Some((items, status)), _)
                        | (None, Some(Prepared::Expanded(items, status))) => (&items[..], status),
                        _ => unreachable!("invariant: every chunk of the batch was prepared"),
                    };
                    visitor.chunk_record(&c.info, c.record(), items, status);
                }
            }
        }
        self.data_crc = data_crc;
        drop(parsed);
        for q in self.queue.drain(..) {
            if let Queued::Chunk(c) = q {
                if self.spare.len() < self.capacity {
                    self.spare.push(c.bytes);
                }
                if let Some(Prepared::Decompressed(buf)) = c.prepared
                    && self.spare_records.len() < self.capacity
                {
                    self.spare_records.push(buf);
                }
            }
        }
        self.chunks = 0;
        self.flushed = self.flushed.saturating_add(1);
        Ok(())
    }
}

/// Parses a prepared chunk and hands it to `worker`, in the pool task that prepared it.
fn work_on(
    worker: &dyn ChunkWorker,
    c: &PendingChunk<'_>,
    prepared: &Prepared,
) -> Option<ChunkWork> {
    match prepared {
        Prepared::Plain { start, end } => {
            let (items, status) = parse_records(c.info.offset, &c.record()[*start..*end], false);
            worker.work(&c.info, &items, &status)
        }
        Prepared::Decompressed(buf) => {
            let (items, status) = parse_records(c.info.offset, buf, false);
            worker.work(&c.info, &items, &status)
        }
        Prepared::Expanded(items, status) => worker.work(&c.info, items, status),
    }
}
