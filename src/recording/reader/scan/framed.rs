//! Recording reader, scan, the framed pass: the data section of a file that can be read at offsets, framed by
//! the record headers read where they are, each chunk read by the pool task that expands it (in parallel,
//! into a reused, aligned buffer: no copy through the crate's `LinearReader` buffer), the data section CRC
//! put together from per-record CRCs (a chunk's from the same pass as its own CRC).
//!
//! It reads only what is regular: records that fit the file, up to the data end record. At the data end
//! record (after checking the data section CRC, as `LinearReader` does), at a footer, and at anything
//! irregular (a record that does not fit, the end of the file, a bad start magic), it hands the rest of the
//! pass to `LinearReader`, from that record on, with the same record length limit, so damage is reported
//! exactly as a pass of `LinearReader` alone reports it.

use std::io::{Read, Seek};

use mcap::McapError;
use mcap::records::{Record, op};

use super::{
    Batch, ChunkInfo, MAGIC_LEN, Pass, PassEnd, RECORD_PREFIX_LEN, ScanVisitor, Scanner,
    record_damage,
};

/// A source read at offsets, from any thread, without a cursor (a file).
pub trait ReadAt: Sync {
    /// Fills `buf` with the bytes at `offset`; an error if they are not all there.
    fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()>;

    /// The whole source as bytes in memory, when it is (a memory map): chunks are then borrowed from it
    /// rather than read into buffers.
    fn in_memory(&self) -> Option<&[u8]> {
        None
    }

    /// Says that the `len` bytes at `offset` of an [`in_memory`](Self::in_memory) source will not be read
    /// again soon: a memory map drops their page table entries here, in the pool task done with them, rather
    /// than all at once when it is unmapped (on the calling thread, after the pass).
    fn release(&self, _offset: u64, _len: usize) {}
}

/// A file mapped read-only ([`super::super::McapFile::memory_mapped`] says what that costs).
pub struct MappedFile {
    map: memmap2::Mmap,
}

impl MappedFile {
    /// Maps `file`, or `None` where it cannot be mapped (then it is read with `pread`).
    #[must_use]
    #[expect(unsafe_code, reason = "memory-mapping the file being read")]
    pub fn new(file: &std::fs::File) -> Option<Self> {
        if file.metadata().ok()?.len() == 0 {
            return None;
        }
        // SAFETY: the map is read-only (this process never writes through it), and every access is
        // bounds-checked against its length. What the compiler cannot see is another process shortening the file while it
        // is mapped: the pages past the new end then fault with SIGBUS. That is the documented price of the
        // map (`McapFile::memory_mapped`, `cat --no-mmap`), as for every mmap-based reader.
        let map = unsafe { memmap2::Mmap::map(file) }.ok()?;
        // Read once, front to back: the kernel reads ahead further and drops pages behind.
        let _ = map.advise(memmap2::Advice::Sequential);
        Some(Self { map })
    }
}

impl ReadAt for MappedFile {
    fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
        let bytes = usize::try_from(offset)
            .ok()
            .and_then(|at| self.map.get(at..at.checked_add(buf.len())?))
            .ok_or(std::io::ErrorKind::UnexpectedEof)?;
        buf.copy_from_slice(bytes);
        Ok(())
    }

    fn in_memory(&self) -> Option<&[u8]> {
        Some(&self.map)
    }

    #[expect(
        unsafe_code,
        reason = "dropping the page table entries of a read-only shared file map"
    )]
    fn release(&self, offset: u64, len: usize) {
        // Whole pages inside the range only: a page shared with a record still to be read keeps its entry.
        // (Where pages are larger than 4 KiB, an unaligned range is refused and nothing is released.)
        let page = 4096;
        let Ok(start) = usize::try_from(offset) else {
            return;
        };
        let first = start.next_multiple_of(page);
        let end = (start.saturating_add(len) / page * page).min(self.map.len() / page * page);
        if end > first {
            // SAFETY: `MADV_DONTNEED` on a shared, read-only file mapping only drops page table entries: the
            // pages stay in the page cache and a later read faults the same bytes back in. Nothing here
            // writes through the map, so no change is lost.
            let _ = unsafe {
                self.map.unchecked_advise_range(
                    memmap2::UncheckedAdvice::DontNeed,
                    first,
                    end - first,
                )
            };
        }
    }
}

