//! Convert, reading back: the float summaries of data files already written (the train split's, when the split
//! assignment moved an episode into it or out of it, and every `merge`), for the quantiles of `stats.json`.
//! Only the float columns are decoded; one rayon task per Parquet row group.

use std::path::{Path, PathBuf};

use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;

use std::collections::BTreeMap;

use arrow_array::cast::AsArray as _;

use super::error::{ConvertError, arrow_err, io_err, pq_err};
use super::quantile::FloatSketches;
use super::stats::Moments;
use crate::layout::columns as cols;
use crate::layout::profile::TableFormat;
use crate::layout::{DataFile, FrameLayout, Split};

/// The paths of the data files of one split.
#[must_use]
pub(crate) fn split_paths(root: &Path, files: &[DataFile], split: Split) -> Vec<PathBuf> {
    files
        .iter()
        .filter(|f| f.split == split)
        .map(|f| root.join(&f.path))
        .collect()
}

/// [`sketch_files`] over the train split's data files of a dataset at `root`, for every float column of
/// `layout`: the quantiles `stats.json` records (train only), as `convert` and `merge` write them.
pub fn sketch_train_split(
    root: &Path,
    files: &[DataFile],
    layout: &FrameLayout,
) -> Result<FloatSketches, ConvertError> {
    let columns: Vec<String> = layout.float_columns().into_iter().map(|c| c.0).collect();
    sketch_files(&split_paths(root, files, Split::Train), &columns)
}

/// The float summaries of `columns` over every row of `paths` (data files, Parquet or Arrow IPC), reading only
/// those columns; one rayon task per Parquet row group (per file for Arrow IPC). The result does not depend on
/// the pool's size.
pub(crate) fn sketch_files(
    paths: &[PathBuf],
    columns: &[String],
) -> Result<FloatSketches, ConvertError> {
    let open = |path: &Path| {
        fs_err::File::open(path)
            .map(|f| f.into_parts().0)
            .map_err(io_err(path))
    };
    let mut units: Vec<(&Path, Option<usize>)> = Vec::new();
    for path in paths {
        if TableFormat::of_path(path) == TableFormat::ArrowIpc {
            units.push((path, None));
        } else {
            let groups = ParquetRecordBatchReaderBuilder::try_new(open(path)?)
                .map_err(pq_err(path))?
                .metadata()
                .num_row_groups();
            units.extend((0..groups).map(|g| (path.as_path(), Some(g))));
        }
    }
    let wanted = |schema: &arrow_schema::Schema| -> Vec<usize> {
        columns
            .iter()
            .filter_map(|c| schema.index_of(c).ok())
            .collect()
    };
    // Each worker folds its units into one summary (the pending keys then fill up across units); the few
    // workers' summaries are merged at the end.
    units
        .par_iter()
        .try_fold(FloatSketches::default, |mut out, &(path, group)| {
            if let Some(g) = group {
                let builder =
                    ParquetRecordBatchReaderBuilder::try_new(open(path)?).map_err(pq_err(path))?;
                let mask =
                    ProjectionMask::roots(builder.parquet_schema(), wanted(builder.schema()));
                let reader = builder
                    .with_projection(mask)
                    .with_row_groups(vec![g])
                    .with_batch_size(8192)
                    .build()
                    .map_err(pq_err(path))?;
                for batch in reader {
                    out.push_batch(&batch.map_err(arrow_err(path))?, columns);
                }
            } else {
                let schema = arrow_ipc::reader::FileReader::try_new(open(path)?, None)
                    .map_err(arrow_err(path))?
                    .schema();
                let reader =
                    arrow_ipc::reader::FileReader::try_new(open(path)?, Some(wanted(&schema)))
                        .map_err(arrow_err(path))?;
                for batch in reader {
                    out.push_batch(&batch.map_err(arrow_err(path))?, columns);
                }
            }
            Ok::<_, ConvertError>(out)
        })
        .try_reduce(FloatSketches::default, |mut a, b| {
            a.merge(&b);
            Ok(a)
        })
        .map(|mut sketches| {
            sketches.settle();
            sketches
        })
}

/// The moments and float summaries of `columns` of each episode (by `episode_index`) in `paths` (data files,
/// Parquet or Arrow IPC): what the per-episode statistics of `meta/episodes` are made of. Reads only those
/// columns and `episode_index`; one rayon task per file.
pub(crate) fn episode_floats(
    paths: &[PathBuf],
    columns: &[String],
) -> Result<BTreeMap<i64, (Moments, FloatSketches)>, ConvertError> {
    let open = |path: &Path| {
        fs_err::File::open(path)
            .map(|f| f.into_parts().0)
            .map_err(io_err(path))
    };
    let wanted = |schema: &arrow_schema::Schema| -> Vec<usize> {
        columns
            .iter()
            .map(String::as_str)
            .chain([cols::EPISODE_INDEX])
            .filter_map(|c| schema.index_of(c).ok())
            .collect()
    };
    let per_file = paths
        .par_iter()
        .map(|path| {
            let mut out: BTreeMap<i64, (Moments, FloatSketches)> = BTreeMap::new();
            let mut add = |batch: arrow_array::RecordBatch| -> Result<(), ConvertError> {
                let Some(episode) = batch
                    .column_by_name(cols::EPISODE_INDEX)
                    .and_then(|c| c.as_primitive_opt::<arrow_array::types::Int64Type>())
                else {
                    return Ok(());
                };
                let episode = episode.values().clone();
                let mut start = 0;
                while start < batch.num_rows() {
                    let e = episode[start];
                    let end = (start..batch.num_rows())
                        .find(|&r| episode[r] != e)
                        .unwrap_or(batch.num_rows());
                    let rows = batch.slice(start, end - start);
                    let (m, s) = out.entry(e).or_default();
                    m.push_batch(&rows, columns);
                    s.push_batch(&rows, columns);
                    start = end;
                }
                Ok(())
            };
            if TableFormat::of_path(path) == TableFormat::ArrowIpc {
                let schema = arrow_ipc::reader::FileReader::try_new(open(path)?, None)
                    .map_err(arrow_err(path))?
                    .schema();
                let reader =
                    arrow_ipc::reader::FileReader::try_new(open(path)?, Some(wanted(&schema)))
                        .map_err(arrow_err(path))?;
                for batch in reader {
                    add(batch.map_err(arrow_err(path))?)?;
                }
            } else {
                let builder =
                    ParquetRecordBatchReaderBuilder::try_new(open(path)?).map_err(pq_err(path))?;
                let mask =
                    ProjectionMask::roots(builder.parquet_schema(), wanted(builder.schema()));
                let reader = builder
                    .with_projection(mask)
                    .with_batch_size(8192)
                    .build()
                    .map_err(pq_err(path))?;
                for batch in reader {
                    add(batch.map_err(arrow_err(path))?)?;
                }
            }
            Ok::<_, ConvertError>(out)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut out: BTreeMap<i64, (Moments, FloatSketches)> = BTreeMap::new();
    for file in per_file {
        for (e, (m, s)) in file {
            let (am, asum) = out.entry(e).or_default();
            am.merge(&m);
            asum.merge(&s);
        }
    }
    Ok(out)
}
