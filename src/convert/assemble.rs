//! Convert, stage 5: episodes (each one row group of a Parquet file: the converter's temporary files, or the
//! data files of datasets being merged) → the final split-aligned data files, in episode order, with
//! `episode_index` and `index` rewritten. Parquet column chunks other than those two are copied byte for byte
//! (no re-encoding); the `arrow` profile decodes each row group once and writes Arrow IPC.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Int64Array};
use arrow::datatypes::Schema;
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::column::writer::ColumnCloseResult;
use parquet::data_type::Int64Type;
use parquet::file::metadata::{ParquetMetaData, ParquetMetaDataReader};
use parquet::file::writer::SerializedFileWriter;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::Profile;
use super::error::{ConvertError, arrow_err, io_err, pq_err};
use super::split::Split;
use super::stats::FeatureStats;
use super::worker::{PageCodecs, writer_properties};
use crate::schema::dataset as cols;

/// An episode to place: where its rows are and what is known about it.
#[derive(Debug, Clone)]
pub struct EpisodeSource {
    pub uid: String,
    pub seed: Option<i64>,
    pub source: String,
    pub split: Split,
    pub rows: u64,
    pub file: PathBuf,
    pub row_group: usize,
    pub stats: FeatureStats,
    /// `file` is the converter's temporary: the row group's bytes are punched out of it once copied, so its
    /// pages are dropped instead of written back (a large conversion then has half as much data in flight).
    pub scratch: bool,
}

/// An episode as placed in the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlacedEpisode {
    pub episode_index: i64,
    pub uid: String,
    pub seed: Option<i64>,
    pub source: String,
    pub split: Split,
    pub length: i64,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
    pub chunk_index: i64,
    pub file_index: i64,
}

/// A data file as written.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataFile {
    /// Relative to the dataset root, with `/`.
    pub path: String,
    pub split: Split,
    pub rows: u64,
    pub episodes: u64,
    pub bytes: u64,
}

struct Opened {
    file: std::fs::File,
    meta: Arc<ParquetMetaData>,
}

/// Opens a source file (for writing too when its row groups may be punched out) and reads its footer.
fn open(path: &Path, writable: bool) -> Result<Opened, ConvertError> {
    let file = fs_err::OpenOptions::new()
        .read(true)
        .write(writable)
        .open(path)
        .map_err(io_err(path))?
        .into_parts()
        .0;
    let meta = ParquetMetaDataReader::new()
        .parse_and_finish(&file)
        .map_err(pq_err(path))?;
    Ok(Opened {
        file,
        meta: Arc::new(meta),
    })
}

/// Frames per split, episodes per split (keyed by split name) and total frames of placed episodes.
#[must_use]
pub fn split_totals(
    placed: &[PlacedEpisode],
) -> (
    std::collections::BTreeMap<String, u64>,
    std::collections::BTreeMap<String, u64>,
    u64,
) {
    let mut frames_per_split = std::collections::BTreeMap::new();
    let mut episodes_per_split = std::collections::BTreeMap::new();
    for e in placed {
        *frames_per_split
            .entry(e.split.as_str().to_owned())
            .or_insert(0) += e.length as u64;
        *episodes_per_split
            .entry(e.split.as_str().to_owned())
            .or_insert(0) += 1;
    }
    let frames = placed.iter().map(|e| e.length as u64).sum();
    (frames_per_split, episodes_per_split, frames)
}

/// The paths of the data files of one split.
#[must_use]
pub fn split_paths(root: &Path, files: &[DataFile], split: Split) -> Vec<PathBuf> {
    files
        .iter()
        .filter(|f| f.split == split)
        .map(|f| root.join(&f.path))
        .collect()
}

/// One data file to write: where, and its episodes as (index into the episodes, episode index, first row
/// index).
struct PlannedFile {
    rel: String,
    path: PathBuf,
    split: Split,
    rows: u64,
    placements: Vec<(usize, i64, i64)>,
}

