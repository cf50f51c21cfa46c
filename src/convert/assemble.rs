//! Convert, stage 5: episodes (each one row group of a Parquet file, or several consecutive ones for an episode
//! above the row group bytes: the converter's temporary files, or the data files of datasets being merged) →
//! the final split-aligned data files, in episode order, with `episode_index` and `index` rewritten. Each
//! source row group becomes one row group of the data file holding its episode (an episode never spans two
//! data files). Parquet column chunks other than those two are copied byte for byte (no re-encoding), or, when
//! one temporary file alone becomes one data file, left where they are ([`in_place`]: the same bytes); the
//! `arrow` profile decodes each row group once and writes Arrow IPC.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, Int64Array, RecordBatch};
use arrow_schema::Schema;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::column::writer::ColumnCloseResult;
use parquet::data_type::Int64Type;
use parquet::file::metadata::{ParquetMetaData, ParquetMetaDataReader};
use parquet::file::writer::SerializedFileWriter;
use rayon::prelude::*;

use super::error::{ConvertError, FileOp, arrow_err, file_err, io_err, pq_err};
use super::stats::Moments;
use crate::layout::columns as cols;
use crate::layout::episodes::DrawnValue;
use crate::layout::episodes::task_table;
use crate::layout::parquet::{PageCodecs, writer_properties};
use crate::layout::profile::chunk_and_file;
use crate::layout::{DataFile, EpisodeRow, Profile, Split};

mod in_place;

/// An episode to place: where its rows are and what is known about it.
#[derive(Debug, Clone)]
pub(crate) struct EpisodeSource {
    pub uid: String,
    pub seed: Option<u64>,
    pub source: String,
    pub split: Split,
    /// The values `generate` drew for it (`meta/episodes` `rand.*` columns).
    pub drawn: std::collections::BTreeMap<String, DrawnValue>,
    pub rows: u64,
    pub file: PathBuf,
    /// Its row groups in `file`, consecutive; together they hold `rows` rows.
    pub row_groups: std::ops::Range<usize>,
    pub stats: Moments,
    /// The quantiles of its float columns, as the worker that wrote it (or the merge that read it) took them;
    /// `None`: read back from the data files in the meta phase.
    pub quantiles: Option<super::quantile::EpisodeQuantiles>,
    /// `file` is the converter's temporary: the row group's bytes are punched out of it once copied, so its
    /// pages are dropped instead of written back (a large conversion then has half as much data in flight).
    pub scratch: bool,
    /// Its task (a row of `meta/tasks`) and that row's index in the dataset being written.
    pub task: String,
    pub task_index: i64,
    /// The `task_index` its rows hold in `file` (0 as the converter writes them; the source dataset's in a
    /// merge): the column is encoded afresh where it differs from `task_index`.
    pub file_task_index: i64,
}

struct Opened {
    file: std::fs::File,
    meta: Arc<ParquetMetaData>,
}

