//! Dataset reader, shards: one memory-mapped data file (Parquet or Arrow IPC) → projected `RecordBatch`es of a
//! row range. Parquet row groups (one per episode) and IPC record batches are the units read; nothing else of
//! the file is decoded.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use arrow_ipc::reader::FileDecoder;
use arrow_schema::SchemaRef;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};

use super::error::{DatasetError, arrow_err, io_err, pq_err};

/// The file format of a data file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Parquet,
    ArrowIpc,
}

impl Format {
    /// The format of a file, by its extension (`.arrow` / `.ipc` → IPC, else Parquet).
    #[must_use]
    pub fn of(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some("arrow" | "ipc" | "feather") => Format::ArrowIpc,
            _ => Format::Parquet,
        }
    }
}

enum Body {
    Parquet {
        bytes: bytes::Bytes,
        meta: ArrowReaderMetadata,
    },
    Ipc {
        buffer: Buffer,
        version: arrow_ipc::MetadataVersion,
        dictionaries: Vec<arrow_ipc::Block>,
        blocks: Vec<arrow_ipc::Block>,
    },
}

/// One data file, memory-mapped, with the row count of each unit (row group or IPC record batch).
pub struct Shard {
    path: PathBuf,
    schema: SchemaRef,
    /// First row of each unit, plus the total at the end.
    unit_starts: Vec<u64>,
    body: Body,
}

impl std::fmt::Debug for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shard")
            .field("path", &self.path)
            .field("rows", &self.rows())
            .field("units", &self.units())
            .finish_non_exhaustive()
    }
}

/// Maps a whole file read-only.
#[expect(unsafe_code, reason = "memory-mapping a data file")]
fn map(path: &Path) -> Result<bytes::Bytes, DatasetError> {
    let file = fs_err::File::open(path).map_err(io_err(path))?;
    // SAFETY: dataset files are written once into a temporary directory that `convert` renames when complete,
    // and are never modified afterwards; a concurrent truncation by another process would be outside the
    // dataset contract (as for every mmap-based Arrow/Parquet reader).
    let mmap = unsafe { memmap2::Mmap::map(file.file()) }.map_err(io_err(path))?;
    Ok(bytes::Bytes::from_owner(mmap))
}

impl Shard {
    /// Opens a data file: maps it and reads its footer (Parquet metadata or the IPC footer).
    pub fn open(path: &Path) -> Result<Shard, DatasetError> {
        let bytes = map(path)?;
        let mut unit_starts = vec![0u64];
        let (schema, body) = match Format::of(path) {
            Format::Parquet => {
                let meta = ArrowReaderMetadata::load(&bytes, ArrowReaderOptions::new())
                    .map_err(pq_err(path, None))?;
                for rg in meta.metadata().row_groups() {
                    let last = *unit_starts.last().expect("invariant: starts with 0");
                    unit_starts.push(last + rg.num_rows() as u64);
                }
                (meta.schema().clone(), Body::Parquet { bytes, meta })
            }
            Format::ArrowIpc => {
                let buffer = Buffer::from(bytes);
                let (schema, version, dictionaries, blocks) = ipc_footer(path, &buffer)?;
                let mut shard = Shard {
                    path: path.to_owned(),
                    schema: schema.clone(),
                    unit_starts: Vec::new(),
                    body: Body::Ipc {
                        buffer,
                        version,
                        dictionaries,
                        blocks,
                    },
                };
                // The IPC footer has no row counts: decode each batch with its last column only (zero-copy).
                let n = shard.units();
                let last = schema.fields().last().map(|f| f.name().clone());
                let probe: Vec<&str> = last.iter().map(String::as_str).collect();
                let mut starts = vec![0u64];
                for unit in 0..n {
                    let rows = shard.read_unit(unit, &probe)?.num_rows() as u64;
                    starts.push(starts[unit] + rows);
                }
                shard.unit_starts = starts;
                return Ok(shard);
            }
        };
        Ok(Shard {
            path: path.to_owned(),
            schema,
            unit_starts,
            body,
        })
    }

    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's Arrow schema (all columns).
    #[must_use]
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    #[must_use]
    pub fn rows(&self) -> u64 {
        *self.unit_starts.last().unwrap_or(&0)
    }

