//! Recording reader: any MCAP file → its summary (constant time, CRC checked), its records in file order with
//! byte offsets ([`scan`]), messages through the index ([`McapFile::indexed_messages`]) or streamed
//! ([`messages`]). Everything is parsed by the `mcap` crate; errors name the file and the byte offset.
//!
//! | question | entry point |
//! |---|---|
//! | what does the summary say? | [`McapFile::read_summary`] |
//! | every record, chunks expanded, damage reported or read past | [`McapFile::scan`] with a [`ScanVisitor`] |
//! | messages in log-time order, filtered by topic/time, through the index | [`McapFile::indexed_messages`] |
//! | every message in file order, memory bounded by the largest chunk | [`messages`] |

pub mod scan;

use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::McapError;
use mcap::records::{Footer, op};
use mcap::sans_io::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, LinearReaderOptions, SummaryReadEvent,
    SummaryReader, SummaryReaderOptions,
};
use serde::Serialize;

pub use scan::{
    ChunkInfo, ChunkItem, ChunkStatus, ChunkWork, ChunkWorker, Damage, DamageKind, ScanEnd,
    ScanOptions, ScanVisitor, opcode_name,
};

/// Where something is in a file: the byte offset of a record, and for a record inside a chunk, the offset of
/// the chunk record plus the record's offset within the chunk's uncompressed records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
pub struct Location {
    /// Byte offset in the file (of the chunk, for a record inside one).
    pub offset: u64,
    /// Offset within the chunk's uncompressed records, for a record inside a chunk.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chunk_offset: Option<u64>,
}

impl Location {
    /// A byte offset in the file.
    #[must_use]
    pub const fn file(offset: u64) -> Self {
        Self {
            offset,
            chunk_offset: None,
        }
    }
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.chunk_offset {
            None => write!(f, "byte offset {}", self.offset),
            Some(inner) => write!(
                f,
                "byte offset {} (chunk), {inner} bytes into its records",
                self.offset
            ),
        }
    }
}

/// Errors of the recording reader.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("bad MCAP data in {path} at byte offset {offset}")]
    Mcap {
        path: PathBuf,
        offset: u64,
        #[source]
        source: McapError,
    },
    #[error(
        "bad MCAP data in {path} (a streamed read does not know the offset; `snakefarm doctor` finds it)"
    )]
    Stream {
        path: PathBuf,
        #[source]
        source: McapError,
    },
    #[error(
        "the summary of {path} fails its CRC (footer at byte offset {offset}): saved {saved:08x}, computed {computed:08x}"
    )]
    SummaryCrc {
        path: PathBuf,
        offset: u64,
        saved: u32,
        computed: u32,
    },
}

/// What the end of a file says about its summary.
#[derive(Debug, Clone)]
pub struct SummaryRead {
    /// The footer, when the file ends with one and the end magic.
    pub footer: Option<Footer>,
    /// Offset of the footer record.
    pub footer_offset: u64,
    /// The summary section, when the footer points to one.
    pub summary: Option<mcap::Summary>,
    /// Whether the summary CRC was checked (it is 0 when the writer did not compute it).
    pub crc_checked: bool,
}

/// An MCAP file opened for reading.
pub struct McapFile {
    path: PathBuf,
    file: BufReader<fs_err::File>,
    len: u64,
    /// Whether [`McapFile::scan`] reads the chunks through a memory map ([`McapFile::memory_mapped`]).
    memory_map: bool,
}

/// Footer record (opcode, length, body) followed by the end magic.
const FOOTER_AND_MAGIC_LEN: u64 = 9 + 20 + 8;

