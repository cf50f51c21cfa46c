//! Dataset reader, errors: each bad-input variant names the file and, where it applies, the row group / record
//! batch (`unit`), the row, or the episode.

use std::path::PathBuf;

/// Everything that can go wrong while opening or reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not valid JSON of the expected shape")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: the stats of `{feature}` are not of the expected shape")]
    StatsEntry {
        path: PathBuf,
        feature: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: Parquet error (row group {row_group:?})")]
    Parquet {
        path: PathBuf,
        row_group: Option<usize>,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: Arrow error (record batch {batch:?})")]
    Arrow {
        path: PathBuf,
        batch: Option<usize>,
        #[source]
        source: arrow_schema::ArrowError,
    },
    #[error(
        "{root} is not a snakefarm dataset: neither meta/info.json (lerobot, arrow) nor data/*.parquet (hf) found"
    )]
    UnknownLayout { root: PathBuf },
    #[error("{path}: field {field:?} is missing or has the wrong type")]
    MissingField { path: PathBuf, field: String },
    #[error("{path}: column {column:?} is missing")]
    MissingColumn { path: PathBuf, column: String },
    #[error("column {column:?} is {found}, expected {expected}")]
    ColumnType {
        column: String,
        expected: &'static str,
        found: String,
    },
    #[error("{path}, row {row}: {field} is {value}, which does not fit the dataset")]
    BadValue {
        path: PathBuf,
        row: usize,
        field: &'static str,
        value: String,
    },
    #[error("{path}: data file of episode {episode_index} is missing ({file})")]
    MissingDataFile {
        path: PathBuf,
        episode_index: i64,
        file: String,
    },
    #[error(
        "{path}: rows {from}..{to} of episode {episode_index} are past the end of the file ({rows} rows)"
    )]
    EpisodeOutOfRange {
        path: PathBuf,
        episode_index: i64,
        from: u64,
        to: u64,
        rows: u64,
    },
    #[error("{path}: the episode table says {expected} rows but the data files hold {found}")]
    RowCount {
        path: PathBuf,
        expected: u64,
        found: u64,
    },
    #[error("no episode {episode_index} in the dataset ({count} episodes)")]
    NoSuchEpisode { episode_index: i64, count: usize },
    #[error("row {row} of the batch (dataset index {index:?}): the image is not a decodable PNG")]
    ImageDecode {
        row: usize,
        index: Option<i64>,
        #[source]
        source: image::ImageError,
    },
    #[error(
        "row {row} of the batch (dataset index {index:?}): image is {found_w}×{found_h}, expected {expected_w}×{expected_h}"
    )]
    ImageShape {
        row: usize,
        index: Option<i64>,
        expected_w: u32,
        expected_h: u32,
        found_w: u32,
        found_h: u32,
    },
    #[error("row {row} of the batch: the image is null")]
    NullImage { row: usize },
    #[error("2×2 downsampling needs even image sides, the images are {width}×{height}")]
    OddDownsample { width: u32, height: u32 },
    #[error("no statistics for {feature:?} in meta/stats.json")]
    NoStats { feature: String },
    #[error("statistics of {feature:?} have {stats} values, the data has {data}")]
    StatsShape {
        feature: String,
        stats: usize,
        data: usize,
    },
    #[error(
        "the loader needs a batch size ≥ 1 and a buffer ≥ 1 row (batch {batch_size}, buffer {buffer_rows})"
    )]
    BadLoaderConfig {
        batch_size: usize,
        buffer_rows: usize,
    },
}

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_owned(),
        source,
    }
}

pub(crate) fn pq_err(
    path: &std::path::Path,
    row_group: Option<usize>,
) -> impl FnOnce(parquet::errors::ParquetError) -> DatasetError + '_ {
    move |source| DatasetError::Parquet {
        path: path.to_owned(),
        row_group,
        source,
    }
}

pub(crate) fn arrow_err(
    path: &std::path::Path,
    batch: Option<usize>,
) -> impl FnOnce(arrow_schema::ArrowError) -> DatasetError + '_ {
    move |source| DatasetError::Arrow {
        path: path.to_owned(),
        batch,
        source,
    }
}
