//! Convert, stage 1: one MCAP file → its schemas, channels, metadata and messages in file order, streamed with
//! the `mcap` crate's sans-io `LinearReader` (memory bounded by a few chunks). Given a rayon scope, chunks are
//! decompressed (and CRC checked) on the pool a bounded number ahead of the records being handed on, still in
//! file order.
//!
//! Damage (a record that does not parse, a chunk that does not decompress or fails its CRC, a record of an
//! unknown opcode, fewer messages than the summary's statistics list) switches to the salvage path that
//! `recover` reads by ([`crate::recording::salvage`]): the file is scanned again from the start, the records
//! already handed on are skipped, and every record the salvage rules keep is handed on after them. The frames
//! a conversion keeps are therefore exactly the messages `recover` keeps, and the damaged spans (byte ranges,
//! messages lost) come back in [`SourceEnd::Damaged`].

use std::collections::{BTreeMap, VecDeque};
use std::io::Read as _;
use std::path::Path;
use std::sync::mpsc;

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::error::{ConvertError, io_err};
use super::timing::{Stage, Timer};
use crate::recording::salvage::{DamagedSpan, SalvageEnd, Salvaged, salvage_records};

/// One record the converter cares about.
#[derive(Clone, Copy)]
pub(crate) enum SourceRecord<'a> {
    Schema {
        id: u16,
        name: &'a str,
        encoding: &'a str,
        data: &'a [u8],
    },
    Channel {
        id: u16,
        schema_id: u16,
        topic: &'a str,
        message_encoding: &'a str,
    },
    Metadata {
        name: &'a str,
        entries: &'a BTreeMap<String, String>,
    },
    Message {
        channel_id: u16,
        log_time_ns: u64,
        data: &'a [u8],
    },
}

/// Whether the stream goes on after a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Flow {
    Continue,
    /// The consumer has what it wants: stop reading (ends the stream with [`SourceEnd::Stopped`]).
    Stop,
}

/// How reading a file ended.
#[derive(Debug)]
pub(crate) enum SourceEnd {
    /// The data section was read to its end.
    Complete,
    /// The consumer asked to stop.
    Stopped,
    /// The file is damaged: it was read past the damage by the salvage rules, every record they keep was
    /// delivered, and `salvage` says what was lost where.
    Damaged { salvage: SalvageEnd },
}

impl SourceEnd {
    /// Damage at `offset` that was not read past (an indexed read of a time range: the caller then reads the
    /// file from its start).
    #[must_use]
    pub(crate) fn damaged_at(offset: u64, error: &McapError) -> Self {
        SourceEnd::Damaged {
            salvage: SalvageEnd {
                spans: vec![DamagedSpan {
                    start: offset,
                    end: offset,
                    kind: crate::recording::reader::DamageKind::BadRecord,
                    detail: error.to_string(),
                    messages_dropped: 0,
                    messages_kept: 0,
                }],
                ..SalvageEnd::default()
            },
        }
    }
}

/// Chunks decompressed ahead of the records being handed on, per thread of the pool.
const CHUNKS_AHEAD_PER_THREAD: usize = 2;

/// The largest uncompressed chunk accepted (a corrupt header must not make us allocate more).
const MAX_CHUNK_UNCOMPRESSED_BYTES: u64 =
    crate::recording::reader::scan::MAX_CHUNK_UNCOMPRESSED_BYTES;

/// A chunk's records field, uncompressed and CRC checked.
pub(crate) type ChunkRecords = Result<Vec<u8>, McapError>;

/// What waits to be handed on, in file order.
enum Pending {
    /// A chunk read when `offset` bytes of the file had been read.
    Chunk {
        offset: u64,
        records: mpsc::Receiver<ChunkRecords>,
    },
    /// A record outside any chunk.
    Record {
        offset: u64,
        opcode: u8,
        body: Vec<u8>,
    },
}