impl McapFile {
    /// Opens `path`.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let io = |source| ReadError::Io {
            path: path.to_owned(),
            source,
        };
        let file = fs_err::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        Ok(Self {
            path: path.to_owned(),
            file: BufReader::with_capacity(64 * 1024, file),
            len,
            memory_map: false,
        })
    }

    /// Has [`McapFile::scan`] read the file's chunks through a read-only memory map instead of `pread` into
    /// buffers: no copy from the page cache (a sixth of `cat`'s time on an uncompressed bag). The
    /// price is the one every mmap reader pays: a file that another process *shortens* while it is read
    /// ends this one with `SIGBUS` (a file that grows, as a recording does, is safe; damage already on disk
    /// is reported as without the map). Where the map cannot be made (a pipe, an empty file, an unusual
    /// file system), the scan reads as without it.
    #[must_use]
    pub fn memory_mapped(mut self, yes: bool) -> Self {
        self.memory_map = yes;
        self
    }

    /// The file's path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's length in bytes.
    #[must_use]
    pub fn len(&self) -> u64 {
        self.len
    }

    /// Whether the file is empty.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn io(&self, source: std::io::Error) -> ReadError {
        ReadError::Io {
            path: self.path.clone(),
            source,
        }
    }

    fn mcap(&self, offset: u64, source: McapError) -> ReadError {
        ReadError::Mcap {
            path: self.path.clone(),
            offset,
            source,
        }
    }

    /// Reads the footer and the summary section it points to, and checks the summary CRC. Reads only the end
    /// of the file: the time does not depend on the size of the data section.
    pub fn read_summary(&mut self) -> Result<SummaryRead, ReadError> {
        let footer_offset = self.len.saturating_sub(FOOTER_AND_MAGIC_LEN);
        let footer = self.read_footer(footer_offset)?;
        let mut reader = SummaryReader::new_with_options(
            SummaryReaderOptions::default()
                .with_file_size(self.len)
                .with_record_length_limit(usize::try_from(self.len).unwrap_or(usize::MAX).max(1)),
        );
        let mut pos = 0u64;
        while let Some(event) = reader.next_event() {
            let event = event.map_err(|e| {
                self.mcap(
                    footer.map_or(footer_offset, |f| f.summary_start.max(pos)),
                    e,
                )
            })?;
            match event {
                SummaryReadEvent::ReadRequest(n) => {
                    let read =
                        scan_read(&mut self.file, reader.insert(n)).map_err(|e| self.io(e))?;
                    pos += read as u64;
                    reader.notify_read(read);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    pos = self.file.seek(to).map_err(|e| self.io(e))?;
                    reader.notify_seeked(pos);
                }
            }
        }
        let summary = reader.finish();
        let mut crc_checked = false;
        if let (Some(footer), Some(_)) = (footer, &summary)
            && footer.summary_crc != 0
        {
            let computed = self.crc_of(footer.summary_start, footer_offset + 9 + 16)?;
            if computed != footer.summary_crc {
                return Err(ReadError::SummaryCrc {
                    path: self.path.clone(),
                    offset: footer_offset,
                    saved: footer.summary_crc,
                    computed,
                });
            }
            crc_checked = true;
        }
        Ok(SummaryRead {
            footer,
            footer_offset,
            summary,
            crc_checked,
        })
    }

    /// The header record (right after the start magic).
    pub(crate) fn read_header(&mut self) -> Result<mcap::records::Header, ReadError> {
        let offset = scan::MAGIC_LEN;
        match self.read_record_at(offset, None)? {
            mcap::records::Record::Header(h) => Ok(h),
            _ => Err(self.mcap(offset, McapError::BadMagic)),
        }
    }

    /// The metadata record a metadata index points to.
    pub(crate) fn read_metadata(
        &mut self,
        index: &mcap::records::MetadataIndex,
    ) -> Result<mcap::records::Metadata, ReadError> {
        match self.read_record_at(index.offset, Some(index.length))? {
            mcap::records::Record::Metadata(m) => Ok(m),
            _ => Err(self.mcap(index.offset, McapError::BadIndex)),
        }
    }

    /// Reads and parses the record at `offset` (whose whole length, prefix included, is `expected_len` when an
    /// index says so).
    fn read_record_at(
        &mut self,
        offset: u64,
        expected_len: Option<u64>,
    ) -> Result<mcap::records::Record<'static>, ReadError> {
        let mut prefix = [0u8; 9];
        if offset.saturating_add(9) > self.len {
            return Err(self.mcap(offset, McapError::UnexpectedEof));
        }
        self.file
            .seek(SeekFrom::Start(offset))
            .map_err(|e| self.io(e))?;
        self.file.read_exact(&mut prefix).map_err(|e| self.io(e))?;
        let len = u64::from_le_bytes(prefix[1..].try_into().expect("invariant: 8 bytes"));
        let end = offset.saturating_add(9).saturating_add(len);
        if end > self.len || expected_len.is_some_and(|l| l != 9 + len) {
            return Err(self.mcap(offset, McapError::BadIndex));
        }
        let mut body = vec![0u8; usize::try_from(len).expect("invariant: shorter than the file")];
        self.file.read_exact(&mut body).map_err(|e| self.io(e))?;
        crate::recording::parse_record(prefix[0], &body)
            .map(mcap::records::Record::into_owned)
            .map_err(|e| self.mcap(offset, e))
    }

    /// The footer at `offset`, when the file ends with a footer record and the end magic.
    fn read_footer(&mut self, offset: u64) -> Result<Option<Footer>, ReadError> {
        if self.len < FOOTER_AND_MAGIC_LEN + scan::MAGIC_LEN {
            return Ok(None);
        }
        let mut tail = [0u8; FOOTER_AND_MAGIC_LEN as usize];
        self.file
            .seek(SeekFrom::Start(offset))
            .map_err(|e| self.io(e))?;
        self.file.read_exact(&mut tail).map_err(|e| self.io(e))?;
        if tail[0] != op::FOOTER || tail[29..] != *mcap::MAGIC {
            return Ok(None);
        }
        match crate::recording::parse_record(op::FOOTER, &tail[9..29]) {
            Ok(mcap::records::Record::Footer(footer)) => Ok(Some(footer)),
            Ok(_) => Ok(None),
            Err(e) => Err(self.mcap(offset, e)),
        }
    }

    /// CRC-32 of the bytes `start..end`.
    fn crc_of(&mut self, start: u64, end: u64) -> Result<u32, ReadError> {
        if start > end || end > self.len {
            return Err(self.mcap(start, McapError::BadFooter));
        }
        self.file
            .seek(SeekFrom::Start(start))
            .map_err(|e| self.io(e))?;
        let mut hasher = crc32fast::Hasher::new();
        let mut remaining = end - start;
        let mut buf = vec![0u8; 64 * 1024];
        while remaining > 0 {
            let n = usize::try_from(remaining.min(buf.len() as u64))
                .expect("invariant: fits the buffer");
            self.file
                .read_exact(&mut buf[..n])
                .map_err(|e| self.io(e))?;
            hasher.update(&buf[..n]);
            remaining -= n as u64;
        }
        Ok(hasher.finalize())
    }

    /// Scans the whole file from the start (see [`scan::scan`]).
    pub fn scan(
        &mut self,
        options: ScanOptions,
        visitor: &mut impl ScanVisitor,
    ) -> Result<ScanEnd, ReadError> {
        let len = self.len;
        if self.memory_map
            && let Some(map) = scan::MappedFile::new(self.file.get_ref().file())
        {
            return scan::scan_at(&mut self.file, &map, len, options, visitor)
                .map_err(|e| self.io(e));
        }
        // A second handle on the file, read at offsets by the pool tasks that expand the chunks.
        let at = self
            .file
            .get_ref()
            .file()
            .try_clone()
            .map_err(|e| self.io(e))?;
        scan::scan_at(&mut self.file, &at, len, options, visitor).map_err(|e| self.io(e))
    }

    /// Calls `on_message` for each message the index selects, in the order `options` asks for (log time by
    /// default), until it returns `false`. The crate's indexed reader does not check chunk CRCs: integrity is
    /// the scan's job.
    pub fn indexed_messages(
        &mut self,
        summary: &mcap::Summary,
        options: IndexedReaderOptions,
        mut on_message: impl FnMut(&mcap::records::MessageHeader, &[u8]) -> bool,
    ) -> Result<(), ReadError> {
        let mut reader = IndexedReader::new_with_options(
            summary,
            options.with_record_length_limit(
                usize::try_from(self.len.max(scan::MAX_CHUNK_UNCOMPRESSED_BYTES))
                    .unwrap_or(usize::MAX),
            ),
        )
        .map_err(|e| self.mcap(0, e))?;
        let mut buffer = Vec::new();
        let mut last_offset = 0;
        while let Some(event) = reader.next_event() {
            match event.map_err(|e| ReadError::Mcap {
                path: self.path.clone(),
                offset: last_offset,
                source: e,
            })? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    last_offset = offset;
                    if offset.saturating_add(length as u64) > self.len {
                        return Err(self.mcap(offset, McapError::BadIndex));
                    }
                    self.file
                        .seek(SeekFrom::Start(offset))
                        .map_err(|e| self.io(e))?;
                    buffer.resize(length, 0);
                    self.file.read_exact(&mut buffer).map_err(|e| self.io(e))?;
                    reader
                        .insert_chunk_record_data(offset, &buffer)
                        .map_err(|e| self.mcap(offset, e))?;
                }
                IndexedReadEvent::Message { header, data } => {
                    if !on_message(&header, data) {
                        return Ok(());
                    }
                }
            }
        }
        Ok(())
    }
}

fn scan_read(source: &mut impl Read, buf: &mut [u8]) -> Result<usize, std::io::Error> {
    loop {
        match source.read(buf) {
            Err(err) if err.kind() == std::io::ErrorKind::Interrupted => {}
            other => return other,
        }
    }
}

/// Every message of the file at `path` in file order, linked to its channel and schema, with chunk and data
/// section CRCs checked. Memory is bounded by the largest chunk. The iterator ends after the first error.
pub fn messages(
    path: &Path,
) -> Result<impl Iterator<Item = Result<mcap::Message<'static>, ReadError>>, ReadError> {
    let file = fs_err::File::open(path).map_err(|source| ReadError::Io {
        path: path.to_owned(),
        source,
    })?;
    let path = path.to_owned();
    let reader = mcap::io::MessageReader::new_with_options(
        BufReader::with_capacity(256 * 1024, file),
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_skip_end_magic(true),
    );
    Ok(reader.map(move |m| {
        m.map_err(|source| ReadError::Stream {
            path: path.clone(),
            source,
        })
    }))
}
