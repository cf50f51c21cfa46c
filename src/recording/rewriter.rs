//! Recording, rewriter: chunk records copied as they are + loose schemas, channels, messages, attachments and
//! metadata → one valid, indexed MCAP file (message indexes and chunk indexes rebuilt, statistics, summary
//! offsets, data and summary CRCs). Loose messages are chunked with zstd. Used by `recover`.
//!
//! A schema or channel is *declared* first and written to the data section only once something needs it: a
//! loose message, a copied chunk whose messages use it before the chunk defines it, or the end of the file.
//! A copied chunk that defines it itself writes nothing extra, so intact chunks come out byte for byte.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::records::{
    AttachmentHeader, Channel, ChunkHeader, MessageHeader, Metadata, Record, SchemaHeader, op,
};

use super::reader::ChunkItem;
use super::reader::scan::MAGIC_LEN;

// The reader's scan and this writer agree on the length of the magic that closes a file.
const _: () = assert!(mcap::MAGIC.len() as u64 == MAGIC_LEN);

/// Options of the output file.
#[derive(Debug, Clone)]
pub(crate) struct RewriteOptions {
    pub profile: String,
    pub library: String,
    /// zstd level of the chunks built from loose messages.
    pub zstd_level: i32,
    /// Target uncompressed size of those chunks, in bytes.
    pub chunk_size_bytes: u64,
}

struct Declared<T> {
    record: T,
    written: bool,
}

/// A chunk as the rewriter wrote it: what reading the output back checks it against.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct WrittenChunk {
    /// Offset of the chunk record in the output.
    pub offset: u64,
    /// Length of the whole record, prefix included.
    pub record_len: u64,
    pub header: ChunkHeader,
    /// For a chunk copied as it was read (decompressed and CRC checked on the way in): what it holds and the
    /// CRC-32 of its whole record. `None` for a chunk built here from loose records.
    pub copied: Option<CopiedChunk>,
    /// CRC-32 of the bodies of the message index records written after the chunk, in order.
    pub message_indexes_crc: u32,
}

/// What a copied chunk holds (known from reading it in the input).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct CopiedChunk {
    /// CRC-32 of the whole chunk record (opcode, length, body).
    pub record_crc: u32,
    /// Ids of the schema and channel records inside it, in order.
    pub schema_ids: Vec<u16>,
    pub channel_ids: Vec<u16>,
    /// Its messages per channel id.
    pub message_counts: BTreeMap<u16, u64>,
}

/// What [`Rewriter::finish`] wrote, besides the bytes.
#[derive(Debug, Clone, Default)]
pub(crate) struct Written {
    /// Every chunk, in file order.
    pub chunks: Vec<WrittenChunk>,
    /// The summary's statistics, chunk, attachment and metadata indexes, as written.
    pub statistics: mcap::records::Statistics,
    pub chunk_indexes: Vec<mcap::records::ChunkIndex>,
    pub attachment_indexes: Vec<mcap::records::AttachmentIndex>,
    pub metadata_indexes: Vec<mcap::records::MetadataIndex>,
    /// Offset of the data end record.
    pub data_end_offset: u64,
}

/// A chunk being filled with loose records.
#[derive(Default)]
struct OpenChunk {
    records: Vec<u8>,
    indexes: BTreeMap<u16, Vec<(u64, u64)>>,
    bounds_ns: Option<(u64, u64)>,
}

/// Writes an MCAP file from copied chunks and loose records.
pub(crate) struct Rewriter<W: Write + Seek> {
    out: W,
    /// Bytes written so far (the position in the file).
    pos: u64,
    data_crc: crc32fast::Hasher,
    options: RewriteOptions,
    schemas: BTreeMap<u16, Declared<(SchemaHeader, Vec<u8>)>>,
    channels: BTreeMap<u16, Declared<Channel>>,
    open: OpenChunk,
    compressor: zstd::bulk::Compressor<'static>,
    chunk_indexes: Vec<mcap::records::ChunkIndex>,
    chunks: Vec<WrittenChunk>,
    attachment_indexes: Vec<mcap::records::AttachmentIndex>,
    metadata_indexes: Vec<mcap::records::MetadataIndex>,
    channel_message_counts: BTreeMap<u16, u64>,
    bounds_ns: Option<(u64, u64)>,
    body: Vec<u8>,
}

