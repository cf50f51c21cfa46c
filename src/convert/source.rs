//! Convert, stage 1: one MCAP file → its schemas, channels, metadata and messages in file order, streamed with
//! the `mcap` crate's sans-io `LinearReader` (memory bounded by the largest chunk). Damage ends the stream
//! with the byte offset where it was noticed; everything before it has been delivered.

use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::error::{ConvertError, io_err};
use super::profile::{Stage, Timer};

/// One record the converter cares about.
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

/// How reading a file ended.
#[derive(Debug)]
pub enum SourceEnd {
    /// The data section was read to its end.
    Complete { bytes: u64 },
    /// Damage (truncation, bad CRC, bad record) at or before `offset`; everything before was delivered.
    Damaged { offset: u64, error: mcap::McapError },
}

/// Streams the records of `path` into `on_record` until the data end record, EOF or damage.
/// Errors of `on_record` stop the stream and are returned as they are.
pub fn read_mcap(
    path: &Path,
    mut on_record: impl FnMut(SourceRecord<'_>) -> Result<(), ConvertError>,
) -> Result<SourceEnd, ConvertError> {
    let mut file = std::io::BufReader::with_capacity(
        256 * 1024,
        fs_err::File::open(path).map_err(io_err(path))?,
    );
    let options = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_emit_chunks(false);
    let mut reader = LinearReader::new_with_options(options);
    let mut offset: u64 = 0;
    loop {
        let read_timer = Timer::start(Stage::Read);
        let Some(event) = reader.next_event() else {
            break;
        };
        let event = match event {
            Ok(event) => event,
            Err(error) => return Ok(SourceEnd::Damaged { offset, error }),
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
                if opcode == mcap::records::op::DATA_END {
                    return Ok(SourceEnd::Complete { bytes: offset });
                }
                let record = match mcap::parse_record(opcode, data) {
                    Ok(record) => record,
                    Err(error) => return Ok(SourceEnd::Damaged { offset, error }),
                };
                drop(read_timer);
                match &record {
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
                    _ => {}
                }
            }
        }
    }
    // The reader ends without a data end record only on a clean EOF where none was required.
    Ok(SourceEnd::Complete { bytes: offset })
}
