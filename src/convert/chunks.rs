//! Convert, stage 1 for parts of a file: an indexed MCAP file's footer, summary (schemas, channels, chunk
//! index) and data-section record headers → its chunk list; then any run of its chunks read by offset, their
//! records handed on in file order (the reading side of [`super::ranges`]).
//!
//! A file is [`FileIndex`]ed only when nothing outside its chunks matters to the join: every message is in a
//! chunk that the summary's chunk index lists, in file order. Anything else (no summary, a message outside
//! any chunk, a chunk the index does not list, a record that does not fit) gives `None`, and the file is read
//! from the start as one stream ([`super::source::read_mcap`]).

use std::os::unix::fs::FileExt as _;
use std::path::Path;

use mcap::records::{Record, op};

use super::error::{ConvertError, io_err};
use super::source::{Flow, SourceEnd, SourceRecord, chunk_records, deliver, split_record};
use super::timing::{Stage, Timer};

/// Opcode (1 byte) and body length (8 bytes) in front of every record.
const RECORD_HEADER_BYTES: u64 = 9;
/// Footer record (header + summary start, summary offset start, CRC) and the closing magic.
const FOOTER_AND_MAGIC_BYTES: u64 = RECORD_HEADER_BYTES + 20 + 8;
/// The largest summary section read (a corrupt footer must not make us allocate more).
const MAX_SUMMARY_BYTES: u64 = 256 << 20;

/// One chunk of the data section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ChunkSpan {
    /// Offset of the chunk record (its opcode byte) in the file.
    pub offset: u64,
    /// Length of the whole record, header included.
    pub length: u64,
    /// Earliest and latest message log time in the chunk.
    pub start_ns: u64,
    pub end_ns: u64,
}

/// What reading a part of an indexed file needs.
#[derive(Debug, Clone)]
pub(crate) struct FileIndex {
    /// The summary's schema and channel records (opcode, body), handed on before a part's chunks so that a
    /// part sees every channel whatever chunk it starts at.
    pub definitions: Vec<(u8, Vec<u8>)>,
    /// The chunks in file order.
    pub chunks: Vec<ChunkSpan>,
}

fn read_at(
    file: &std::fs::File,
    path: &Path,
    offset: u64,
    len: u64,
) -> Result<Vec<u8>, ConvertError> {
    let mut buf = vec![0u8; usize::try_from(len).expect("invariant: bounded by the caller")];
    file.read_exact_at(&mut buf, offset).map_err(io_err(path))?;
    Ok(buf)
}

fn header_at(file: &std::fs::File, offset: u64) -> Option<(u8, u64)> {
    let mut head = [0u8; 9];
    file.read_exact_at(&mut head, offset).ok()?;
    Some((
        head[0],
        u64::from_le_bytes(head[1..9].try_into().expect("invariant: 8 bytes")),
    ))
}

