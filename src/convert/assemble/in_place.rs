//! Convert, stage 5, a data file written where its temporary file lies: when one of the converter's
//! temporary files alone becomes one data file, its row groups all and in order (the common case of one
//! recording), the data file's column chunks are at the same offsets as the temporary file's, so they are
//! left where they are instead of copied (1 GB of a one-episode recording read and written again). The
//! writer of [`super::write_parquet`] runs as for a copy, but the bytes of the copied chunks are neither read
//! nor written ([`Unread`], [`InPlace`]); what it writes besides (the chunks encoded afresh, of the same
//! length as those they replace, and the footer) is written into the temporary file at its offset, which is
//! then cut to its length and renamed to the data file. The bytes are those of the copy.

use std::io::Write;
use std::os::unix::fs::FileExt as _;
use std::path::{Path, PathBuf};

use bytes::Bytes;
use parquet::column::writer::ColumnCloseResult;
use parquet::file::properties::WriterPropertiesPtr;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::SchemaDescPtr;

use super::{EpisodeSource, Opened, chunk_range, copy_row_group, fresh_chunks};
use crate::convert::error::{ConvertError, FileOp, file_err, io_err, pq_err};

/// The length of Parquet's leading magic (`PAR1`): where the first column chunk of a file starts.
const MAGIC_LEN: u64 = 4;

/// What [`write`] needs of a temporary file that becomes a data file in place.
pub(super) struct Plan<'a> {
    src: &'a Opened,
    file: PathBuf,
    /// Per placed row group: the episode, the row group in the file, and its chunks encoded afresh.
    groups: Vec<(usize, usize, Fresh)>,
    /// The byte ranges of the copied chunks, in file order: start, end.
    kept: Vec<(u64, u64)>,
}

type Fresh = Vec<Option<(Bytes, ColumnCloseResult)>>;

/// The in-place plan of the data file `path` of `placements` (episode, episode index, first row index), or
/// `None` when it is not one temporary file's row groups, all and in order, each chunk where the copy would
/// put it (the chunks encoded afresh of the same lengths as those they replace).
pub(super) fn plan<'a>(
    path: &Path,
    episodes: &[EpisodeSource],
    placements: &[(usize, i64, i64)],
    cache: &'a std::collections::HashMap<PathBuf, Opened>,
    props: &WriterPropertiesPtr,
) -> Result<Option<Plan<'a>>, ConvertError> {
    let first = &episodes[placements[0].0];
    if !placements
        .iter()
        .all(|&(i, _, _)| episodes[i].scratch && episodes[i].file == first.file)
    {
        return Ok(None);
    }
    let src = &cache[&first.file];
    let placed: Vec<usize> = placements
        .iter()
        .flat_map(|&(i, _, _)| episodes[i].row_groups.clone())
        .collect();
    if !placed.iter().copied().eq(0..src.meta.num_row_groups()) {
        return Ok(None);
    }
    let mut at = MAGIC_LEN;
    let mut groups = Vec::with_capacity(placed.len());
    let mut kept = Vec::new();
    for &(i, episode_index, from) in placements {
        let ep = &episodes[i];
        super::check_rows(ep, &src.meta)?;
        let mut row = from;
        for group in ep.row_groups.clone() {
            let rg_meta = src.meta.row_group(group);
            let fresh = fresh_chunks(path, ep, rg_meta, props, episode_index, row)?;
            for (column, f) in rg_meta.columns().iter().zip(&fresh) {
                let (start, len) = chunk_range(column, &ep.file)?;
                if start != at || f.as_ref().is_some_and(|(b, _)| b.len() as u64 != len) {
                    return Ok(None);
                }
                if f.is_none() {
                    kept.push((start, start + len));
                }
                at += len;
            }
            row += rg_meta.num_rows();
            groups.push((i, group, fresh));
        }
    }
    Ok(Some(Plan {
        src,
        file: first.file.clone(),
        groups,
        kept,
    }))
}

