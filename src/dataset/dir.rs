//! Dataset reader, whole files: a dataset directory read as written (any profile) — its manifest, its data files
//! in dataset order, the `meta/episodes` rows and every data file unit by unit (a Parquet row group, or an
//! Arrow IPC record batch). What `check` and `merge` read a dataset through; trainers use [`super::Dataset`].

use std::path::{Path, PathBuf};

use arrow_array::Array as _;
use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::Int64Type;
use arrow_schema::SchemaRef;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::error::{DatasetError, io_err};
use crate::layout::columns::episodes as ep_cols;
use crate::layout::profile::{self, TableFormat};
use crate::layout::{EpisodeRow, Manifest, Profile, Split};

fn pq_err(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> DatasetError + '_ {
    move |source| DatasetError::Parquet {
        path: path.to_owned(),
        row_group: None,
        source,
    }
}

fn arrow_err(path: &Path) -> impl FnOnce(arrow_schema::ArrowError) -> DatasetError + '_ {
    move |source| DatasetError::Arrow {
        path: path.to_owned(),
        batch: None,
        source,
    }
}

/// Reads and parses a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DatasetError> {
    let text = fs_err::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|source| DatasetError::Json {
        path: path.to_owned(),
        source,
    })
}

/// Reads and parses `root/manifest.json`.
pub fn read_manifest(root: &Path) -> Result<Manifest, DatasetError> {
    read_json(&root.join(profile::MANIFEST))
}

/// Every file under `dir` (recursively) with extension `ext`, sorted; none when `dir` does not exist.
pub fn files_with_ext(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, DatasetError> {
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in fs_err::read_dir(&d).map_err(io_err(&d))? {
            let p = entry.map_err(io_err(&d))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == ext) {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The data files under `root/data/` (relative paths with `/`), in dataset order: sorted by path, which is
/// chunk/file order for the LeRobot layout and train before validation for the `hf` profile.
pub fn list_data_files(root: &Path, profile: Profile) -> Result<Vec<String>, DatasetError> {
    let data = root.join(profile::DATA_DIR);
    if !data.is_dir() {
        // As `read_dir` would say.
        fs_err::read_dir(&data).map_err(io_err(&data))?;
    }
    let mut out: Vec<String> = files_with_ext(&data, profile.table_ext())?
        .iter()
        .map(|p| profile::relative(root, p))
        .collect();
    out.sort();
    Ok(out)
}

/// Reads a whole small table (Parquet or Arrow IPC, by extension) and its schema.
pub fn read_table(path: &Path) -> Result<(SchemaRef, Vec<RecordBatch>), DatasetError> {
    let file = fs_err::File::open(path)
        .map_err(io_err(path))?
        .into_parts()
        .0;
    match TableFormat::of_path(path) {
        TableFormat::ArrowIpc => {
            let reader =
                arrow_ipc::reader::FileReader::try_new(file, None).map_err(arrow_err(path))?;
            let schema = reader.schema();
            let batches = reader
                .collect::<Result<Vec<_>, _>>()
                .map_err(arrow_err(path))?;
            Ok((schema, batches))
        }
        TableFormat::Parquet => {
            let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(path))?;
            let schema = builder.schema().clone();
            let reader = builder.build().map_err(pq_err(path))?;
            let batches = reader
                .collect::<Result<Vec<_>, _>>()
                .map_err(arrow_err(path))?;
            Ok((schema, batches))
        }
    }
}

/// Calls `f(unit, batch)` for every batch of a data file: `unit` is the Parquet row group (each holds one
/// episode) or, for Arrow IPC, the record batch number. Returns the file's Arrow schema.
pub fn for_each_unit<E: From<DatasetError>>(
    path: &Path,
    mut f: impl FnMut(usize, RecordBatch) -> Result<(), E>,
) -> Result<SchemaRef, E> {
    let open = || -> Result<std::fs::File, DatasetError> {
        Ok(fs_err::File::open(path)
            .map_err(io_err(path))?
            .into_parts()
            .0)
    };
    if TableFormat::of_path(path) == TableFormat::ArrowIpc {
        let reader = arrow_ipc::reader::FileReader::try_new(open()?, None)
            .map_err(arrow_err(path))
            .map_err(E::from)?;
        let schema = reader.schema();
        for (i, batch) in reader.enumerate() {
            f(i, batch.map_err(arrow_err(path)).map_err(E::from)?)?;
        }
        return Ok(schema);
    }
    let builder = ParquetRecordBatchReaderBuilder::try_new(open()?)
        .map_err(pq_err(path))
        .map_err(E::from)?;
    let schema = builder.schema().clone();
    let groups = builder.metadata().num_row_groups();
    for rg in 0..groups {
        let reader = ParquetRecordBatchReaderBuilder::try_new(open()?)
            .and_then(|b| b.with_row_groups(vec![rg]).with_batch_size(4096).build())
            .map_err(pq_err(path))
            .map_err(E::from)?;
        for batch in reader {
            f(rg, batch.map_err(arrow_err(path)).map_err(E::from)?)?;
        }
    }
    Ok(schema)
}

/// A column of a batch by name, or an error naming the file.
fn named_column<'a>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a arrow_array::ArrayRef, DatasetError> {
    batch
        .column_by_name(name)
        .ok_or_else(|| DatasetError::MissingColumn {
            path: path.to_owned(),
            column: name.to_owned(),
        })
}

/// An `int64` column of a batch by name, or an error naming the file.
pub fn i64_column<'a>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a arrow_array::PrimitiveArray<Int64Type>, DatasetError> {
    let col = named_column(path, batch, name)?;
    col.as_primitive_opt::<Int64Type>()
        .ok_or_else(|| DatasetError::ColumnType {
            column: name.to_owned(),
            expected: "int64",
            found: col.data_type().to_string(),
        })
}