impl ReadAt for std::fs::File {
    #[cfg(unix)]
    fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
        std::os::unix::fs::FileExt::read_exact_at(self, buf, offset)
    }

    #[cfg(windows)]
    fn read_exact_at(&self, mut buf: &mut [u8], mut offset: u64) -> std::io::Result<()> {
        while !buf.is_empty() {
            match std::os::windows::fs::FileExt::seek_read(self, buf, offset) {
                Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
                Ok(n) => {
                    buf = &mut buf[n..];
                    offset += n as u64;
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

/// How a framed pass ended.
pub(super) enum Framed {
    End(PassEnd),
    /// `LinearReader` reads the rest, from this pass.
    Rest(Pass),
}

/// Bytes read at once for record headers and the records between chunks.
const READ_AHEAD: usize = 16 * 1024;
/// Chunks at most this long are read with the records around them, on the calling thread.
const SMALL_CHUNK: u64 = 4096;
/// Longest compression name a chunk header is read for on the calling thread (a longer one: the whole chunk).
const MAX_COMPRESSION_NAME: usize = 1024;
/// Chunk header fields before the compression name: start and end time, uncompressed size and CRC, the
/// name's length.
const CHUNK_HEADER_BEFORE_NAME: usize = 8 + 8 + 8 + 4 + 4;

/// The bytes last read at `start` (record headers and the small records between chunks).
struct Window {
    start: u64,
    bytes: Vec<u8>,
}

impl Window {
    /// The `n` bytes at `pos` (which the caller knows are in the file of `file_len` bytes).
    fn get(
        &mut self,
        source: &dyn ReadAt,
        pos: u64,
        n: usize,
        file_len: u64,
    ) -> std::io::Result<&[u8]> {
        let inside = pos >= self.start && pos + n as u64 <= self.start + self.bytes.len() as u64;
        if !inside {
            let left = usize::try_from(file_len - pos).unwrap_or(usize::MAX);
            let len = n.max(READ_AHEAD).min(left);
            self.bytes.resize(len, 0);
            source.read_exact_at(&mut self.bytes, pos)?;
            self.start = pos;
        }
        let from = usize::try_from(pos - self.start).expect("invariant: inside the window");
        Ok(&self.bytes[from..from + n])
    }
}

impl<R: Read + Seek> Scanner<'_, R> {
    /// Reads the regular part of the data section from `pass.offset` (see the module docs).
    pub(super) fn framed(
        &mut self,
        pass: Pass,
        source: &dyn ReadAt,
        visitor: &mut impl ScanVisitor,
    ) -> Result<Framed, std::io::Error> {
        let file_len = self.file_len;
        // `LinearReader`'s limit on a record's length: the bytes from the pass's start to the end.
        let limit = file_len.saturating_sub(pass.limit_base).max(1);
        let mut window = Window {
            start: 0,
            bytes: Vec::new(),
        };
        // A file whose data end record saves no CRC (0) needs none computed for it; should the pass end
        // anywhere else, the CRC is computed then, from the source (`crc_from_source`).
        let unhashed_end = pass
            .data_crc
            .then(|| saved_data_crc(source, file_len))
            .flatten()
            .and_then(|(at, saved)| (saved == 0).then_some(at));
        let mut batch = Batch::framed(source, pass.data_crc && unhashed_end.is_none());
        let mut pos = pass.offset;
        if pass.start_magic {
            if file_len < MAGIC_LEN
                || window.get(source, 0, MAGIC_LEN as usize, file_len)? != mcap::MAGIC
            {
                return Ok(Framed::Rest(pass));
            }
            batch.add_crc(mcap::MAGIC);
            pos = MAGIC_LEN;
        }
        loop {
            if visitor.stopped() {
                return Ok(Framed::End(PassEnd::Stopped));
            }
            let rest = Pass {
                offset: pos,
                start_magic: false,
                data_crc: false,
                summary_crc: pass.summary_crc,
                limit_base: pass.limit_base,
            };
            if file_len - pos < RECORD_PREFIX_LEN {
                batch.flush(visitor)?;
                return Ok(Framed::Rest(rest));
            }
            let prefix = window.get(source, pos, RECORD_PREFIX_LEN as usize, file_len)?;
            let opcode = prefix[0];
            let len = u64::from_le_bytes(prefix[1..].try_into().expect("invariant: 8 bytes"));
            let fits = len <= limit && len <= file_len - pos - RECORD_PREFIX_LEN;
            if !fits || opcode == op::DATA_END || opcode == op::FOOTER {
                batch.flush(visitor)?;
                if fits {
                    let crc = match unhashed_end {
                        Some(at) if !(opcode == op::DATA_END && pos == at) => {
                            let from = if pass.start_magic { 0 } else { pass.offset };
                            Some(crc_from_source(source, from, pos)?)
                        }
                        _ => batch.data_crc(),
                    };
                    let body = window.get(
                        source,
                        pos + RECORD_PREFIX_LEN,
                        usize::try_from(len).expect("invariant: fits the file"),
                        file_len,
                    )?;
                    if let Some(error) = end_crc_error(opcode, body, crc) {
                        return Ok(Framed::End(PassEnd::Failed { offset: pos, error }));
                    }
                }
                return Ok(Framed::Rest(rest));
            }
            let next = pos + RECORD_PREFIX_LEN + len;
            if opcode == op::CHUNK {
                self.framed_chunk(&mut window, &mut batch, source, pos, len, visitor)?;
            } else {
                let record_len =
                    usize::try_from(RECORD_PREFIX_LEN + len).expect("invariant: fits the file");
                let bytes = window.get(source, pos, record_len, file_len)?;
                let crc = batch
                    .keeps_crc()
                    .then(|| (crc32fast::hash(bytes), record_len as u64));
                match crate::recording::parse_record(opcode, &bytes[RECORD_PREFIX_LEN as usize..]) {
                    Ok(record) => batch.push_record(pos, len, record, crc, visitor),
                    Err(error) => {
                        batch.flush(visitor)?;
                        visitor.damage(&record_damage(opcode, pos, next, &error));
                        return Ok(Framed::End(PassEnd::SkipRecord { next }));
                    }
                }
            }
            pos = next;
        }
    }

    /// The chunk record of body length `len` at `pos` (which fits the file): its header read here, its bytes
    /// by the pool task that expands it (a small chunk: read here with the records around it).
    fn framed_chunk(
        &mut self,
        window: &mut Window,
        batch: &mut Batch<'_>,
        source: &dyn ReadAt,
        pos: u64,
        len: u64,
        visitor: &mut impl ScanVisitor,
    ) -> std::io::Result<()> {
        let file_len = self.file_len;
        let record_len = RECORD_PREFIX_LEN + len;
        let body_at = pos + RECORD_PREFIX_LEN;
        let name_len = if len > SMALL_CHUNK {
            let fixed = window.get(source, body_at, CHUNK_HEADER_BEFORE_NAME, file_len)?;
            let n = u32::from_le_bytes(fixed[28..32].try_into().expect("invariant: 4 bytes"));
            usize::try_from(n)
                .ok()
                .filter(|&n| n <= MAX_COMPRESSION_NAME)
        } else {
            None
        };
        let Some(name_len) = name_len else {
            // Small (or odd): the whole record, here.
            let bytes = window.get(
                source,
                pos,
                usize::try_from(record_len).expect("invariant: fits the file"),
                file_len,
            )?;
            let header = match crate::recording::parse_record(op::CHUNK, &bytes[9..]) {
                Ok(Record::Chunk { header, .. }) => Some(header),
                _ => None,
            };
            let mut buf = batch.buffer();
            buf.extend_from_slice(bytes);
            let info = ChunkInfo {
                offset: pos,
                record_len,
                header,
            };
            let expand = visitor.expand(&info);
            return batch.push_chunk(info, buf, expand, visitor);
        };
        // The header as `parse_record` reads it from the whole body: its fields (the compressed size read
        // as 0, so that the data need not be there), then the compressed size checked against the body.
        let header_len = CHUNK_HEADER_BEFORE_NAME + name_len + 8;
        let mut head = window.get(source, body_at, header_len, file_len)?.to_vec();
        let size_at = header_len - 8;
        let compressed_size =
            u64::from_le_bytes(head[size_at..].try_into().expect("invariant: 8 bytes"));
        head[size_at..].fill(0);
        let header = match crate::recording::parse_record(op::CHUNK, &head) {
            Ok(Record::Chunk { mut header, .. }) if compressed_size <= len - header_len as u64 => {
                header.compressed_size = compressed_size;
                Some(header)
            }
            _ => None,
        };
        let info = ChunkInfo {
            offset: pos,
            record_len,
            header,
        };
        let expand = visitor.expand(&info);
        batch.push_unread_chunk(info, expand, visitor)
    }
}

/// Where the data end record is and the data section CRC it saves, found from the footer (where the summary
/// starts, or the footer itself in a file without a summary); `None` unless the end of the file has exactly
/// that shape.
fn saved_data_crc(source: &dyn ReadAt, file_len: u64) -> Option<(u64, u32)> {
    const FOOTER_BODY: u64 = 8 + 8 + 4;
    const DATA_END_LEN: usize = RECORD_PREFIX_LEN as usize + 4;
    let le64 = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("invariant: 8 bytes"));
    let footer_at = file_len.checked_sub(MAGIC_LEN + RECORD_PREFIX_LEN + FOOTER_BODY)?;
    let mut tail = [0u8; (RECORD_PREFIX_LEN + FOOTER_BODY + MAGIC_LEN) as usize];
    source.read_exact_at(&mut tail, footer_at).ok()?;
    if tail[0] != op::FOOTER || le64(&tail[1..9]) != FOOTER_BODY || tail[29..] != mcap::MAGIC[..] {
        return None;
    }
    let summary_start = le64(&tail[9..17]);
    let end = match summary_start {
        0 => footer_at,
        s if s <= footer_at => s,
        _ => return None,
    };
    let at = end.checked_sub(DATA_END_LEN as u64)?;
    let mut record = [0u8; DATA_END_LEN];
    source.read_exact_at(&mut record, at).ok()?;
    (record[0] == op::DATA_END && le64(&record[1..9]) == 4).then(|| {
        let saved = u32::from_le_bytes(record[9..].try_into().expect("invariant: 4 bytes"));
        (at, saved)
    })
}

/// The CRC-32 of the source's bytes `from..to`, read in pieces.
fn crc_from_source(source: &dyn ReadAt, from: u64, to: u64) -> std::io::Result<crc32fast::Hasher> {
    let mut hasher = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut at = from;
    while at < to {
        let n = usize::try_from(to - at)
            .unwrap_or(usize::MAX)
            .min(buf.len());
        source.read_exact_at(&mut buf[..n], at)?;
        hasher.update(&buf[..n]);
        at += n as u64;
    }
    Ok(hasher)
}

/// The error `LinearReader` gives at a data end record (`opcode`, `body`) when the data section CRC
/// (`crc`, of the bytes before it, when checked) is not the one it saves, or at a footer that comes without
/// a data end record before it, when the summary CRC it saves is not that of the bytes before it and its
/// first 16 bytes (what `LinearReader` compares then). `None` when the record does not parse: `LinearReader`
/// reports that.
fn end_crc_error(opcode: u8, body: &[u8], crc: Option<crc32fast::Hasher>) -> Option<McapError> {
    let mut hasher = crc?;
    let saved_at = match opcode {
        op::DATA_END => 0,
        op::FOOTER if body.len() >= 20 => {
            hasher.update(&body[..16]);
            16
        }
        _ => return None,
    };
    let saved = u32::from_le_bytes(body.get(saved_at..saved_at + 4)?.try_into().ok()?);
    let calculated = hasher.finalize();
    (saved != 0 && saved != calculated).then_some(if opcode == op::DATA_END {
        McapError::BadDataCrc { saved, calculated }
    } else {
        McapError::BadSummaryCrc { saved, calculated }
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::fmt::Write as _;
    use std::io::Cursor;

    use super::super::{ChunkItem, ChunkStatus, Damage, ScanOptions, scan, scan_at};
    use super::*;

    impl ReadAt for Vec<u8> {
        fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
            let from = usize::try_from(offset).unwrap_or(usize::MAX);
            let bytes = self
                .get(from..from.saturating_add(buf.len()))
                .ok_or(std::io::ErrorKind::UnexpectedEof)?;
            buf.copy_from_slice(bytes);
            Ok(())
        }
    }

    /// Every call a scan makes, as text.
    #[derive(Default)]
    struct Log(String);

    impl ScanVisitor for Log {
        fn record(&mut self, offset: u64, len: u64, record: &Record<'_>) {
            writeln!(self.0, "record {offset} {len} {}", record.opcode()).unwrap();
        }
        fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
            writeln!(self.0, "chunk {info:?} {status:?}").unwrap();
            for i in items {
                writeln!(self.0, "  {:?} {} {}", i.at, i.len, i.record.opcode()).unwrap();
            }
        }
        fn damage(&mut self, damage: &Damage) {
            writeln!(self.0, "damage {damage:?}").unwrap();
        }
    }

    /// A file of uncompressed or zstd chunks of several sizes, records between them (metadata, an
    /// attachment), and a summary; with `crcs` false, its chunks and data end record save no CRC (0, as
    /// `rosbags` writes them).
    fn sample(compression: Option<mcap::Compression>, chunk_size: u64, crcs: bool) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .chunk_size(Some(chunk_size))
            .calculate_chunk_crcs(crcs)
            .calculate_data_section_crc(crcs)
            .create(&mut out)
            .unwrap();
        let schema = w.add_schema("S", "jsonschema", b"{}").unwrap();
        let channel = w
            .add_channel(schema, "/t", "json", &BTreeMap::new())
            .unwrap();
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        for i in 0..300u32 {
            // Bytes zstd cannot shrink much: its chunks are large too.
            let payload: Vec<u8> = (0..10 + (i as usize * 37) % 700)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    seed.to_le_bytes()[4]
                })
                .collect();
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: i,
                    log_time: u64::from(i),
                    publish_time: u64::from(i),
                },
                &payload,
            )
            .unwrap();
            if i % 120 == 0 {
                w.flush().unwrap();
                w.write_metadata(&mcap::records::Metadata {
                    name: format!("m{i}"),
                    metadata: BTreeMap::new(),
                })
                .unwrap();
                w.attach(&mcap::Attachment {
                    log_time: 1,
                    create_time: 2,
                    name: "a".into(),
                    media_type: "b".into(),
                    data: vec![7u8; 100].into(),
                })
                .unwrap();
            }
        }
        w.finish().unwrap();
        drop(w);
        out.into_inner()
    }

    fn both(bytes: &[u8], options: ScanOptions) -> (String, String) {
        let bytes = bytes.to_vec();
        let len = bytes.len() as u64;
        let (mut streamed, mut framed) = (Log::default(), Log::default());
        let a = scan(&mut Cursor::new(bytes.clone()), len, options, &mut streamed).unwrap();
        let b = scan_at(
            &mut Cursor::new(bytes.clone()),
            &bytes,
            len,
            options,
            &mut framed,
        )
        .unwrap();
        writeln!(streamed.0, "{a:?}").unwrap();
        writeln!(framed.0, "{b:?}").unwrap();
        (streamed.0, framed.0)
    }

    /// The framed pass makes the calls `LinearReader` alone makes, on the file, on every cut of it, and with
    /// a byte changed anywhere (CRCs, lengths, opcodes, magic, chunk headers, data end, footer), in files
    /// with CRCs and without (where the framed pass computes none unless the pass ends where the footer
    /// does not say the data end is).
    #[test]
    fn the_framed_pass_sees_what_the_linear_reader_sees() {
        for crcs in [true, false] {
            for file in [
                sample(None, 4000, crcs),
                sample(Some(mcap::Compression::Zstd), 9000, crcs),
            ] {
                same_calls_on_variants(&file, crcs);
            }
        }
    }

    #[test]
    fn the_data_end_crc_is_found_from_the_footer() {
        for crcs in [true, false] {
            let file = sample(None, 4000, crcs);
            let (at, saved) = saved_data_crc(&file, file.len() as u64).unwrap();
            assert_eq!(file[at as usize], op::DATA_END);
            assert_eq!(saved == 0, !crcs);
        }
        let mut file = sample(None, 4000, false);
        let len = file.len();
        file[len - 8 - 29] = op::DATA_END;
        assert_eq!(saved_data_crc(&file, len as u64), None, "not a footer");
        assert_eq!(saved_data_crc(&file[..20].to_vec(), 20), None, "too short");
    }

    /// `crcs`: whether the file saves CRCs (without them, a changed payload byte is no damage).
    fn same_calls_on_variants(file: &[u8], crcs: bool) {
        let options = [
            ScanOptions::STRICT,
            ScanOptions::SALVAGE,
            ScanOptions {
                validate_crcs: false,
                resync: false,
                stop_at_data_end: true,
            },
        ];
        let (a, b) = both(file, ScanOptions::STRICT);
        assert_eq!(a, b);
        assert!(a.matches("chunk ").count() > 10, "{a}");
        assert!(
            a.lines().any(|l| l.starts_with("chunk ")
                && l.split("record_len: ")
                    .nth(1)
                    .and_then(|r| r.split(',').next())
                    .and_then(|n| n.parse::<u64>().ok())
                    .is_some_and(|n| n > SMALL_CHUNK + 9)),
            "chunks read by the pool tasks: {a}"
        );
        let mut variants = Vec::new();
        for cut in (0..file.len()).step_by(file.len() / 150) {
            variants.push((cut, None));
        }
        for at in (0..file.len()).step_by(file.len() / 250) {
            for flip in [0x01u8, 0x80] {
                variants.push((file.len(), Some((at, flip))));
            }
        }
        let mut damaged = 0;
        for &(cut, flip) in &variants {
            let mut v = file[..cut].to_vec();
            if let Some((at, flip)) = flip {
                v[at] ^= flip;
            }
            for options in options {
                let (a, b) = both(&v, options);
                assert_eq!(a, b, "cut at {cut}, flip {flip:?}, {options:?}");
                damaged += usize::from(a.contains("damage") || a.contains("Bad"));
            }
        }
        let expected = if crcs {
            variants.len()
        } else {
            variants.len() / 16
        };
        assert!(damaged > expected, "{damaged} damaged scans");
    }
}
