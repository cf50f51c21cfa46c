//! Convert, reading back: a dataset directory this module's writer made (any profile) → its manifest, its data
//! files in dataset order, the `meta/episodes` table and per-unit record batches (a Parquet row group, or an
//! Arrow IPC batch). Shared by `check` and `merge`; trainers use `crate::dataset`.

use std::path::{Path, PathBuf};

use arrow_array::Array as _;
use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::Int64Type;
use arrow_schema::SchemaRef;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::assemble::PlacedEpisode;
use super::config::Profile;
use super::error::{ConvertError, DatasetProblem, arrow_err, io_err, pq_err};
use super::meta::Manifest;
use super::split::Split;
use crate::schema::dataset::episodes as ep_cols;

/// The manifest file at the dataset root.
pub const MANIFEST: &str = "manifest.json";
/// The episodes table of the LeRobot layout (without extension).
pub const EPISODES_TABLE: &str = "meta/episodes/chunk-000/file-000";
/// The tasks table of the LeRobot layout (without extension).
pub const TASKS_TABLE: &str = "meta/tasks";

fn bad(path: &Path, detail: impl Into<String>) -> ConvertError {
    ConvertError::BadDataset {
        path: path.to_owned(),
        detail: DatasetProblem(detail.into()),
    }
}

/// Reads and parses `root/manifest.json`.
pub fn read_manifest(root: &Path) -> Result<Manifest, ConvertError> {
    let path = root.join(MANIFEST);
    let text = fs_err::read_to_string(&path).map_err(io_err(&path))?;
    serde_json::from_str(&text).map_err(|source| ConvertError::Json { path, source })
}

/// The table extension of a profile: `parquet` or `arrow`.
#[must_use]
pub fn table_ext(profile: Profile) -> &'static str {
    if profile == Profile::Arrow {
        "arrow"
    } else {
        "parquet"
    }
}

/// The data files under `root/data/` (relative paths with `/`), in dataset order: sorted by path, which is
/// chunk/file order for the LeRobot layout and train before validation for the `hf` profile.
pub fn list_data_files(root: &Path, profile: Profile) -> Result<Vec<String>, ConvertError> {
    let data = root.join("data");
    let ext = table_ext(profile);
    let mut out = Vec::new();
    let mut stack = vec![data.clone()];
    while let Some(dir) = stack.pop() {
        for entry in fs_err::read_dir(&dir).map_err(io_err(&dir))? {
            let path = entry.map_err(io_err(&dir))?.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == ext) {
                let rel = path
                    .strip_prefix(root)
                    .expect("invariant: listed under root")
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect::<Vec<_>>()
                    .join("/");
                out.push(rel);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The split an `hf` data file name says (`data/{split}-NNNNN-of-NNNNN.parquet`).
#[must_use]
pub fn hf_file_split(rel: &str) -> Option<Split> {
    let name = rel.rsplit('/').next()?;
    let split = name.split('-').next()?;
    Split::from_name(split)
}

/// Reads a whole small table (Parquet or Arrow IPC, by extension) and its schema.
pub fn read_table(path: &Path) -> Result<(SchemaRef, Vec<RecordBatch>), ConvertError> {
    let file = fs_err::File::open(path)
        .map_err(io_err(path))?
        .into_parts()
        .0;
    if path.extension().is_some_and(|e| e == "arrow") {
        let reader = arrow_ipc::reader::FileReader::try_new(file, None).map_err(arrow_err(path))?;
        let schema = reader.schema();
        let batches = reader
            .collect::<Result<Vec<_>, _>>()
            .map_err(arrow_err(path))?;
        Ok((schema, batches))
    } else {
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(path))?;
        let schema = builder.schema().clone();
        let reader = builder.build().map_err(pq_err(path))?;
        let batches = reader
            .collect::<Result<Vec<_>, _>>()
            .map_err(arrow_err(path))?;
        Ok((schema, batches))
    }
}

/// Calls `f(unit, batch)` for every batch of a data file: `unit` is the Parquet row group (each holds one
/// episode) or, for Arrow IPC, the record batch number. Returns the file's Arrow schema.
pub fn for_each_unit(
    path: &Path,
    mut f: impl FnMut(usize, RecordBatch) -> Result<(), ConvertError>,
) -> Result<SchemaRef, ConvertError> {
    let file = fs_err::File::open(path)
        .map_err(io_err(path))?
        .into_parts()
        .0;
    if path.extension().is_some_and(|e| e == "arrow") {
        let reader = arrow_ipc::reader::FileReader::try_new(file, None).map_err(arrow_err(path))?;
        let schema = reader.schema();
        for (i, batch) in reader.enumerate() {
            f(i, batch.map_err(arrow_err(path))?)?;
        }
        return Ok(schema);
    }
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(path))?;
    let schema = builder.schema().clone();
    let groups = builder.metadata().num_row_groups();
    for rg in 0..groups {
        let file = fs_err::File::open(path)
            .map_err(io_err(path))?
            .into_parts()
            .0;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(pq_err(path))?
            .with_row_groups(vec![rg])
            .with_batch_size(4096)
            .build()
            .map_err(pq_err(path))?;
        for batch in reader {
            f(rg, batch.map_err(arrow_err(path))?)?;
        }
    }
    Ok(schema)
}

/// An `int64` column of a batch by name, or a problem naming the file.
pub fn i64_column<'a>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a arrow_array::PrimitiveArray<Int64Type>, ConvertError> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_primitive_opt::<Int64Type>())
        .ok_or_else(|| bad(path, format!("no int64 column {name:?}")))
}

