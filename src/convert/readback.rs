//! Convert, reading back: the float summaries of data files already written (the train split's, when the split
//! assignment moved an episode into it or out of it, and every `merge`), for the quantiles of `stats.json`.
//! Only the float columns are decoded; one rayon task per Parquet row group.

use std::path::{Path, PathBuf};

use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;

use super::error::{ConvertError, arrow_err, io_err, pq_err};
use super::quantile::FloatSketches;
use crate::layout::profile::TableFormat;
use crate::layout::{DataFile, FrameLayout, Split};

/// The paths of the data files of one split.
#[must_use]
pub fn split_paths(root: &Path, files: &[DataFile], split: Split) -> Vec<PathBuf> {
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
pub fn sketch_files(paths: &[PathBuf], columns: &[String]) -> Result<FloatSketches, ConvertError> {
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