/// Sets each episode's `task_index` from its task, in dataset order ([`task_table`]); returns the dataset's
/// tasks (`meta/tasks`, by `task_index`).
pub(crate) fn number_tasks(episodes: &mut [EpisodeSource]) -> Vec<String> {
    let (tasks, indexes) = task_table(episodes.iter().map(|e| e.task.as_str()));
    for (e, t) in episodes.iter_mut().zip(indexes) {
        e.task_index = t;
    }
    tasks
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
pub(crate) fn write_data(
    root: &Path,
    profile: Profile,
    episodes: &[EpisodeSource],
    max_file_bytes: u64,
    codecs: PageCodecs,
    config_json: &str,
    schema: &Arc<Schema>,
) -> Result<(Vec<EpisodeRow>, Vec<DataFile>), ConvertError> {
    // Every source file opened and its footer read, on the pool.
    let opening = super::timing::phase("open sources");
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
    drop(opening);
    // Plan: files are split-aligned and closed before they pass the cap.
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut size = 0u64;
    for (i, ep) in episodes.iter().enumerate() {
        let meta = &cache[&ep.file].meta;
        let bytes: u64 = ep
            .row_groups
            .clone()
            .map(|g| meta.row_group(g).compressed_size() as u64)
            .sum();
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
        let rel = profile.data_file(file_no, split, *no, per_split(split));
        *no += 1;
        let path = root.join(&rel);
        fs_err::create_dir_all(path.parent().expect("invariant: data files are in data/"))
            .map_err(file_err(FileOp::Create, &path))?;
        let (chunk, file) = chunk_and_file(file_no);
        let mut rows = 0u64;
        let mut placements = Vec::new();
        for &i in group {
            let ep = &episodes[i];
            let episode_index = i as i64;
            placements.push((i, episode_index, index));
            placed.push(EpisodeRow {
                episode_index,
                uid: ep.uid.clone(),
                seed: ep.seed,
                source: ep.source.clone(),
                split,
                length: ep.rows as i64,
                dataset_from_index: index,
                dataset_to_index: index + ep.rows as i64,
                chunk_index: chunk as i64,
                file_index: file as i64,
                task: ep.task.clone(),
                drawn: ep.drawn.clone(),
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
    let _writing = super::timing::phase("write files");
    let files = planned
        .into_par_iter()
        .with_max_len(1)
        .map(|f| {
            match profile {
                Profile::Arrow => write_ipc(&f.path, episodes, &f.placements, &cache, schema)?,
                Profile::Lerobot | Profile::Hf => write_parquet(
                    &f.path,
                    episodes,
                    &f.placements,
                    &cache,
                    codecs,
                    config_json,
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

/// [`punch_out`] of an episode's row group `group`, when its file is the converter's scratch.
fn punch_out_scratch((ep, group): (&EpisodeSource, usize), src: &Opened) {
    if ep.scratch {
        punch_out(&src.file, &ep.file, src.meta.row_group(group));
    }
}

fn write_parquet(
    path: &Path,
    episodes: &[EpisodeSource],
    placements: &[(usize, i64, i64)],
    cache: &HashMap<PathBuf, Opened>,
    codecs: PageCodecs,
    config_json: &str,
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
    // The sources' `huggingface` key names their image columns (a mapped dataset has several).
    if let Some(hf) = first
        .meta
        .file_metadata()
        .key_value_metadata()
        .and_then(|kv| kv.iter().find(|k| k.key == cols::HUGGINGFACE_METADATA_KEY))
        .and_then(|k| k.value.clone())
    {
        extra.push((cols::HUGGINGFACE_METADATA_KEY.to_owned(), hf));
    }
    let props = Arc::new(writer_properties(codecs, extra));
    // A temporary file that alone becomes this data file is rewritten where it lies, not copied.
    if let Some(plan) = in_place::plan(path, episodes, placements, cache, &props)? {
        return in_place::write(path, episodes, &descr, props, plan);
    }
    let out = std::io::BufWriter::with_capacity(
        1 << 20,
        fs_err::File::create(path).map_err(file_err(FileOp::Create, path))?,
    );
    let mut writer =
        SerializedFileWriter::new(out, descr.root_schema_ptr(), props).map_err(pq_err(path))?;
    for &(i, episode_index, from) in placements {
        let ep = &episodes[i];
        let src = &cache[&ep.file];
        check_rows(ep, &src.meta)?;
        let mut at = from;
        for group in ep.row_groups.clone() {
            let rg_meta = src.meta.row_group(group);
            let fresh = fresh_chunks(path, ep, rg_meta, writer.properties(), episode_index, at)?;
            copy_row_group(&mut writer, path, (ep, &At(&src.file)), rg_meta, fresh)?;
            at += rg_meta.num_rows();
            punch_out_scratch((ep, group), src);
        }
    }
    writer
        .into_inner()
        .and_then(|out| out.into_inner().map_err(|e| e.into_error().into()))
        .map_err(pq_err(path))?;
    Ok(())
}

/// Refuses an episode whose row groups (none, past the end of its file, or rows other than its own) do not
/// hold its rows.
fn check_rows(ep: &EpisodeSource, meta: &ParquetMetaData) -> Result<(), ConvertError> {
    let groups = meta.num_row_groups();
    let rows: Option<i64> = (!ep.row_groups.is_empty() && ep.row_groups.end <= groups).then(|| {
        ep.row_groups
            .clone()
            .map(|g| meta.row_group(g).num_rows())
            .sum()
    });
    if rows == Some(ep.rows as i64) {
        return Ok(());
    }
    Err(ConvertError::BadDataset {
        path: ep.file.clone(),
        detail: super::error::DatasetProblem(match rows {
            Some(rows) => format!(
                "row groups {:?} have {rows} rows, the episode {} has {}",
                ep.row_groups, ep.uid, ep.rows
            ),
            None => format!(
                "row groups {:?} of the episode {}: the file has {groups}",
                ep.row_groups, ep.uid
            ),
        }),
    })
}

/// The column chunks of one row group of an episode that are encoded afresh rather than copied, one entry per
/// column (`None`: copied): `episode_index` and `index` (`from`: the `index` of its first row), and
/// `task_index` where the episode's changed.
fn fresh_chunks(
    path: &Path,
    ep: &EpisodeSource,
    rg_meta: &parquet::file::metadata::RowGroupMetaData,
    props: &parquet::file::properties::WriterPropertiesPtr,
    episode_index: i64,
    from: i64,
) -> Result<Vec<Option<(bytes::Bytes, ColumnCloseResult)>>, ConvertError> {
    let rows = usize::try_from(rg_meta.num_rows()).unwrap_or(0);
    rg_meta
        .columns()
        .iter()
        .map(|column| {
            let name = column.column_path().string();
            let values: Option<Vec<i64>> = if name == cols::EPISODE_INDEX {
                Some(vec![episode_index; rows])
            } else if name == cols::INDEX {
                Some((from..from + rows as i64).collect())
            } else if name == cols::TASK_INDEX && ep.task_index != ep.file_task_index {
                Some(vec![ep.task_index; rows])
            } else {
                None
            };
            values
                .map(|v| encode_int64(column.column_descr_ptr(), props, &v).map_err(pq_err(path)))
                .transpose()
        })
        .collect()
}

/// Appends one row group of an episode to `writer`: the column chunks of `fresh` (see [`fresh_chunks`]) as
/// encoded there, the others copied as they are in the source file, read from `reader`
/// ([`parquet::file::writer::SerializedRowGroupWriter::append_column`]).
fn copy_row_group<W: std::io::Write + Send, R: parquet::file::reader::ChunkReader>(
    writer: &mut SerializedFileWriter<W>,
    path: &Path,
    (ep, reader): (&EpisodeSource, &R),
    rg_meta: &parquet::file::metadata::RowGroupMetaData,
    fresh: Vec<Option<(bytes::Bytes, ColumnCloseResult)>>,
) -> Result<parquet::file::metadata::RowGroupMetaDataPtr, ConvertError> {
    let mut rg = writer.next_row_group().map_err(pq_err(path))?;
    for (column, fresh) in rg_meta.columns().iter().zip(fresh) {
        if let Some((bytes, close)) = fresh {
            rg.append_column(&bytes, close).map_err(pq_err(path))?;
        } else {
            let (_, len) = chunk_range(column, &ep.file)?;
            let close = ColumnCloseResult {
                bytes_written: len,
                rows_written: rg_meta.num_rows() as u64,
                metadata: column.clone(),
                bloom_filter: None,
                column_index: None,
                offset_index: None,
            };
            rg.append_column(reader, close).map_err(pq_err(&ep.file))?;
        }
    }
    rg.close().map_err(pq_err(path))
}

/// Encodes one INT64 column chunk in memory, as the file's own writer would: its bytes (offsets from 0) and
/// what [`parquet::file::writer::SerializedRowGroupWriter::append_column`] needs to place them.
fn encode_int64(
    descr: parquet::schema::types::ColumnDescPtr,
    props: &parquet::file::properties::WriterPropertiesPtr,
    values: &[i64],
) -> parquet::errors::Result<(bytes::Bytes, ColumnCloseResult)> {
    let mut buf = parquet::file::writer::TrackedWrite::new(Vec::new());
    let close = {
        let pages = Box::new(parquet::file::writer::SerializedPageWriter::new(&mut buf));
        let mut column = parquet::column::writer::get_column_writer(descr, props.clone(), pages);
        parquet::column::writer::get_typed_column_writer_mut::<Int64Type>(&mut column)
            .write_batch(values, None, None)?;
        column.close()?
    };
    Ok((bytes::Bytes::from(buf.into_inner()?), close))
}

/// A column chunk's byte range in its file: (start, length), refused if the footer says something impossible.
fn chunk_range(
    column: &parquet::file::metadata::ColumnChunkMetaData,
    path: &Path,
) -> Result<(u64, u64), ConvertError> {
    let start = column
        .dictionary_page_offset()
        .unwrap_or_else(|| column.data_page_offset());
    match (
        u64::try_from(start),
        u64::try_from(column.compressed_size()),
    ) {
        (Ok(start), Ok(len)) => Ok((start, len)),
        _ => Err(ConvertError::BadDataset {
            path: path.to_owned(),
            detail: super::error::DatasetProblem(format!(
                "column {} has a negative offset ({start}) or size ({})",
                column.column_path(),
                column.compressed_size()
            )),
        }),
    }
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

/// A source file as a [`parquet::file::reader::ChunkReader`] that reads at an offset (`pread`), so that
/// the writers of several data files copy from one open file at once (the `File` impl seeks a shared
/// descriptor).
struct At<'a>(&'a std::fs::File);

impl parquet::file::reader::Length for At<'_> {
    fn len(&self) -> u64 {
        self.0.metadata().map_or(0, |m| m.len())
    }
}

impl parquet::file::reader::ChunkReader for At<'_> {
    type T = AtReader;

    fn get_read(&self, start: u64) -> parquet::errors::Result<AtReader> {
        Ok(AtReader {
            file: self.0.try_clone()?,
            at: start,
        })
    }

    fn get_bytes(&self, start: u64, length: usize) -> parquet::errors::Result<bytes::Bytes> {
        use std::os::unix::fs::FileExt as _;
        let mut buf = vec![0; length];
        self.0.read_exact_at(&mut buf, start)?;
        Ok(buf.into())
    }
}

/// Reads a file from an offset of its own.
struct AtReader {
    file: std::fs::File,
    at: u64,
}

impl std::io::Read for AtReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        use std::os::unix::fs::FileExt as _;
        let n = self.file.read_at(buf, self.at)?;
        self.at += n as u64;
        Ok(n)
    }
}

/// Reads one episode's row group as record batches.
pub(crate) fn read_row_group(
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

/// Replaces `episode_index` and `index` in a batch, and `task_index` when `task_index` is given.
pub(crate) fn renumber(
    path: &Path,
    batch: &RecordBatch,
    episode_index: i64,
    from: i64,
    task_index: Option<i64>,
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
            } else if let Some(t) = task_index.filter(|_| f.name() == cols::TASK_INDEX) {
                Arc::new(Int64Array::from(vec![t; n]))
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
        fs_err::File::create(path).map_err(file_err(FileOp::Create, path))?,
    );
    let mut w = arrow_ipc::writer::FileWriter::try_new(out, schema).map_err(arrow_err(path))?;
    for &(i, episode_index, from) in placements {
        let ep = &episodes[i];
        let mut at = from;
        let src = &cache[&ep.file];
        check_rows(ep, &src.meta)?;
        for group in ep.row_groups.clone() {
            for batch in read_row_group(&ep.file, &src.file, group)? {
                let task = (ep.task_index != ep.file_task_index).then_some(ep.task_index);
                let b = renumber(path, &batch, episode_index, at, task)?;
                at += b.num_rows() as i64;
                let b = RecordBatch::try_new(schema.clone(), b.columns().to_vec())
                    .map_err(arrow_err(path))?;
                w.write(&b).map_err(arrow_err(path))?;
            }
            punch_out_scratch((ep, group), src);
        }
    }
    w.finish().map_err(arrow_err(path))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::MetadataExt as _;

    use arrow_array::BinaryArray;
    use parquet::arrow::ArrowWriter;
    use parquet::file::properties::WriterProperties;

    use super::*;

    #[test]
    fn punching_a_row_group_out_frees_its_bytes_and_keeps_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("temp.parquet");
        let schema = Arc::new(Schema::new(vec![arrow_schema::Field::new(
            "b",
            arrow_schema::DataType::Binary,
            false,
        )]));
        // Two row groups of 1 MiB of bytes that do not compress.
        let group = |seed: u64| -> RecordBatch {
            let mut x = seed;
            let values: Vec<Vec<u8>> = (0..16)
                .map(|_| crate::testing::noise_bytes(&mut x, 65_536))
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