/// Streams the records of `path` into `on_record` until the data end record, EOF or the consumer's stop.
/// Errors of `on_record` stop the stream and are returned as they are.
///
/// With `pool` (a scope of the rayon pool; the caller must not be one of its threads, and the pool needs a
/// thread free of blocking waits), chunks are decompressed on the pool ahead of the records handed on;
/// without, inline. The records and the damage reported are the same either way.
///
/// Damage switches to the salvage path (see the module docs): the records handed on already are skipped
/// there, so the consumer sees each trusted record once, in file order.
pub(crate) fn read_mcap(
    path: &Path,
    pool: Option<&rayon::Scope<'_>>,
    mut on_record: impl FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<SourceEnd, ConvertError> {
    let statistics_messages = crate::recording::reader::McapFile::open(path)
        .ok()
        .and_then(|mut f| f.read_summary().ok())
        .and_then(|s| s.summary)
        .and_then(|s| s.stats.map(|st| st.message_count));
    let mut delivered = 0u64;
    let mut messages = 0u64;
    let mut counting = |r: SourceRecord<'_>| {
        delivered += 1;
        if matches!(r, SourceRecord::Message { .. }) {
            messages += 1;
        }
        on_record(r)
    };
    let fast = read_linear(path, pool, &mut counting)?;
    match fast {
        Some(SourceEnd::Complete) if statistics_messages.is_some_and(|n| n > messages) => {}
        Some(end) => return Ok(end),
        None => {}
    }
    salvage(path, delivered, &mut on_record)
}