/// Writes `episodes` (already in dataset order: train first) under `root/data/`, the files in parallel on
/// the current rayon pool.
pub fn write_data(
    root: &Path,
    profile: Profile,
    episodes: &[EpisodeSource],
    max_file_bytes: u64,
    codecs: PageCodecs,
    config_json: &str,
    schema: &Arc<Schema>,
) -> Result<(Vec<PlacedEpisode>, Vec<DataFile>), ConvertError> {
    // Every source file opened and its footer read, on the pool.
    let mut sources: Vec<(&Path, bool)> = episodes
        .iter()
        .map(|e| (e.file.as_path(), e.scratch))
        .collect();
    sources.sort_unstable();
    sources.dedup();
    let cache: HashMap<PathBuf, Opened> = sources
        .into_par_iter()
        .map(|(path, writable)| Ok((path.to_owned(), open(path, writable)?)))
        .collect::<Result<_, ConvertError>>()?;
    // Plan: files are split-aligned and closed before they pass the cap.
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut size = 0u64;
    for (i, ep) in episodes.iter().enumerate() {
        let bytes = cache[&ep.file]
            .meta
            .row_group(ep.row_group)
            .compressed_size() as u64;
        let new_file = match groups.last() {
            None => true,
            Some(g) => episodes[g[0]].split != ep.split || size + bytes > max_file_bytes,
        };
        if new_file {
            groups.push(Vec::new());
            size = 0;
        }
        size += bytes;
        groups.last_mut().expect("invariant: pushed above").push(i);
    }
    let per_split = |s: Split| groups.iter().filter(|g| episodes[g[0]].split == s).count();
    // Placement is a serial pass (indices run on from file to file); the files are then independent and are
    // written on the pool, each reading its episodes' row groups by offset from the shared open files.
    let mut placed = Vec::with_capacity(episodes.len());
    let mut planned: Vec<PlannedFile> = Vec::with_capacity(groups.len());
    let mut index = 0i64;
    let mut split_file_no: HashMap<Split, usize> = HashMap::new();
    for (file_no, group) in groups.iter().enumerate() {
        let split = episodes[group[0]].split;
        let no = split_file_no.entry(split).or_insert(0);
        let rel = match profile {
            Profile::Hf => format!(
                "data/{}-{:05}-of-{:05}.parquet",
                split.as_str(),
                *no,
                per_split(split)
            ),
            Profile::Lerobot => format!(
                "data/chunk-{:03}/file-{:03}.parquet",
                file_no / cols::CHUNKS_SIZE,
                file_no % cols::CHUNKS_SIZE
            ),
            Profile::Arrow => format!(
                "data/chunk-{:03}/file-{:03}.arrow",
                file_no / cols::CHUNKS_SIZE,
                file_no % cols::CHUNKS_SIZE
            ),
        };
        *no += 1;
        let path = root.join(&rel);
        fs_err::create_dir_all(path.parent().expect("invariant: data files are in data/"))
            .map_err(io_err(&path))?;
        let mut rows = 0u64;
        let mut placements = Vec::new();
        for &i in group {
            let ep = &episodes[i];
            let episode_index = i as i64;
            placements.push((i, episode_index, index));
            placed.push(PlacedEpisode {
                episode_index,
                uid: ep.uid.clone(),
                seed: ep.seed,
                source: ep.source.clone(),
                split,
                length: ep.rows as i64,
                dataset_from_index: index,
                dataset_to_index: index + ep.rows as i64,
                chunk_index: (file_no / cols::CHUNKS_SIZE) as i64,
                file_index: (file_no % cols::CHUNKS_SIZE) as i64,
            });
            index += ep.rows as i64;
            rows += ep.rows;
        }
        planned.push(PlannedFile {
            rel,
            path,
            split,
            rows,
            placements,
        });
    }
    let cache = &cache;
    let files = planned
        .into_par_iter()
        .map(|f| {
            match profile {
                Profile::Arrow => write_ipc(&f.path, episodes, &f.placements, cache, schema)?,
                Profile::Lerobot | Profile::Hf => write_parquet(
                    &f.path,
                    episodes,
                    &f.placements,
                    cache,
                    codecs,
                    config_json,
                    schema,
                )?,
            }
            let bytes = fs_err::metadata(&f.path).map_err(io_err(&f.path))?.len();
            Ok(DataFile {
                path: f.rel,
                split: f.split,
                rows: f.rows,
                episodes: f.placements.len() as u64,
                bytes,
            })
        })
        .collect::<Result<Vec<_>, ConvertError>>()?;
    Ok((placed, files))
}