    /// Row groups (Parquet) or record batches (IPC).
    #[must_use]
    pub fn units(&self) -> usize {
        match &self.body {
            Body::Parquet { meta, .. } => meta.metadata().num_row_groups(),
            Body::Ipc { blocks, .. } => blocks.len(),
        }
    }

    /// Indices of `columns` in the file's schema (all columns when empty), sorted, and the order that puts them
    /// back as requested.
    fn projection(&self, columns: &[&str]) -> Result<(Vec<usize>, Vec<usize>), DatasetError> {
        if columns.is_empty() {
            let all: Vec<usize> = (0..self.schema.fields().len()).collect();
            return Ok((all.clone(), all));
        }
        let mut idx = Vec::with_capacity(columns.len());
        for c in columns {
            idx.push(
                self.schema
                    .index_of(c)
                    .map_err(|_| DatasetError::MissingColumn {
                        path: self.path.clone(),
                        column: (*c).to_owned(),
                    })?,
            );
        }
        let mut sorted = idx.clone();
        sorted.sort_unstable();
        sorted.dedup();
        let order = idx
            .iter()
            .map(|i| sorted.binary_search(i).expect("invariant: from idx"))
            .collect();
        Ok((sorted, order))
    }

    /// All rows of one unit, with `columns` in the order given (every column when empty).
    pub fn read_unit(&self, unit: usize, columns: &[&str]) -> Result<RecordBatch, DatasetError> {
        let (sorted, order) = self.projection(columns)?;
        let path = &self.path;
        let batch = match &self.body {
            Body::Parquet { bytes, meta } => {
                let rows = meta.metadata().row_group(unit).num_rows() as usize;
                let mask = ProjectionMask::roots(meta.parquet_schema(), sorted.iter().copied());
                let reader =
                    ParquetRecordBatchReaderBuilder::new_with_metadata(bytes.clone(), meta.clone())
                        .with_projection(mask)
                        .with_row_groups(vec![unit])
                        .with_batch_size(rows.max(1))
                        .build()
                        .map_err(pq_err(path, Some(unit)))?;
                let batches = reader
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(arrow_err(path, Some(unit)))?;
                if batches.len() == 1 {
                    batches.into_iter().next().expect("invariant: one batch")
                } else {
                    let schema = Arc::new(
                        self.schema
                            .project(&sorted)
                            .map_err(arrow_err(path, Some(unit)))?,
                    );
                    arrow_select::concat::concat_batches(&schema, &batches)
                        .map_err(arrow_err(path, Some(unit)))?
                }
            }
            Body::Ipc {
                buffer,
                version,
                dictionaries,
                blocks,
            } => {
                let mut decoder =
                    FileDecoder::new(self.schema.clone(), *version).with_projection(sorted.clone());
                for block in dictionaries {
                    decoder
                        .read_dictionary(block, &block_data(buffer, block))
                        .map_err(arrow_err(path, Some(unit)))?;
                }
                let block = &blocks[unit];
                decoder
                    .read_record_batch(block, &block_data(buffer, block))
                    .map_err(arrow_err(path, Some(unit)))?
                    .ok_or_else(|| DatasetError::Arrow {
                        path: path.clone(),
                        batch: Some(unit),
                        source: arrow_schema::ArrowError::IpcError(
                            "empty record batch block".into(),
                        ),
                    })?
            }
        };
        if columns.is_empty() {
            return Ok(batch);
        }
        batch.project(&order).map_err(arrow_err(path, Some(unit)))
    }