/// The salvage path: `path` scanned from the start by the salvage rules, the first `skip` schema, channel,
/// metadata and message records (handed on by the fast path already) skipped.
fn salvage(
    path: &Path,
    mut skip: u64,
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<SourceEnd, ConvertError> {
    let _timer = Timer::start(Stage::Read);
    let mut failed: Option<ConvertError> = None;
    let mut stopped = false;
    let mut hand_on = |record: &Record<'_>| -> bool {
        match deliver_record(record, on_record) {
            Ok(Flow::Continue) => true,
            Ok(Flow::Stop) => {
                stopped = true;
                false
            }
            Err(e) => {
                failed = Some(e);
                false
            }
        }
    };
    let end = salvage_records(path, |salvaged| match salvaged {
        Salvaged::Seed(record) => hand_on(record),
        Salvaged::File { record, kept } => {
            if !matches!(
                record,
                Record::Schema { .. }
                    | Record::Channel(_)
                    | Record::Metadata(_)
                    | Record::Message { .. }
            ) {
                return true;
            }
            if skip > 0 {
                skip -= 1;
                return true;
            }
            !kept || hand_on(record)
        }
    })
    .map_err(|e| match e {
        crate::recording::reader::ReadError::Io { path, source } => {
            ConvertError::Io { path, source }
        }
        other => ConvertError::Io {
            path: path.to_owned(),
            source: std::io::Error::other(other),
        },
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    if stopped {
        return Ok(SourceEnd::Stopped);
    }
    if end.spans.is_empty() && end.messages_unaccounted == 0 && end.messages_dropped == 0 {
        // A record of a private opcode (not a damaged chunk): nothing was wrong.
        return Ok(SourceEnd::Complete);
    }
    Ok(SourceEnd::Damaged { salvage: end })
}

/// The fast path of [`read_mcap`]; `None` when it met damage (everything before it handed on).
fn read_linear(
    path: &Path,
    pool: Option<&rayon::Scope<'_>>,
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<Option<SourceEnd>, ConvertError> {
    let file = fs_err::File::open(path).map_err(io_err(path))?;
    let file_len = file.metadata().map_err(io_err(path))?.len();
    let mut file = std::io::BufReader::with_capacity(256 * 1024, file);
    // No record is longer than the file: a damaged length must not make the reader allocate more.
    let options = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_emit_chunks(true)
        .with_record_length_limit(usize::try_from(file_len.max(1)).unwrap_or(usize::MAX));
    let mut reader = LinearReader::new_with_options(options);
    let ahead = pool.map_or(0, |_| {
        CHUNKS_AHEAD_PER_THREAD * rayon::current_num_threads().max(1)
    });
    let mut queue: VecDeque<Pending> = VecDeque::with_capacity(ahead + 1);
    let mut offset: u64 = 0;
    loop {
        let read_timer = Timer::start(Stage::Read);
        let Some(event) = reader.next_event() else {
            break;
        };
        let Ok(event) = event else {
            drop(read_timer);
            return drain(&mut queue, 0, on_record).map(|end| end.filter(is_stopped));
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = loop {
                    match file.read(reader.insert(need)) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(io_err(path)(e)),
                    }
                };
                offset += n as u64;
                reader.notify_read(n);
                drop(read_timer);
            }
            LinearReadEvent::Record { opcode, data } => {
                if opcode == op::DATA_END {
                    drop(read_timer);
                    return Ok(match drain(&mut queue, 0, on_record)? {
                        Some(end) => Some(end).filter(is_stopped),
                        None => Some(SourceEnd::Complete),
                    });
                }
                if !is_known_opcode(opcode) {
                    // A private record, or a chunk whose opcode byte is damaged: the salvage rules tell.
                    drop(read_timer);
                    return drain(&mut queue, 0, on_record).map(|end| end.filter(is_stopped));
                }
                if opcode == op::CHUNK {
                    let (tx, rx) = mpsc::sync_channel(1);
                    if let Some(scope) = pool {
                        let body = data.to_vec();
                        drop(read_timer);
                        scope.spawn(move |_| {
                            let _t = Timer::start(Stage::Read);
                            let _ = tx.send(chunk_records(&body));
                        });
                    } else {
                        let _ = tx.send(chunk_records(data));
                        drop(read_timer);
                    }
                    queue.push_back(Pending::Chunk {
                        offset,
                        records: rx,
                    });
                } else if queue.is_empty() {
                    drop(read_timer);
                    if let Some(end) = deliver(opcode, data, offset, on_record)? {
                        return Ok(Some(end).filter(is_stopped));
                    }
                } else {
                    drop(read_timer);
                    queue.push_back(Pending::Record {
                        offset,
                        opcode,
                        body: data.to_vec(),
                    });
                }
                if let Some(end) = drain(&mut queue, ahead, on_record)? {
                    return Ok(Some(end).filter(is_stopped));
                }
            }
        }
    }
    // The reader ends without a data end record only on a clean EOF where none was required.
    Ok(match drain(&mut queue, 0, on_record)? {
        Some(end) => Some(end).filter(is_stopped),
        None => Some(SourceEnd::Complete),
    })
}

/// Whether the fast path ended because the consumer stopped (kept), not because of damage (then the salvage
/// path takes over).
fn is_stopped(end: &SourceEnd) -> bool {
    matches!(end, SourceEnd::Stopped)
}

/// An opcode of the MCAP specification (a record of any other is private to its writer, or damage).
fn is_known_opcode(opcode: u8) -> bool {
    matches!(opcode, op::HEADER..=op::DATA_END)
}

/// Hands on what waits until at most `keep` entries are left; `Some` when damage ended the stream.
fn drain(
    queue: &mut VecDeque<Pending>,
    keep: usize,
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<Option<SourceEnd>, ConvertError> {
    while queue.len() > keep {
        match queue.pop_front().expect("invariant: not empty") {
            Pending::Record {
                offset,
                opcode,
                body,
            } => {
                if let Some(end) = deliver(opcode, &body, offset, on_record)? {
                    return Ok(Some(end));
                }
            }
            Pending::Chunk { offset, records } => {
                let records = records
                    .recv()
                    .expect("invariant: the decompression task sends its result");
                let records = match records {
                    Ok(records) => records,
                    Err(error) => return Ok(Some(SourceEnd::damaged_at(offset, &error))),
                };
                // Nothing of a chunk is handed on unless every one of its records fits it and parses: the
                // salvage path drops such a chunk whole, and it skips as many records as this path handed on
                // (a chunk's first records handed on before a bad one would make it skip that many of the
                // records it keeps after the damage).
                let mut parsed = Vec::new();
                let mut rest = &records[..];
                while !rest.is_empty() {
                    let Some((opcode, body, next)) = split_record(rest) else {
                        return Ok(Some(SourceEnd::damaged_at(
                            offset,
                            &McapError::UnexpectedEoc,
                        )));
                    };
                    match crate::recording::parse_record(opcode, body) {
                        Ok(record) => parsed.push(record),
                        Err(error) => return Ok(Some(SourceEnd::damaged_at(offset, &error))),
                    }
                    rest = next;
                }
                for record in &parsed {
                    if deliver_record(record, on_record)? == Flow::Stop {
                        return Ok(Some(SourceEnd::Stopped));
                    }
                }
            }
        }
    }
    Ok(None)
}

/// The first record of `bytes` (opcode, body) and what follows it; `None` when it does not fit.
pub(crate) fn split_record(bytes: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let opcode = *bytes.first()?;
    let len = u64::from_le_bytes(bytes.get(1..9)?.try_into().ok()?);
    let end = 9usize.checked_add(usize::try_from(len).ok()?)?;
    let body = bytes.get(9..end)?;
    Some((opcode, body, &bytes[end..]))
}

/// Parses one record and hands it on; `Some` when it does not parse (damage at `offset`).
pub(crate) fn deliver(
    opcode: u8,
    body: &[u8],
    offset: u64,
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<Option<SourceEnd>, ConvertError> {
    let record = match crate::recording::parse_record(opcode, body) {
        Ok(record) => record,
        Err(error) => return Ok(Some(SourceEnd::damaged_at(offset, &error))),
    };
    let flow = deliver_record(&record, on_record)?;
    Ok((flow == Flow::Stop).then_some(SourceEnd::Stopped))
}

/// Hands on one parsed record (those the converter cares about).
fn deliver_record(
    record: &Record<'_>,
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<Flow, ConvertError> {
    Ok(match record {
        Record::Schema { header, data } => on_record(SourceRecord::Schema {
            id: header.id,
            name: &header.name,
            encoding: &header.encoding,
            data,
        })?,
        Record::Channel(c) => on_record(SourceRecord::Channel {
            id: c.id,
            schema_id: c.schema_id,
            topic: &c.topic,
            message_encoding: &c.message_encoding,
        })?,
        Record::Metadata(m) => on_record(SourceRecord::Metadata {
            name: &m.name,
            entries: &m.metadata,
        })?,
        Record::Message { header, data } => on_record(SourceRecord::Message {
            channel_id: header.channel_id,
            log_time_ns: header.log_time,
            data,
        })?,
        _ => Flow::Continue,
    })
}

/// A chunk record's body → its records field, decompressed and CRC checked. zstd and uncompressed chunks are
/// read here; other compressions through the `mcap` crate's reader.
pub(crate) fn chunk_records(body: &[u8]) -> ChunkRecords {
    let Record::Chunk { header, data } = crate::recording::parse_record(op::CHUNK, body)? else {
        unreachable!("invariant: a chunk opcode parses as a chunk")
    };
    let records = match header.compression.as_str() {
        "" => data.into_owned(),
        "zstd" => {
            let declared = header.uncompressed_size;
            if declared > MAX_CHUNK_UNCOMPRESSED_BYTES {
                return Err(McapError::ChunkTooLarge(declared));
            }
            // A frame that says how big it is must agree with the header before anything is allocated.
            if let Ok(Some(frame)) = zstd::zstd_safe::get_frame_content_size(&data)
                && frame != declared
            {
                return Err(McapError::DecompressionError(format!(
                    "zstd frame holds {frame} bytes, the chunk header says {declared}"
                )));
            }
            let mut buf =
                Vec::with_capacity(usize::try_from(declared).expect("invariant: at most 1 GiB"));
            let n = zstd::bulk::Decompressor::new()
                .and_then(|mut d| d.decompress_to_buffer(&data[..], &mut buf))
                .map_err(|e| McapError::DecompressionError(e.to_string()))?;
            if n as u64 != declared {
                return Err(McapError::DecompressionError(format!(
                    "decompressed to {n} bytes, the chunk header says {declared}"
                )));
            }
            buf
        }
        _ => return expanded_records(body),
    };
    let calculated = crc32fast::hash(&records);
    if header.uncompressed_crc != 0 && header.uncompressed_crc != calculated {
        return Err(McapError::BadChunkCrc {
            saved: header.uncompressed_crc,
            calculated,
        });
    }
    Ok(records)
}

/// A chunk of another compression, expanded (and CRC checked) by the crate's reader, its records written
/// back as a records field.
fn expanded_records(body: &[u8]) -> ChunkRecords {
    let mut bytes = Vec::with_capacity(body.len() + 9);
    bytes.push(op::CHUNK);
    bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
    bytes.extend_from_slice(body);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_emit_chunks(false)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(
                usize::try_from(MAX_CHUNK_UNCOMPRESSED_BYTES).unwrap_or(usize::MAX),
            ),
    );
    let mut rest = &bytes[..];
    let mut records = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { opcode, data } => {
                records.push(opcode);
                records.extend_from_slice(&(data.len() as u64).to_le_bytes());
                records.extend_from_slice(data);
            }
        }
    }
    Ok(records)
}