fn write_parquet(
    path: &Path,
    episodes: &[EpisodeSource],
    placements: &[(usize, i64, i64)],
    cache: &HashMap<PathBuf, Opened>,
    codecs: PageCodecs,
    config_json: &str,
    schema: &Arc<Schema>,
) -> Result<(), ConvertError> {
    let first = &cache[&episodes[placements[0].0].file];
    let descr = first.meta.file_metadata().schema_descr_ptr();
    let arrow_schema_kv = first
        .meta
        .file_metadata()
        .key_value_metadata()
        .and_then(|kv| {
            kv.iter()
                .find(|k| k.key == parquet::arrow::ARROW_SCHEMA_META_KEY)
                .cloned()
        });
    let mut extra = vec![(cols::CONFIG_METADATA_KEY.to_owned(), config_json.to_owned())];
    if let Some(kv) = arrow_schema_kv.and_then(|k| k.value.map(|v| (k.key, v))) {
        extra.push(kv);
    }
    let props = Arc::new(writer_properties(codecs, schema, extra));
    let out = std::io::BufWriter::with_capacity(
        1 << 20,
        fs_err::File::create(path).map_err(io_err(path))?,
    );
    let mut writer =
        SerializedFileWriter::new(out, descr.root_schema_ptr(), props).map_err(pq_err(path))?;
    // Each row group's bytes are read at once (the column chunks are copied from memory, not 8 KiB at a time),
    // into one buffer reused from row group to row group. (Reading the next row group and punching the last
    // one out on another thread while one is copied was measured slower: 21 vs 15 ms with `--jobs 1` and no
    // faster with `--jobs 2` on the 17 MB train file of 20 of our PNG episodes.)
    let mut buf = Vec::new();
    for &(i, episode_index, from) in placements {
        let ep = &episodes[i];
        let src = &cache[&ep.file];
        let rg_meta = src.meta.row_group(ep.row_group);
        if rg_meta.num_rows() as u64 != ep.rows {
            return Err(ConvertError::BadDataset {
                path: ep.file.clone(),
                detail: super::error::DatasetProblem(format!(
                    "row group {} has {} rows, the episode {} has {}",
                    ep.row_group,
                    rg_meta.num_rows(),
                    ep.uid,
                    ep.rows
                )),
            });
        }
        let window = Window::read(&src.file, &ep.file, rg_meta, &mut buf)?;
        copy_row_group(&mut writer, path, &window, ep, rg_meta, episode_index, from)?;
        punch_out_copied(ep, src);
    }
    writer.close().map_err(pq_err(path))?;
    Ok(())
}

/// [`punch_out`] of an episode's row group once it is copied, when its file is the converter's scratch.
fn punch_out_copied(ep: &EpisodeSource, src: &Opened) {
    if ep.scratch {
        punch_out(&src.file, &ep.file, src.meta.row_group(ep.row_group));
    }
}

/// Appends one episode's row group to `writer`: its column chunks copied from `window` as they are, but
/// `episode_index` and `index`, which are encoded afresh.
fn copy_row_group(
    writer: &mut SerializedFileWriter<std::io::BufWriter<fs_err::File>>,
    path: &Path,
    window: &Window<'_>,
    ep: &EpisodeSource,
    rg_meta: &parquet::file::metadata::RowGroupMetaData,
    episode_index: i64,
    from: i64,
) -> Result<(), ConvertError> {
    let mut rg = writer.next_row_group().map_err(pq_err(path))?;
    for column in rg_meta.columns() {
        let name = column.column_path().string();
        let fresh: Option<Vec<i64>> = if name == cols::EPISODE_INDEX {
            Some(vec![episode_index; ep.rows as usize])
        } else if name == cols::INDEX {
            Some((from..from + ep.rows as i64).collect())
        } else {
            None
        };
        if let Some(values) = fresh {
            let mut col = rg
                .next_column()
                .map_err(pq_err(path))?
                .expect("invariant: the schemas have the same columns");
            col.typed::<Int64Type>()
                .write_batch(&values, None, None)
                .map_err(pq_err(path))?;
            col.close().map_err(pq_err(path))?;
        } else {
            let close = ColumnCloseResult {
                bytes_written: column.compressed_size() as u64,
                rows_written: rg_meta.num_rows() as u64,
                metadata: column.clone(),
                bloom_filter: None,
                column_index: None,
                offset_index: None,
            };
            rg.append_column(window, close).map_err(pq_err(path))?;
        }
    }
    rg.close().map_err(pq_err(path))?;
    Ok(())
}