fn extend_bounds(bounds: &mut Option<(u64, u64)>, t: u64) {
    *bounds = Some(bounds.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
}

/// Little-endian field encoders for record bodies.
trait Put {
    fn u16(&mut self, v: u16);
    fn u32(&mut self, v: u32);
    fn u64(&mut self, v: u64);
    fn string(&mut self, s: &str);
    fn string_map(&mut self, m: &BTreeMap<String, String>);
}

impl Put for Vec<u8> {
    fn u16(&mut self, v: u16) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(len32(s.len()));
        self.extend_from_slice(s.as_bytes());
    }
    fn string_map(&mut self, m: &BTreeMap<String, String>) {
        let len: usize = m.iter().map(|(k, v)| 8 + k.len() + v.len()).sum();
        self.u32(len32(len));
        for (k, v) in m {
            self.string(k);
            self.string(v);
        }
    }
}

fn len32(n: usize) -> u32 {
    u32::try_from(n)
        .expect("invariant: strings and maps read from an MCAP file fit its u32 lengths")
}

fn schema_body(body: &mut Vec<u8>, header: &SchemaHeader, data: &[u8]) {
    body.u16(header.id);
    body.string(&header.name);
    body.string(&header.encoding);
    body.u32(len32(data.len()));
    body.extend_from_slice(data);
}

fn channel_body(body: &mut Vec<u8>, c: &Channel) {
    body.u16(c.id);
    body.u16(c.schema_id);
    body.string(&c.topic);
    body.string(&c.message_encoding);
    body.string_map(&c.metadata);
}

fn message_indexes_body(body: &mut Vec<u8>, channel_id: u16, entries: &[(u64, u64)]) {
    body.u16(channel_id);
    body.u32(len32(entries.len() * 16));
    for &(t, offset) in entries {
        body.u64(t);
        body.u64(offset);
    }
}

/// The body of a message index record as this writer writes it (what [`WrittenChunk::message_indexes_crc`]
/// covers), for a record read back.
pub(crate) fn message_index_body(body: &mut Vec<u8>, index: &mcap::records::MessageIndex) {
    body.u16(index.channel_id);
    body.u32(len32(index.records.len() * 16));
    for entry in &index.records {
        body.u64(entry.log_time);
        body.u64(entry.offset);
    }
}

