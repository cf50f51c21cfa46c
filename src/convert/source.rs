//! Convert, stage 1: one MCAP file → its schemas, channels, metadata and messages in file order, streamed with
//! the `mcap` crate's sans-io `LinearReader` (memory bounded by a few chunks). Given a rayon scope, chunks are
//! decompressed (and CRC checked) on the pool a bounded number ahead of the records being handed on, still in
//! file order. Damage ends the stream with the byte offset where it was noticed; everything before it has been
//! delivered.

use std::collections::{BTreeMap, VecDeque};
use std::io::Read as _;
use std::path::Path;
use std::sync::mpsc;

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::error::{ConvertError, io_err};
use super::profile::{Stage, Timer};

/// One record the converter cares about.
#[derive(Clone, Copy)]
pub enum SourceRecord<'a> {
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
pub enum Flow {
    Continue,
    /// The consumer has what it wants: stop reading (ends the stream with [`SourceEnd::Stopped`]).
    Stop,
}

/// How reading a file ended.
#[derive(Debug)]
pub enum SourceEnd {
    /// The data section was read to its end.
    Complete { bytes: u64 },
    /// The consumer asked to stop.
    Stopped,
    /// Damage (truncation, bad CRC, bad record) at or before `offset`; everything before was delivered.
    Damaged { offset: u64, error: mcap::McapError },
}

/// Chunks decompressed ahead of the records being handed on, per thread of the pool.
const CHUNKS_AHEAD_PER_THREAD: usize = 2;

/// The largest uncompressed chunk accepted (a corrupt header must not make us allocate more).
const MAX_CHUNK_UNCOMPRESSED_BYTES: u64 = 1 << 30;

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

/// Streams the records of `path` into `on_record` until the data end record, EOF or damage.
/// Errors of `on_record` stop the stream and are returned as they are.
///
/// With `pool` (a scope of the rayon pool; the caller must not be one of its threads, and the pool needs a
/// thread free of blocking waits), chunks are decompressed on the pool ahead of the records handed on;
/// without, inline. The records and the damage reported are the same either way.
///
/// Damage met by the reader itself (a file cut off in a chunk) is read again inline from the start, the records
/// handed on already skipped: the inline reader hands on the records of a chunk up to the cut.
pub fn read_mcap(
    path: &Path,
    pool: Option<&rayon::Scope<'_>>,
    mut on_record: impl FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<SourceEnd, ConvertError> {
    let mut delivered = 0u64;
    if pool.is_some() {
        let mut counting = |r: SourceRecord<'_>| {
            delivered += 1;
            on_record(r)
        };
        if let Some(end) = read_linear(path, pool, &mut counting)? {
            return Ok(end);
        }
    }
    let mut skip = delivered;
    let mut skipping = |r: SourceRecord<'_>| {
        if skip > 0 {
            skip -= 1;
            return Ok(Flow::Continue);
        }
        on_record(r)
    };
    Ok(read_linear(path, None, &mut skipping)?
        .expect("invariant: the inline reader reports its own damage"))
}

/// [`read_mcap`]; `None` when, with `pool`, the reader met damage (everything before it handed on).
fn read_linear(
    path: &Path,
    pool: Option<&rayon::Scope<'_>>,
    on_record: &mut dyn FnMut(SourceRecord<'_>) -> Result<Flow, ConvertError>,
) -> Result<Option<SourceEnd>, ConvertError> {
    let mut file = std::io::BufReader::with_capacity(
        256 * 1024,
        fs_err::File::open(path).map_err(io_err(path))?,
    );
    let options = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_emit_chunks(pool.is_some());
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
        let event = match event {
            Ok(event) => event,
            Err(error) => {
                drop(read_timer);
                let earlier = drain(&mut queue, 0, on_record)?;
                return Ok(match (earlier, pool) {
                    (Some(end), _) => Some(end),
                    (None, Some(_)) => None,
                    (None, None) => Some(SourceEnd::Damaged { offset, error }),
                });
            }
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
                    return Ok(Some(
                        drain(&mut queue, 0, on_record)?
                            .unwrap_or(SourceEnd::Complete { bytes: offset }),
                    ));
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
                        return Ok(Some(end));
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
                    return Ok(Some(end));
                }
            }
        }
    }
    // The reader ends without a data end record only on a clean EOF where none was required.
    Ok(Some(
        drain(&mut queue, 0, on_record)?.unwrap_or(SourceEnd::Complete { bytes: offset }),
    ))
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
                    Err(error) => return Ok(Some(SourceEnd::Damaged { offset, error })),
                };
                let mut rest = &records[..];
                while !rest.is_empty() {
                    let Some((opcode, body, next)) = split_record(rest) else {
                        return Ok(Some(SourceEnd::Damaged {
                            offset,
                            error: McapError::UnexpectedEoc,
                        }));
                    };
                    if let Some(end) = deliver(opcode, body, offset, on_record)? {
                        return Ok(Some(end));
                    }
                    rest = next;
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
        Err(error) => return Ok(Some(SourceEnd::Damaged { offset, error })),
    };
    let flow = match &record {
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
    };
    Ok((flow == Flow::Stop).then_some(SourceEnd::Stopped))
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
            .with_validate_chunk_crcs(true),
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
