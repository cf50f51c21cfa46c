//! Errors of the convert stage (convert, check, merge): each bad-input variant says which file and where.

use std::path::PathBuf;

/// Everything that can stop a conversion, a check or a merge.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Any file operation but a read (those are [`ConvertError::Io`]), named as `docs/exit-codes.md` says.
    #[error("cannot {op} {path}")]
    File {
        op: FileOp,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path} is not a readable MCAP file: no frame could be read from it (damaged from byte offset {offset}: {detail})"
    )]
    Unreadable {
        path: PathBuf,
        offset: u64,
        detail: String,
    },
    #[error("cannot read the rosbag2 bag {path}")]
    Bag {
        path: PathBuf,
        #[source]
        source: crate::recording::rosbag2::BagError,
    },
    #[error("{path} has no {role} topic {wanted:?}; topics present: {present}")]
    MissingTopic {
        path: PathBuf,
        role: &'static str,
        wanted: String,
        present: String,
    },
    #[error(
        "{path}: topic {topic} has schema {schema:?} (encoding {encoding:?}), which cannot be used as {role}"
    )]
    UnsupportedSchema {
        path: PathBuf,
        topic: String,
        schema: String,
        encoding: String,
        role: &'static str,
    },
    #[error("{path}: bad protobuf descriptor for schema {schema:?} on {topic}")]
    Descriptor {
        path: PathBuf,
        topic: String,
        schema: String,
        #[source]
        source: crate::schema::messages::DescriptorSetError,
    },
    #[error("{path}: cannot decode the message at log time {log_time_ns} ns on {topic}")]
    Decode {
        path: PathBuf,
        topic: String,
        log_time_ns: u64,
        #[source]
        source: prost::DecodeError,
    },
    #[error("{path}: topic {topic} has a ROS schema {schema:?} that cannot be read")]
    RosSchema {
        path: PathBuf,
        topic: String,
        schema: String,
        #[source]
        source: Box<crate::ros::RosError>,
    },
    #[error(
        "{path}: topic {topic} has ROS type {type_name}, which cannot be used as {role}: {detail}"
    )]
    RosType {
        path: PathBuf,
        topic: String,
        type_name: String,
        role: &'static str,
        detail: String,
    },
    #[error("{path}: cannot decode the ROS message at log time {log_time_ns} ns on {topic}")]
    DecodeRos {
        path: PathBuf,
        topic: String,
        log_time_ns: u64,
        #[source]
        source: Box<crate::ros::RosError>,
    },
    #[error(
        "{path}: no message of joint states topic {topic} names the joint {joint:?} of --joint-names; its joints: {present}"
    )]
    MissingJoint {
        path: PathBuf,
        topic: String,
        joint: String,
        present: String,
    },
    #[error("{path}: message on {topic} at log time {log_time_ns} ns lacks field {field}")]
    MissingField {
        path: PathBuf,
        topic: String,
        log_time_ns: u64,
        field: &'static str,
    },
    #[error("{path}: cannot parse the JSON message at log time {log_time_ns} ns on {topic}")]
    DecodeJson {
        path: PathBuf,
        topic: String,
        log_time_ns: u64,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: numeric topic {topic} has no numeric field (fields: {fields})")]
    NoNumericField {
        path: PathBuf,
        topic: String,
        fields: String,
    },
    #[error(
        "{path}: message on numeric topic {topic} at log time {log_time_ns} ns has {detail}, unlike the first message"
    )]
    NumericShape {
        path: PathBuf,
        topic: String,
        log_time_ns: u64,
        detail: String,
    },
    #[error("{path}: topic {topic} (schema {schema:?}) cannot feed the mapping: {detail}")]
    MappingSource {
        path: PathBuf,
        topic: String,
        schema: String,
        detail: String,
    },
    #[error(
        "{path}: the message at log time {log_time_ns} ns on {topic} does not give the mapped values: {detail}"
    )]
    MappingDecode {
        path: PathBuf,
        topic: String,
        log_time_ns: u64,
        detail: String,
    },
    #[error("{path}: image at log time {log_time_ns} ns cannot be used: {reason}")]
    BadImage {
        path: PathBuf,
        log_time_ns: u64,
        reason: String,
    },
    #[error("{path}: cannot decode or encode the image at log time {log_time_ns} ns")]
    ImageCodec {
        path: PathBuf,
        log_time_ns: u64,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: the episode metadata's drawn value {key} = {value:?} is not {expected}")]
    BadDrawnValue {
        path: PathBuf,
        key: String,
        value: String,
        expected: &'static str,
    },
    #[error("{path}: frame layout differs from the first input ({detail})")]
    LayoutMismatch { path: PathBuf, detail: String },
    #[error("cannot write Parquet file {path}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("Arrow error in {path}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow_schema::ArrowError,
    },
    #[error("cannot parse {path}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: {detail}")]
    BadDataset {
        path: PathBuf,
        detail: DatasetProblem,
    },
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error("the inputs of the merge differ: {0}")]
    MergeMismatch(DatasetProblem),
    #[error("no input produced a single frame ({0} inputs)")]
    Empty(usize),
    #[error("{failed}/{total} inputs failed; first: {first}")]
    Batch {
        failed: usize,
        total: usize,
        #[source]
        first: Box<ConvertError>,
    },
}

/// What is wrong with a dataset or between datasets (shown after the file it is in).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, serde::Serialize)]
#[error("{0}")]
pub struct DatasetProblem(pub String);

/// What was done to a file when it failed (the verb of "cannot … PATH").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileOp {
    Write,
    Create,
    Rename,
    Remove,
}

impl std::fmt::Display for FileOp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            FileOp::Write => "write",
            FileOp::Create => "create",
            FileOp::Rename => "rename",
            FileOp::Remove => "remove",
        })
    }
}

/// Maps a failed write (or create, rename, remove) of `path` to [`ConvertError::File`].
pub(crate) fn file_err(
    op: FileOp,
    path: &std::path::Path,
) -> impl FnOnce(std::io::Error) -> ConvertError + '_ {
    move |source| ConvertError::File {
        op,
        path: path.to_owned(),
        source,
    }
}

/// Maps an `fs-err` / std IO error of a read to [`ConvertError::Io`].
pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> ConvertError + '_ {
    move |source| ConvertError::Io {
        path: path.to_owned(),
        source,
    }
}

pub(crate) fn pq_err(
    path: &std::path::Path,
) -> impl FnOnce(parquet::errors::ParquetError) -> ConvertError + '_ {
    move |source| ConvertError::Parquet {
        path: path.to_owned(),
        source,
    }
}

pub(crate) fn arrow_err(
    path: &std::path::Path,
) -> impl FnOnce(arrow_schema::ArrowError) -> ConvertError + '_ {
    move |source| ConvertError::Arrow {
        path: path.to_owned(),
        source,
    }
}