/// The byte range of a row group's column chunks: (start, length).
fn row_group_bytes(rg: &parquet::file::metadata::RowGroupMetaData) -> (u64, u64) {
    let ranges = rg
        .columns()
        .iter()
        .map(parquet::file::metadata::ColumnChunkMetaData::byte_range);
    let start = ranges.clone().map(|(s, _)| s).min().unwrap_or(0);
    let end = ranges.map(|(s, l)| s + l).max().unwrap_or(0);
    (start, end - start)
}

/// Frees a copied row group's bytes in a temporary file (a hole: the pages are dropped, dirty or not, and
/// nothing is written back). Best effort: where the file system cannot punch holes the bytes stay until the
/// temporary directory is removed.
fn punch_out(file: &std::fs::File, path: &Path, rg: &parquet::file::metadata::RowGroupMetaData) {
    use rustix::fs::FallocateFlags;
    let (start, len) = row_group_bytes(rg);
    if let Err(error) = rustix::fs::fallocate(
        file,
        FallocateFlags::PUNCH_HOLE | FallocateFlags::KEEP_SIZE,
        start,
        len,
    ) {
        tracing::debug!(path = %path.display(), %error, "cannot punch a hole: the temporary file stays whole");
    }
}

/// The bytes of one row group's column chunks, read at once into a buffer reused from row group to row
/// group, addressed by file offset.
struct Window<'a> {
    start: u64,
    bytes: &'a [u8],
}

impl<'a> Window<'a> {
    fn read(
        file: &std::fs::File,
        path: &Path,
        rg: &parquet::file::metadata::RowGroupMetaData,
        buf: &'a mut Vec<u8>,
    ) -> Result<Window<'a>, ConvertError> {
        use std::os::unix::fs::FileExt as _;
        let (start, len) = row_group_bytes(rg);
        let len = usize::try_from(len).map_err(|_| ConvertError::BadDataset {
            path: path.to_owned(),
            detail: super::error::DatasetProblem("a row group larger than memory".into()),
        })?;
        buf.resize(len, 0);
        file.read_exact_at(buf, start).map_err(io_err(path))?;
        Ok(Window { start, bytes: buf })
    }

    fn slice(&self, start: u64, len: usize) -> parquet::errors::Result<&'a [u8]> {
        start
            .checked_sub(self.start)
            .and_then(|o| usize::try_from(o).ok())
            .and_then(|o| self.bytes.get(o..o.checked_add(len)?))
            .ok_or_else(|| {
                parquet::errors::ParquetError::General(format!(
                    "bytes {start}+{len} outside the row group read"
                ))
            })
    }
}

impl parquet::file::reader::Length for Window<'_> {
    fn len(&self) -> u64 {
        self.start + self.bytes.len() as u64
    }
}

impl<'a> parquet::file::reader::ChunkReader for Window<'a> {
    type T = &'a [u8];

    fn get_read(&self, start: u64) -> parquet::errors::Result<&'a [u8]> {
        let end = self.start + self.bytes.len() as u64;
        let len = usize::try_from(end.saturating_sub(start)).unwrap_or(0);
        self.slice(start, len)
    }

    fn get_bytes(&self, start: u64, length: usize) -> parquet::errors::Result<bytes::Bytes> {
        self.slice(start, length).map(bytes::Bytes::copy_from_slice)
    }
}

/// Reads one episode's row group as record batches.
pub fn read_row_group(
    path: &Path,
    file: &std::fs::File,
    row_group: usize,
) -> Result<Vec<RecordBatch>, ConvertError> {
    let reader = ParquetRecordBatchReaderBuilder::try_new(file.try_clone().map_err(io_err(path))?)
        .map_err(pq_err(path))?
        .with_row_groups(vec![row_group])
        .with_batch_size(4096)
        .build()
        .map_err(pq_err(path))?;
    reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(arrow_err(path))
}