/// The index of `path`, or `None` when the file is not one whose chunks alone hold its messages (see the
/// module doc). I/O errors opening the file are errors; anything unexpected in its bytes is `None`.
pub(crate) fn read_index(path: &Path) -> Result<Option<FileIndex>, ConvertError> {
    let _t = Timer::start(Stage::Read);
    let file = fs_err::File::open(path)
        .map_err(io_err(path))?
        .into_parts()
        .0;
    let size = file.metadata().map_err(io_err(path))?.len();
    if size < 8 + FOOTER_AND_MAGIC_BYTES {
        return Ok(None);
    }
    let tail = read_at(
        &file,
        path,
        size - FOOTER_AND_MAGIC_BYTES,
        FOOTER_AND_MAGIC_BYTES,
    )?;
    if tail[0] != op::FOOTER || tail[tail.len() - 8..] != *mcap::MAGIC {
        return Ok(None);
    }
    let field =
        |at: usize| u64::from_le_bytes(tail[at..at + 8].try_into().expect("invariant: 8 bytes"));
    let summary_start = field(9);
    let footer_at = size - FOOTER_AND_MAGIC_BYTES;
    if summary_start == 0
        || summary_start >= footer_at
        || footer_at - summary_start > MAX_SUMMARY_BYTES
    {
        return Ok(None);
    }
    let summary = read_at(&file, path, summary_start, footer_at - summary_start)?;
    let mut definitions = Vec::new();
    let mut chunks = Vec::new();
    let mut rest = &summary[..];
    while !rest.is_empty() {
        let Some((opcode, body, next)) = split_record(rest) else {
            return Ok(None);
        };
        rest = next;
        match opcode {
            op::SCHEMA | op::CHANNEL => {
                if crate::recording::parse_record(opcode, body).is_err() {
                    return Ok(None);
                }
                definitions.push((opcode, body.to_vec()));
            }
            op::CHUNK_INDEX => match crate::recording::parse_record(opcode, body) {
                Ok(Record::ChunkIndex(ci)) => chunks.push(ChunkSpan {
                    offset: ci.chunk_start_offset,
                    length: ci.chunk_length,
                    start_ns: ci.message_start_time,
                    end_ns: ci.message_end_time,
                }),
                _ => return Ok(None),
            },
            _ => {}
        }
    }
    chunks.sort_by_key(|c| c.offset);
    if chunks.is_empty() || !data_section_is_chunks(&file, summary_start, &chunks) {
        return Ok(None);
    }
    Ok(Some(FileIndex {
        definitions,
        chunks,
    }))
}

/// Walks the record headers of the data section (skipping bodies): true when its chunks are exactly
/// `chunks` and no message lies outside them.
fn data_section_is_chunks(file: &std::fs::File, summary_start: u64, chunks: &[ChunkSpan]) -> bool {
    let mut at = 8u64;
    let mut next_chunk = chunks.iter();
    let mut expected = next_chunk.next();
    while at < summary_start {
        let Some((opcode, len)) = header_at(file, at) else {
            return false;
        };
        let Some(end) = len
            .checked_add(RECORD_HEADER_BYTES)
            .and_then(|l| at.checked_add(l))
            .filter(|&e| e <= summary_start)
        else {
            return false;
        };
        match opcode {
            op::CHUNK => match expected {
                Some(c) if c.offset == at && c.length == end - at => expected = next_chunk.next(),
                _ => return false,
            },
            op::MESSAGE => return false,
            op::DATA_END => return expected.is_none(),
            _ => {}
        }
        at = end;
    }
    false
}

/// Hands on `definitions`, then the records of `chunks` in order, until `on_record` says stop (then
/// [`SourceEnd::Stopped`]), the last chunk (then [`SourceEnd::Complete`]) or damage. `chunk_number` is called
/// with each chunk's position in `chunks` before its records.
pub(crate) fn read_chunks(
    path: &Path,
    index: &FileIndex,
    chunks: std::ops::Range<usize>,
    chunk_number: &mut dyn FnMut(usize),
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<SourceEnd, ConvertError> {
    let file = fs_err::File::open(path)
        .map_err(io_err(path))?
        .into_parts()
        .0;
    for (opcode, body) in &index.definitions {
        if let Some(end) = deliver(*opcode, body, 0, on_record)? {
            return Ok(end);
        }
    }
    for n in chunks {
        let span = index.chunks[n];
        let read_timer = Timer::start(Stage::Read);
        let record = read_at(&file, path, span.offset, span.length)?;
        let body = &record[usize::try_from(RECORD_HEADER_BYTES).expect("invariant: 9")..];
        let records = match chunk_records(body) {
            Ok(records) => records,
            Err(error) => {
                return Ok(SourceEnd::damaged_at(span.offset, &error));
            }
        };
        drop(read_timer);
        chunk_number(n);
        let mut rest = &records[..];
        while !rest.is_empty() {
            let Some((opcode, body, next)) = split_record(rest) else {
                return Ok(SourceEnd::damaged_at(
                    span.offset,
                    &mcap::McapError::UnexpectedEoc,
                ));
            };
            if let Some(end) = deliver(opcode, body, span.offset, on_record)? {
                return Ok(end);
            }
            rest = next;
        }
    }
    Ok(SourceEnd::Complete)
}