fn str_column<'a>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a arrow_array::StringArray, ConvertError> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_string_opt::<i32>())
        .ok_or_else(|| bad(path, format!("no string column {name:?}")))
}

/// Reads the `meta/episodes` table into placed episodes (rows in table order).
pub fn read_episodes(path: &Path) -> Result<Vec<PlacedEpisode>, ConvertError> {
    let (_, batches) = read_table(path)?;
    let mut out = Vec::new();
    for b in &batches {
        let idx = i64_column(path, b, ep_cols::EPISODE_INDEX)?;
        let len = i64_column(path, b, ep_cols::LENGTH)?;
        let from = i64_column(path, b, ep_cols::DATASET_FROM_INDEX)?;
        let to = i64_column(path, b, ep_cols::DATASET_TO_INDEX)?;
        let chunk = i64_column(path, b, ep_cols::DATA_CHUNK_INDEX)?;
        let file = i64_column(path, b, ep_cols::DATA_FILE_INDEX)?;
        let seed = i64_column(path, b, ep_cols::SEED)?;
        let split = str_column(path, b, ep_cols::SPLIT)?;
        let uid = str_column(path, b, ep_cols::EPISODE_UID)?;
        let source = str_column(path, b, ep_cols::SOURCE)?;
        for r in 0..b.num_rows() {
            let split = Split::from_name(split.value(r)).ok_or_else(|| {
                bad(
                    path,
                    format!(
                        "row {r}: split {:?} is neither train nor validation",
                        split.value(r)
                    ),
                )
            })?;
            out.push(PlacedEpisode {
                episode_index: idx.value(r),
                uid: uid.value(r).to_owned(),
                seed: seed.is_valid(r).then(|| seed.value(r)),
                source: source.value(r).to_owned(),
                split,
                length: len.value(r),
                dataset_from_index: from.value(r),
                dataset_to_index: to.value(r),
                chunk_index: chunk.value(r),
                file_index: file.value(r),
            });
        }
    }
    Ok(out)
}

/// A dataset directory opened for reading: its manifest and data files.
#[derive(Debug, Clone)]
pub struct DatasetDir {
    pub root: PathBuf,
    pub manifest: Manifest,
    /// Relative to `root`, in dataset order.
    pub data_files: Vec<String>,
}

impl DatasetDir {
    /// Opens `root`: reads the manifest and lists the data files.
    pub fn open(root: &Path) -> Result<DatasetDir, ConvertError> {
        if !root.is_dir() {
            return Err(bad(root, "not a directory"));
        }
        let manifest = read_manifest(root)?;
        let data_files = list_data_files(root, manifest.profile)?;
        Ok(DatasetDir {
            root: root.to_owned(),
            manifest,
            data_files,
        })
    }

    /// The episodes table path (LeRobot and arrow profiles).
    #[must_use]
    pub fn episodes_table(&self) -> PathBuf {
        self.root.join(format!(
            "{EPISODES_TABLE}.{}",
            table_ext(self.manifest.profile)
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hf_file_names_give_their_split() {
        assert_eq!(
            hf_file_split("data/train-00000-of-00002.parquet"),
            Some(Split::Train)
        );
        assert_eq!(
            hf_file_split("data/validation-00001-of-00002.parquet"),
            Some(Split::Validation)
        );
        assert_eq!(hf_file_split("data/chunk-000/file-000.parquet"), None);
    }
}