/// Writes the data file `path` of `plan` in its temporary file, then renames that to `path`.
pub(super) fn write(
    path: &Path,
    episodes: &[EpisodeSource],
    descr: &SchemaDescPtr,
    props: WriterPropertiesPtr,
    plan: Plan<'_>,
) -> Result<(), ConvertError> {
    let Plan {
        src,
        file,
        groups,
        kept,
    } = plan;
    let out = InPlace {
        file: src.file.try_clone().map_err(io_err(&file))?,
        at: 0,
        kept,
        next: 0,
        skipped: 0,
    };
    let mut writer =
        SerializedFileWriter::new(out, descr.root_schema_ptr(), props).map_err(pq_err(path))?;
    let unread = Unread(src.file.metadata().map_or(0, |m| m.len()));
    for (i, group, fresh) in groups {
        let ep = &episodes[i];
        let rg_meta = src.meta.row_group(group);
        let written = copy_row_group(&mut writer, path, (ep, &unread), rg_meta, fresh.clone())?;
        // The plan put each chunk where the copy puts it: a chunk left in place is the copied one.
        for ((w, s), f) in written.columns().iter().zip(rg_meta.columns()).zip(&fresh) {
            if f.is_none() && w.byte_range() != s.byte_range() {
                return Err(misplaced(path, w.byte_range(), s.byte_range()));
            }
        }
    }
    let out = writer.into_inner().map_err(pq_err(path))?;
    let expected: u64 = out.kept.iter().map(|(s, e)| e - s).sum();
    if out.skipped != expected {
        return Err(misplaced(path, (0, out.skipped), (0, expected)));
    }
    // The old footer is cut off; the file is the data file.
    out.file.set_len(out.at).map_err(io_err(&file))?;
    drop(out);
    fs_err::rename(&file, path).map_err(file_err(FileOp::Rename, path))
}

fn misplaced(path: &Path, got: (u64, u64), want: (u64, u64)) -> ConvertError {
    ConvertError::Io {
        path: path.to_owned(),
        source: std::io::Error::other(format!(
            "invariant: a column chunk left in place at {want:?} was written at {got:?}"
        )),
    }
}

/// The output of a data file written in place: the bytes in `kept` (the chunks left where they are) are
/// dropped, the others written at their offset.
struct InPlace {
    file: std::fs::File,
    /// The offset of the next byte.
    at: u64,
    kept: Vec<(u64, u64)>,
    /// The first range of `kept` that ends after `at`.
    next: usize,
    /// Bytes dropped.
    skipped: u64,
}

impl Write for InPlace {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let mut done = 0usize;
        while done < buf.len() {
            let at = self.at + done as u64;
            while self.kept.get(self.next).is_some_and(|&(_, end)| end <= at) {
                self.next += 1;
            }
            let rest = (buf.len() - done) as u64;
            let n = match self.kept.get(self.next) {
                Some(&(start, end)) if start <= at => {
                    let n = rest.min(end - at);
                    self.skipped += n;
                    n
                }
                next => {
                    let n = next.map_or(rest, |&(start, _)| rest.min(start - at));
                    self.file.write_all_at(&buf[done..done + n as usize], at)?;
                    n
                }
            };
            done += n as usize;
        }
        self.at += buf.len() as u64;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// A source whose bytes are not read: what it yields is dropped by [`InPlace`].
struct Unread(u64);

impl parquet::file::reader::Length for Unread {
    fn len(&self) -> u64 {
        self.0
    }
}

impl parquet::file::reader::ChunkReader for Unread {
    type T = Unread;

    fn get_read(&self, _start: u64) -> parquet::errors::Result<Unread> {
        Ok(Unread(self.0))
    }

    fn get_bytes(&self, start: u64, _length: usize) -> parquet::errors::Result<Bytes> {
        Err(parquet::errors::ParquetError::General(format!(
            "invariant: a chunk left in place is not read (at {start})"
        )))
    }
}

impl std::io::Read for Unread {
    /// Yields `buf` as it is (the caller takes as many bytes as the chunk has).
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        Ok(buf.len())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;
    use std::sync::Arc;

    use arrow_array::{BinaryArray, Int64Array, RecordBatch};
    use arrow_schema::{DataType, Field, Schema};
    use parquet::arrow::ArrowWriter;

    use super::super::{EpisodeSource, open, write_parquet};
    use crate::convert::stats::Moments;
    use crate::layout::Split;
    use crate::layout::columns as cols;
    use crate::layout::parquet::{PageCodecs, writer_properties};

    const CODECS: PageCodecs = PageCodecs {
        zstd_level: 3,
        image_zstd_level: None,
    };