fn str_column<'a>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a arrow_array::StringArray, DatasetError> {
    let col = named_column(path, batch, name)?;
    col.as_string_opt::<i32>()
        .ok_or_else(|| DatasetError::ColumnType {
            column: name.to_owned(),
            expected: "string",
            found: col.data_type().to_string(),
        })
}

/// The `seed` column: `uint64` (or, in datasets written before seeds above `i64::MAX` were kept, `int64`).
fn seed_column(path: &Path, batch: &RecordBatch) -> Result<Vec<Option<u64>>, DatasetError> {
    let col = named_column(path, batch, ep_cols::SEED)?;
    if let Some(a) = col.as_primitive_opt::<arrow_array::types::UInt64Type>() {
        return Ok(a.iter().collect());
    }
    let a = col
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| DatasetError::ColumnType {
            column: ep_cols::SEED.to_owned(),
            expected: "uint64",
            found: col.data_type().to_string(),
        })?;
    Ok(a.iter()
        .map(|v| v.and_then(|v| u64::try_from(v).ok()))
        .collect())
}

/// Reads a `meta/episodes` table into its rows (in table order).
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRow>, DatasetError> {
    read_episodes_table(path, true)
}

/// Reads the `meta/episodes` table of any LeRobot v3 dataset: LeRobot's own columns are required, ours
/// (`split`, `episode_uid`, `seed`, `source`) are taken where present and not null. An episode without a split
/// is in train (what LeRobot's `info.json` `splits` says of every episode its tools write), one without a uid
/// has an empty one.
pub fn read_lerobot_episodes(path: &Path) -> Result<Vec<EpisodeRow>, DatasetError> {
    read_episodes_table(path, false)
}

fn read_episodes_table(path: &Path, ours: bool) -> Result<Vec<EpisodeRow>, DatasetError> {
    let (_, batches) = read_table(path)?;
    let mut out = Vec::new();
    let optional = |b: &RecordBatch, name: &str| -> Option<arrow_array::StringArray> {
        b.column_by_name(name)
            .and_then(|c| c.as_string_opt::<i32>())
            .cloned()
    };
    for b in &batches {
        let idx = i64_column(path, b, ep_cols::EPISODE_INDEX)?;
        let len = i64_column(path, b, ep_cols::LENGTH)?;
        let from = i64_column(path, b, ep_cols::DATASET_FROM_INDEX)?;
        let to = i64_column(path, b, ep_cols::DATASET_TO_INDEX)?;
        let chunk = i64_column(path, b, ep_cols::DATA_CHUNK_INDEX)?;
        let file = i64_column(path, b, ep_cols::DATA_FILE_INDEX)?;
        let (seed, split, uid, source) = if ours {
            (
                seed_column(path, b)?,
                Some(str_column(path, b, ep_cols::SPLIT)?.clone()),
                Some(str_column(path, b, ep_cols::EPISODE_UID)?.clone()),
                Some(str_column(path, b, ep_cols::SOURCE)?.clone()),
            )
        } else {
            (
                seed_column(path, b).unwrap_or_else(|_| vec![None; b.num_rows()]),
                optional(b, ep_cols::SPLIT),
                optional(b, ep_cols::EPISODE_UID),
                optional(b, ep_cols::SOURCE),
            )
        };
        // LeRobot's `tasks`: a list of texts per episode; ours hold one, the episode's task.
        let tasks = b
            .column_by_name(ep_cols::TASKS)
            .and_then(|c| c.as_list_opt::<i32>());
        let task_of = |r: usize| -> String {
            tasks
                .filter(|l| l.is_valid(r))
                .and_then(|l| {
                    let v = l.value(r);
                    v.as_string_opt::<i32>()
                        .filter(|s| !s.is_empty() && s.is_valid(0))
                        .map(|s| s.value(0).to_owned())
                })
                .unwrap_or_default()
        };
        let text = |a: &Option<arrow_array::StringArray>, r: usize| -> Option<String> {
            a.as_ref()
                .filter(|a| a.is_valid(r))
                .map(|a| a.value(r).to_owned())
        };
        for (r, seed) in seed.iter().enumerate() {
            let split = match text(&split, r) {
                None => Split::Train,
                Some(name) => Split::from_name(&name).ok_or_else(|| DatasetError::BadValue {
                    path: path.to_owned(),
                    row: out.len(),
                    field: "split",
                    value: format!("{name:?} (neither train nor validation)"),
                })?,
            };
            out.push(EpisodeRow {
                episode_index: idx.value(r),
                uid: text(&uid, r).unwrap_or_default(),
                seed: *seed,
                source: text(&source, r).unwrap_or_default(),
                split,
                length: len.value(r),
                dataset_from_index: from.value(r),
                dataset_to_index: to.value(r),
                chunk_index: chunk.value(r),
                file_index: file.value(r),
                task: task_of(r),
                drawn: crate::layout::episodes::read_drawn(b, r),
            });
        }
    }
    Ok(out)
}

/// A dataset directory opened for reading as written: its manifest and data files.
#[derive(Debug, Clone)]
pub struct DatasetDir {
    pub root: PathBuf,
    pub manifest: Manifest,
    /// Relative to `root`, in dataset order.
    pub data_files: Vec<String>,
}

impl DatasetDir {
    /// Opens `root`: reads the manifest and lists the data files.
    pub fn open(root: &Path) -> Result<DatasetDir, DatasetError> {
        if !root.is_dir() {
            return Err(DatasetError::Io {
                path: root.to_owned(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a directory"),
            });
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
        self.root.join(self.manifest.profile.episodes_table())
    }
}