    /// Rows `from..to` of the file cut where its units (row groups, IPC batches) start: the ranges that each
    /// read one unit at most, in order.
    #[must_use]
    pub fn unit_ranges(&self, from: u64, to: u64) -> Vec<(u64, u64)> {
        let mut out = Vec::new();
        let mut at = from;
        while at < to {
            let next = self.unit_starts.partition_point(|&s| s <= at);
            let end = self.unit_starts.get(next).map_or(to, |&s| s.min(to));
            out.push((at, end));
            at = end;
        }
        out
    }

    /// Rows `from..to` of the file (they may span units), with `columns` in the order given.
    pub fn read_rows(
        &self,
        from: u64,
        to: u64,
        columns: &[&str],
    ) -> Result<RecordBatch, DatasetError> {
        let first = self.unit_starts.partition_point(|&s| s <= from).max(1) - 1;
        let mut parts = Vec::new();
        let mut unit = first;
        while unit + 1 < self.unit_starts.len() && self.unit_starts[unit] < to {
            let (start, end) = (self.unit_starts[unit], self.unit_starts[unit + 1]);
            let b = self.read_unit(unit, columns)?;
            let lo = from.max(start) - start;
            let hi = to.min(end) - start;
            parts.push(if lo == 0 && hi == end - start {
                b
            } else {
                b.slice(lo as usize, (hi - lo) as usize)
            });
            unit += 1;
        }
        match parts.len() {
            0 => {
                let (sorted, order) = self.projection(columns)?;
                let schema = self
                    .schema
                    .project(&sorted)
                    .and_then(|s| s.project(&order))
                    .map_err(arrow_err(&self.path, None))?;
                Ok(RecordBatch::new_empty(Arc::new(schema)))
            }
            1 => Ok(parts.pop().expect("invariant: one part")),
            _ => arrow_select::concat::concat_batches(&parts[0].schema(), &parts)
                .map_err(arrow_err(&self.path, None)),
        }
    }
}

fn block_data(buffer: &Buffer, block: &arrow_ipc::Block) -> Buffer {
    let len = block.bodyLength() as usize + block.metaDataLength() as usize;
    buffer.slice_with_length(block.offset() as usize, len)
}

type Footer = (
    SchemaRef,
    arrow_ipc::MetadataVersion,
    Vec<arrow_ipc::Block>,
    Vec<arrow_ipc::Block>,
);

fn ipc_footer(path: &Path, buffer: &Buffer) -> Result<Footer, DatasetError> {
    let bad = |what: &str| DatasetError::Arrow {
        path: path.to_owned(),
        batch: None,
        source: arrow_schema::ArrowError::IpcError(what.to_owned()),
    };
    if buffer.len() < 10 {
        return Err(bad("file too short for an Arrow IPC footer"));
    }
    let trailer_start = buffer.len() - 10;
    let footer_len = arrow_ipc::reader::read_footer_length(
        buffer[trailer_start..]
            .try_into()
            .expect("invariant: 10 bytes"),
    )
    .map_err(arrow_err(path, None))?;
    if footer_len > trailer_start {
        return Err(bad("footer length past the start of the file"));
    }
    let footer = arrow_ipc::root_as_footer(&buffer[trailer_start - footer_len..trailer_start])
        .map_err(|e| bad(&format!("invalid footer: {e}")))?;
    let schema = arrow_ipc::convert::try_fb_to_schema(
        footer
            .schema()
            .ok_or_else(|| bad("footer without schema"))?,
    )
    .map_err(arrow_err(path, None))?;
    let dictionaries = footer
        .dictionaries()
        .map(|d| d.iter().copied().collect())
        .unwrap_or_default();
    let blocks: Vec<arrow_ipc::Block> = footer
        .recordBatches()
        .map(|d| d.iter().copied().collect())
        .unwrap_or_default();
    for b in blocks.iter().chain(&dictionaries) {
        let end = b.offset() as u64 + b.metaDataLength() as u64 + b.bodyLength() as u64;
        if b.offset() < 0 || end > buffer.len() as u64 {
            return Err(bad("record batch block past the end of the file"));
        }
    }
    Ok((Arc::new(schema), footer.version(), dictionaries, blocks))
}