    /// A temporary file as the converter writes it: two episodes (rows 0..5 in two row groups, rows 5..8 in
    /// one), `episode_index` 0 and 1, `index` 0..8, `task_index` 0, and incompressible bytes.
    fn temp_file(path: &std::path::Path) {
        let schema = Arc::new(Schema::new(vec![
            Field::new("b", DataType::Binary, false),
            Field::new(cols::EPISODE_INDEX, DataType::Int64, false),
            Field::new(cols::INDEX, DataType::Int64, false),
            Field::new(cols::TASK_INDEX, DataType::Int64, false),
        ]));
        let mut w = ArrowWriter::try_new(
            std::fs::File::create(path).unwrap(),
            schema.clone(),
            Some(writer_properties(CODECS, Vec::new())),
        )
        .unwrap();
        let mut x = 7u64;
        for (episode, rows) in [(0i64, 0i64..3), (0, 3..5), (1, 5..8)] {
            let bytes: Vec<Vec<u8>> = rows
                .clone()
                .map(|_| crate::testing::noise_bytes(&mut x, 20_000))
                .collect();
            let n = rows.clone().count();
            let batch = RecordBatch::try_new(
                schema.clone(),
                vec![
                    Arc::new(BinaryArray::from_iter_values(bytes.iter())),
                    Arc::new(Int64Array::from(vec![episode; n])),
                    Arc::new(Int64Array::from_iter_values(rows)),
                    Arc::new(Int64Array::from(vec![0; n])),
                ],
            )
            .unwrap();
            w.write(&batch).unwrap();
            w.flush().unwrap();
        }
        w.close().unwrap();
    }

    fn episode(
        file: &std::path::Path,
        uid: &str,
        rows: u64,
        groups: std::ops::Range<usize>,
    ) -> EpisodeSource {
        EpisodeSource {
            uid: uid.to_owned(),
            seed: None,
            source: "temp".to_owned(),
            split: Split::Train,
            drawn: std::collections::BTreeMap::new(),
            rows,
            file: file.to_owned(),
            row_groups: groups,
            stats: Moments::default(),
            quantiles: None,
            scratch: true,
            task: "t".to_owned(),
            task_index: 0,
            file_task_index: 0,
        }
    }

    /// Writes the data file of the temporary file's two episodes placed as `placements` (episode index, first
    /// row index each) and task index `task`; `scratch`: whether the temporary file may be written in place.
    /// Returns the data file's bytes and whether the temporary file is still there.
    fn data_file(scratch: bool, placements: [(i64, i64); 2], task: i64) -> (Vec<u8>, bool) {
        let dir = tempfile::tempdir().unwrap();
        let temp = dir.path().join("input-000000.parquet");
        temp_file(&temp);
        let mut episodes = vec![episode(&temp, "a", 5, 0..2), episode(&temp, "b", 3, 2..3)];
        for e in &mut episodes {
            e.scratch = scratch;
            e.task_index = task;
        }
        let cache: HashMap<_, _> = [(temp.clone(), open(&temp, scratch).unwrap())].into();
        let out = dir.path().join("file-000.parquet");
        let placed = [
            (0, placements[0].0, placements[0].1),
            (1, placements[1].0, placements[1].1),
        ];
        write_parquet(&out, &episodes, &placed, &cache, CODECS, "{}").unwrap();
        (std::fs::read(&out).unwrap(), temp.exists())
    }

    #[test]
    fn a_temporary_file_rewritten_in_place_gives_the_bytes_of_the_copy() {
        let (copied, kept) = data_file(false, [(0, 0), (1, 5)], 0);
        assert!(kept, "a source that is not scratch is copied");
        let (in_place, kept) = data_file(true, [(0, 0), (1, 5)], 0);
        assert!(!kept, "the temporary file became the data file");
        assert_eq!(in_place.len(), copied.len());
        assert!(in_place == copied, "the bytes differ");
        // The rows read back: episode and row indices, and the bytes of the first row.
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
            bytes::Bytes::from(in_place),
        )
        .unwrap()
        .build()
        .unwrap();
        let batches: Vec<RecordBatch> = reader.map(Result::unwrap).collect();
        let all = arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap();
        let col = |name: &str| -> Vec<i64> {
            all.column_by_name(name)
                .unwrap()
                .as_any()
                .downcast_ref::<Int64Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        assert_eq!(col(cols::EPISODE_INDEX), [0, 0, 0, 0, 0, 1, 1, 1]);
        assert_eq!(col(cols::INDEX), (0..8).collect::<Vec<i64>>());
        assert_eq!(all.num_rows(), 8);
    }

    #[test]
    fn renumbered_episodes_give_the_bytes_of_the_copy_in_place_or_not() {
        // Other episode and row indices, another task: chunks encoded afresh, of the same length or not.
        for (placements, task) in [
            ([(3, 100), (4, 105)], 0),
            ([(0, 0), (1, 5)], 2),
            ([(7, 1 << 40), (9, 3)], 1),
        ] {
            let (copied, _) = data_file(false, placements, task);
            let (maybe_in_place, _) = data_file(true, placements, task);
            assert!(
                maybe_in_place == copied,
                "{placements:?} task {task}: the bytes differ"
            );
        }
    }
}