/// Replaces `episode_index` and `index` in a batch.
pub fn renumber(
    path: &Path,
    batch: &RecordBatch,
    episode_index: i64,
    from: i64,
) -> Result<RecordBatch, ConvertError> {
    let n = batch.num_rows();
    let schema = batch.schema();
    let columns: Vec<ArrayRef> = schema
        .fields()
        .iter()
        .zip(batch.columns())
        .map(|(f, c)| -> ArrayRef {
            if f.name() == cols::EPISODE_INDEX {
                Arc::new(Int64Array::from(vec![episode_index; n]))
            } else if f.name() == cols::INDEX {
                Arc::new(Int64Array::from_iter_values(from..from + n as i64))
            } else {
                c.clone()
            }
        })
        .collect();
    RecordBatch::try_new(schema, columns).map_err(arrow_err(path))
}

fn write_ipc(
    path: &Path,
    episodes: &[EpisodeSource],
    placements: &[(usize, i64, i64)],
    cache: &HashMap<PathBuf, Opened>,
    schema: &Arc<Schema>,
) -> Result<(), ConvertError> {
    let out = std::io::BufWriter::with_capacity(
        1 << 20,
        fs_err::File::create(path).map_err(io_err(path))?,
    );
    let mut w = arrow::ipc::writer::FileWriter::try_new(out, schema).map_err(arrow_err(path))?;
    for &(i, episode_index, from) in placements {
        let ep = &episodes[i];
        let mut at = from;
        let src = &cache[&ep.file];
        for batch in read_row_group(&ep.file, &src.file, ep.row_group)? {
            let b = renumber(path, &batch, episode_index, at)?;
            at += b.num_rows() as i64;
            let b = RecordBatch::try_new(schema.clone(), b.columns().to_vec())
                .map_err(arrow_err(path))?;
            w.write(&b).map_err(arrow_err(path))?;
        }
        punch_out_copied(ep, src);
    }
    w.finish().map_err(arrow_err(path))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::MetadataExt as _;

    use arrow::array::BinaryArray;
    use parquet::arrow::ArrowWriter;
    use parquet::file::properties::WriterProperties;

    use super::*;

    #[test]
    fn punching_a_row_group_out_frees_its_bytes_and_keeps_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("temp.parquet");
        let schema = Arc::new(Schema::new(vec![arrow::datatypes::Field::new(
            "b",
            arrow::datatypes::DataType::Binary,
            false,
        )]));
        // Two row groups of 1 MiB of bytes that do not compress.
        let group = |seed: u64| -> RecordBatch {
            let mut x = seed;
            let values: Vec<Vec<u8>> = (0..16)
                .map(|_| {
                    (0..65_536)
                        .map(|_| {
                            x = x
                                .wrapping_mul(6_364_136_223_846_793_005)
                                .wrapping_add(1_442_695_040_888_963_407);
                            (x >> 56) as u8
                        })
                        .collect()
                })
                .collect();
            let array = BinaryArray::from_iter_values(values.iter());
            RecordBatch::try_new(schema.clone(), vec![Arc::new(array)]).unwrap()
        };
        let props = WriterProperties::builder()
            .set_compression(parquet::basic::Compression::UNCOMPRESSED)
            .build();
        let mut w = ArrowWriter::try_new(
            std::fs::File::create(&path).unwrap(),
            schema.clone(),
            Some(props),
        )
        .unwrap();
        let (first, second) = (group(1), group(2));
        w.write(&first).unwrap();
        w.flush().unwrap();
        w.write(&second).unwrap();
        w.close().unwrap();
        std::fs::File::open(&path).unwrap().sync_all().unwrap();

        let opened = &open(&path, true).unwrap();
        let (size, blocks) = {
            let m = std::fs::metadata(&path).unwrap();
            (m.len(), m.blocks())
        };
        punch_out(&opened.file, &path, opened.meta.row_group(0));
        let m = std::fs::metadata(&path).unwrap();
        assert_eq!(m.len(), size, "the file keeps its size (and its footer)");
        // 512-byte blocks: at least 0.9 MiB of the first row group's 1 MiB is freed.
        assert!(
            (blocks - m.blocks()) * 512 > 900 * 1024,
            "{blocks} -> {} blocks",
            m.blocks()
        );
        let rest = read_row_group(&path, &opened.file, 1).unwrap();
        assert_eq!(rest, vec![second]);
    }
}