impl<W: Write + Seek> Rewriter<W> {
    /// Starts a file: magic and header.
    pub fn new(out: W, options: RewriteOptions) -> std::io::Result<Self> {
        let compressor = zstd::bulk::Compressor::new(options.zstd_level)?;
        let mut w = Self {
            out,
            pos: 0,
            data_crc: crc32fast::Hasher::new(),
            options,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            open: OpenChunk::default(),
            compressor,
            chunk_indexes: Vec::new(),
            chunks: Vec::new(),
            attachment_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            channel_message_counts: BTreeMap::new(),
            bounds_ns: None,
            body: Vec::new(),
        };
        w.put(mcap::MAGIC)?;
        let mut body = std::mem::take(&mut w.body);
        body.clear();
        body.string(&w.options.profile);
        body.string(&w.options.library);
        w.record(op::HEADER, &body)?;
        w.body = body;
        Ok(w)
    }

    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.out.write_all(bytes)?;
        self.data_crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }

    fn record(&mut self, opcode: u8, body: &[u8]) -> std::io::Result<()> {
        let mut prefix = [0u8; 9];
        prefix[0] = opcode;
        prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
        self.put(&prefix)?;
        self.put(body)
    }

    /// Builds a record body in the reused buffer and writes it.
    fn write_with(&mut self, opcode: u8, fill: impl FnOnce(&mut Vec<u8>)) -> std::io::Result<()> {
        let mut body = std::mem::take(&mut self.body);
        body.clear();
        fill(&mut body);
        let result = self.record(opcode, &body);
        self.body = body;
        result
    }

    /// Whether a schema with this id was declared.
    #[must_use]
    pub(crate) fn has_schema(&self, id: u16) -> bool {
        self.schemas.contains_key(&id)
    }

    /// The schema declared with this id.
    #[must_use]
    pub fn schema(&self, id: u16) -> Option<(&SchemaHeader, &[u8])> {
        self.schemas
            .get(&id)
            .map(|d| (&d.record.0, &d.record.1[..]))
    }

    /// The channel declared with this id.
    #[must_use]
    pub fn channel(&self, id: u16) -> Option<&Channel> {
        self.channels.get(&id).map(|d| &d.record)
    }

    /// Declares a schema (the caller has checked that its id is new and not 0).
    pub(crate) fn declare_schema(&mut self, header: &SchemaHeader, data: &[u8]) {
        self.schemas.entry(header.id).or_insert_with(|| Declared {
            record: (header.clone(), data.to_vec()),
            written: false,
        });
    }

    /// Declares a channel (the caller has checked that its id is new and its schema declared or 0).
    pub(crate) fn declare_channel(&mut self, channel: &Channel) {
        self.channels.entry(channel.id).or_insert_with(|| Declared {
            record: channel.clone(),
            written: false,
        });
    }

    fn ensure_schema_written(&mut self, id: u16) -> std::io::Result<()> {
        let Some(d) = self.schemas.get_mut(&id) else {
            return Ok(());
        };
        if d.written {
            return Ok(());
        }
        d.written = true;
        let (header, data) = d.record.clone();
        self.write_with(op::SCHEMA, |b| schema_body(b, &header, &data))
    }

    fn ensure_channel_written(&mut self, id: u16) -> std::io::Result<()> {
        let Some(d) = self.channels.get_mut(&id) else {
            return Ok(());
        };
        if d.written {
            return Ok(());
        }
        d.written = true;
        let channel = d.record.clone();
        self.ensure_schema_written(channel.schema_id)?;
        self.write_with(op::CHANNEL, |b| channel_body(b, &channel))
    }

    /// Adds a loose message on a declared channel to the chunk being built.
    pub fn message(&mut self, header: &MessageHeader, data: &[u8]) -> std::io::Result<()> {
        self.ensure_channel_written(header.channel_id)?;
        let open = &mut self.open;
        let offset = open.records.len() as u64;
        open.records.push(op::MESSAGE);
        open.records.u64(22 + data.len() as u64);
        open.records.u16(header.channel_id);
        open.records.u32(header.sequence);
        open.records.u64(header.log_time);
        open.records.u64(header.publish_time);
        open.records.extend_from_slice(data);
        open.indexes
            .entry(header.channel_id)
            .or_default()
            .push((header.log_time, offset));
        extend_bounds(&mut open.bounds_ns, header.log_time);
        extend_bounds(&mut self.bounds_ns, header.log_time);
        *self
            .channel_message_counts
            .entry(header.channel_id)
            .or_default() += 1;
        if open.records.len() as u64 >= self.options.chunk_size_bytes {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// Writes the chunk being built, if it holds anything.
    fn flush_chunk(&mut self) -> std::io::Result<()> {
        if self.open.records.is_empty() {
            return Ok(());
        }
        let open = std::mem::take(&mut self.open);
        let compressed = self.compressor.compress(&open.records)?;
        let (start, end) = open.bounds_ns.unwrap_or((0, 0));
        let header = ChunkHeader {
            message_start_time: start,
            message_end_time: end,
            uncompressed_size: open.records.len() as u64,
            uncompressed_crc: crc32fast::hash(&open.records),
            compression: "zstd".to_owned(),
            compressed_size: compressed.len() as u64,
        };
        let chunk_start = self.pos;
        let mut prefix = Vec::with_capacity(9 + 44);
        prefix.push(op::CHUNK);
        prefix.u64(8 + 8 + 8 + 4 + 4 + 4 + 8 + compressed.len() as u64);
        prefix.u64(start);
        prefix.u64(end);
        prefix.u64(header.uncompressed_size);
        prefix.u32(header.uncompressed_crc);
        prefix.string(&header.compression);
        prefix.u64(header.compressed_size);
        self.put(&prefix)?;
        self.put(&compressed)?;
        let chunk_length = self.pos - chunk_start;
        self.finish_chunk(&header, chunk_start, chunk_length, &open.indexes, None)
    }

    /// Writes the message indexes of the chunk just written and remembers its chunk index.
    fn finish_chunk(
        &mut self,
        header: &ChunkHeader,
        chunk_start: u64,
        chunk_length: u64,
        indexes: &BTreeMap<u16, Vec<(u64, u64)>>,
        copied: Option<CopiedChunk>,
    ) -> std::io::Result<()> {
        let indexes_start = self.pos;
        let mut message_index_offsets = BTreeMap::new();
        let mut indexes_crc = crc32fast::Hasher::new();
        for (&channel_id, entries) in indexes {
            message_index_offsets.insert(channel_id, self.pos);
            self.write_with(op::MESSAGE_INDEX, |b| {
                message_indexes_body(b, channel_id, entries);
                indexes_crc.update(b);
            })?;
        }
        self.chunks.push(WrittenChunk {
            offset: chunk_start,
            record_len: chunk_length,
            header: header.clone(),
            copied,
            message_indexes_crc: indexes_crc.finalize(),
        });
        self.chunk_indexes.push(mcap::records::ChunkIndex {
            message_start_time: header.message_start_time,
            message_end_time: header.message_end_time,
            chunk_start_offset: chunk_start,
            chunk_length,
            message_index_offsets,
            message_index_length: self.pos - indexes_start,
            compression: header.compression.clone(),
            compressed_size: header.compressed_size,
            uncompressed_size: header.uncompressed_size,
        });
        Ok(())
    }

    /// Copies an intact chunk record (`record`: opcode, length, body, exactly as read) whose records are
    /// `items`. Every schema and channel it defines must have been declared with the same content, and every
    /// message's channel declared. Schemas and channels its records use before it defines them are written
    /// first; message indexes and the chunk index are rebuilt from `items`.
    pub(crate) fn copy_chunk(
        &mut self,
        record: &[u8],
        header: &ChunkHeader,
        items: &[ChunkItem<'_>],
    ) -> std::io::Result<()> {
        self.flush_chunk()?;
        // What the chunk defines before it uses it needs nothing; anything else goes before the chunk.
        let mut defined_schemas = Vec::new();
        let mut defined_channels = Vec::new();
        let mut message_counts: BTreeMap<u16, u64> = BTreeMap::new();
        let mut indexes: BTreeMap<u16, Vec<(u64, u64)>> = BTreeMap::new();
        for item in items {
            match &item.record {
                Record::Schema { header, .. } => defined_schemas.push(header.id),
                Record::Channel(c) => {
                    if c.schema_id != 0 && !defined_schemas.contains(&c.schema_id) {
                        self.ensure_schema_written(c.schema_id)?;
                    }
                    defined_channels.push(c.id);
                }
                Record::Message { header, .. } => {
                    if !defined_channels.contains(&header.channel_id) {
                        self.ensure_channel_written(header.channel_id)?;
                    }
                    *message_counts.entry(header.channel_id).or_default() += 1;
                    let offset = item.at.chunk_offset.unwrap_or(0);
                    indexes
                        .entry(header.channel_id)
                        .or_default()
                        .push((header.log_time, offset));
                    extend_bounds(&mut self.bounds_ns, header.log_time);
                    *self
                        .channel_message_counts
                        .entry(header.channel_id)
                        .or_default() += 1;
                }
                _ => {}
            }
        }
        for id in &defined_schemas {
            if let Some(d) = self.schemas.get_mut(id) {
                d.written = true;
            }
        }
        for id in &defined_channels {
            if let Some(d) = self.channels.get_mut(id) {
                d.written = true;
            }
        }
        let chunk_start = self.pos;
        self.put(record)?;
        let copied = CopiedChunk {
            record_crc: crc32fast::hash(record),
            schema_ids: defined_schemas,
            channel_ids: defined_channels,
            message_counts,
        };
        self.finish_chunk(
            header,
            chunk_start,
            record.len() as u64,
            &indexes,
            Some(copied),
        )
    }

    /// Writes an attachment (outside any chunk) and its index.
    pub fn attachment(&mut self, header: &AttachmentHeader, data: &[u8]) -> std::io::Result<()> {
        let offset = self.pos;
        let mut body = std::mem::take(&mut self.body);
        body.clear();
        body.u64(header.log_time);
        body.u64(header.create_time);
        body.string(&header.name);
        body.string(&header.media_type);
        body.u64(data.len() as u64);
        body.extend_from_slice(data);
        let crc = crc32fast::hash(&body);
        body.u32(crc);
        let result = self.record(op::ATTACHMENT, &body);
        let length = 9 + body.len() as u64;
        self.body = body;
        result?;
        self.attachment_indexes
            .push(mcap::records::AttachmentIndex {
                offset,
                length,
                log_time: header.log_time,
                create_time: header.create_time,
                data_size: data.len() as u64,
                name: header.name.clone(),
                media_type: header.media_type.clone(),
            });
        Ok(())
    }

    /// Writes a metadata record (outside any chunk) and its index.
    pub fn metadata(&mut self, metadata: &Metadata) -> std::io::Result<()> {
        let offset = self.pos;
        self.write_with(op::METADATA, |b| {
            b.string(&metadata.name);
            b.string_map(&metadata.metadata);
        })?;
        self.metadata_indexes.push(mcap::records::MetadataIndex {
            offset,
            length: self.pos - offset,
            name: metadata.name.clone(),
        });
        Ok(())
    }

    /// Writes what is left, the data end, the summary (schemas, channels, statistics, chunk, attachment and
    /// metadata indexes, summary offsets), the footer and the end magic; returns the output and what was
    /// written.
    pub fn finish(mut self) -> std::io::Result<(W, Written)> {
        self.flush_chunk()?;
        let schema_ids: Vec<u16> = self.schemas.keys().copied().collect();
        for id in schema_ids {
            self.ensure_schema_written(id)?;
        }
        let channel_ids: Vec<u16> = self.channels.keys().copied().collect();
        for id in channel_ids {
            self.ensure_channel_written(id)?;
        }
        let data_crc = std::mem::take(&mut self.data_crc).finalize();
        let data_end_offset = self.pos;
        self.write_with(op::DATA_END, |b| b.u32(data_crc))?;

        let summary_start = self.pos;
        let mut summary = Vec::new();
        let mut offsets = Vec::new();
        let mut group = |summary: &mut Vec<u8>, opcode: u8, fill: &mut dyn FnMut(&mut Vec<u8>)| {
            let start = summary.len();
            fill(summary);
            if summary.len() > start {
                offsets.push((
                    opcode,
                    summary_start + start as u64,
                    (summary.len() - start) as u64,
                ));
            }
        };
        let mut body = Vec::new();
        let push = |summary: &mut Vec<u8>, opcode: u8, body: &[u8]| {
            summary.push(opcode);
            summary.u64(body.len() as u64);
            summary.extend_from_slice(body);
        };
        group(&mut summary, op::SCHEMA, &mut |s| {
            for d in self.schemas.values() {
                body.clear();
                schema_body(&mut body, &d.record.0, &d.record.1);
                push(s, op::SCHEMA, &body);
            }
        });
        group(&mut summary, op::CHANNEL, &mut |s| {
            for d in self.channels.values() {
                body.clear();
                channel_body(&mut body, &d.record);
                push(s, op::CHANNEL, &body);
            }
        });
        let (start, end) = self.bounds_ns.unwrap_or((0, 0));
        group(&mut summary, op::STATISTICS, &mut |s| {
            body.clear();
            body.u64(self.channel_message_counts.values().sum());
            body.u16(u16::try_from(self.schemas.len()).expect("invariant: schema ids are u16"));
            body.u32(len32(self.channels.len()));
            body.u32(len32(self.attachment_indexes.len()));
            body.u32(len32(self.metadata_indexes.len()));
            body.u32(len32(self.chunk_indexes.len()));
            body.u64(start);
            body.u64(end);
            body.u32(len32(self.channel_message_counts.len() * 10));
            for (&id, &n) in &self.channel_message_counts {
                body.u16(id);
                body.u64(n);
            }
            push(s, op::STATISTICS, &body);
        });
        group(&mut summary, op::CHUNK_INDEX, &mut |s| {
            for c in &self.chunk_indexes {
                body.clear();
                body.u64(c.message_start_time);
                body.u64(c.message_end_time);
                body.u64(c.chunk_start_offset);
                body.u64(c.chunk_length);
                body.u32(len32(c.message_index_offsets.len() * 10));
                for (&id, &offset) in &c.message_index_offsets {
                    body.u16(id);
                    body.u64(offset);
                }
                body.u64(c.message_index_length);
                body.string(&c.compression);
                body.u64(c.compressed_size);
                body.u64(c.uncompressed_size);
                push(s, op::CHUNK_INDEX, &body);
            }
        });
        group(&mut summary, op::ATTACHMENT_INDEX, &mut |s| {
            for a in &self.attachment_indexes {
                body.clear();
                body.u64(a.offset);
                body.u64(a.length);
                body.u64(a.log_time);
                body.u64(a.create_time);
                body.u64(a.data_size);
                body.string(&a.name);
                body.string(&a.media_type);
                push(s, op::ATTACHMENT_INDEX, &body);
            }
        });
        group(&mut summary, op::METADATA_INDEX, &mut |s| {
            for m in &self.metadata_indexes {
                body.clear();
                body.u64(m.offset);
                body.u64(m.length);
                body.string(&m.name);
                push(s, op::METADATA_INDEX, &body);
            }
        });
        let summary_offset_start = summary_start + summary.len() as u64;
        for (opcode, group_start, group_length) in offsets {
            summary.push(op::SUMMARY_OFFSET);
            summary.u64(17);
            summary.push(opcode);
            summary.u64(group_start);
            summary.u64(group_length);
        }
        summary.push(op::FOOTER);
        summary.u64(20);
        summary.u64(summary_start);
        summary.u64(summary_offset_start);
        let crc = crc32fast::hash(&summary);
        summary.u32(crc);
        summary.extend_from_slice(mcap::MAGIC);
        self.out.write_all(&summary)?;
        let statistics = mcap::records::Statistics {
            message_count: self.channel_message_counts.values().sum(),
            schema_count: u16::try_from(self.schemas.len()).expect("invariant: schema ids are u16"),
            channel_count: len32(self.channels.len()),
            attachment_count: len32(self.attachment_indexes.len()),
            metadata_count: len32(self.metadata_indexes.len()),
            chunk_count: len32(self.chunk_indexes.len()),
            message_start_time: start,
            message_end_time: end,
            channel_message_counts: self.channel_message_counts,
        };
        Ok((
            self.out,
            Written {
                chunks: self.chunks,
                statistics,
                chunk_indexes: self.chunk_indexes,
                attachment_indexes: self.attachment_indexes,
                metadata_indexes: self.metadata_indexes,
                data_end_offset,
            },
        ))
    }
}
