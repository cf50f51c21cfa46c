//! Convert, config: the validated, serializable settings of a conversion (written into every Parquet file's
//! key-value metadata and into `manifest.json`).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::topics::{TimeSource, TopicMap};

use crate::layout::Profile;
use crate::layout::parquet::PageCodecs;

/// Everything that decides what `convert` writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvertConfig {
    /// Input recordings, sorted: MCAP files, and rosbag2 bag directories (a `metadata.yaml` and the MCAP
    /// files it lists, read as one recording).
    pub inputs: Vec<PathBuf>,
    pub out: PathBuf,
    pub profile: Profile,
    pub topics: TopicMap,
    /// Frame rate of the grid; `None`: the `fps` of our episode metadata, else 20.
    pub fps: Option<u32>,
    /// The clock messages are joined on.
    #[serde(default, skip_serializing_if = "TimeSource::is_log_time")]
    pub time_source: TimeSource,
    /// How old a state value may be relative to its frame; `None`: one frame period.
    pub tolerance_ms: Option<f64>,
    /// Horizons in frames, ascending and deduplicated.
    pub horizons: Vec<u32>,
    /// Cut each recording into episodes of this many seconds (with a gap of the largest horizon between them).
    pub episode_seconds: Option<f64>,
    pub validation_fraction: f64,
    /// Data files are closed before they pass this size.
    pub max_file_bytes: u64,
    /// Text of the single task in `meta/tasks.parquet`.
    pub task: String,
    /// zstd level of the Parquet pages.
    pub zstd_level: i32,
    /// zstd level of the PNG bytes' pages; `None`: uncompressed.
    #[serde(default)]
    pub image_zstd_level: Option<i32>,
    /// Also write the frame-level provenance columns `episode_uid` and `sim_time_ns` (always for the `hf`
    /// profile, which has no `meta/episodes` to keep the uid in). Off by default: a LeRobot dataset with the
    /// same features has no such columns, and LeRobot's merge refuses datasets whose features differ.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub frame_provenance: bool,
    /// Close a row group once it holds this many bytes of column data (the hidden `--row-group-bytes`, for
    /// tests); `None`: [`crate::layout::parquet::ROW_GROUP_BYTES`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub row_group_bytes: Option<u64>,
    /// A general feature mapping (`--mapping`): `None` for the snake converter (our episodes, `--topics`,
    /// `--image-topic`, the snake preset), which is then what runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mapping: Option<super::mapping::Mapping>,
}

impl ConvertConfig {
    /// The page codecs the config asks for.
    #[must_use]
    pub(crate) fn page_codecs(&self) -> PageCodecs {
        PageCodecs {
            zstd_level: self.zstd_level,
            image_zstd_level: self.image_zstd_level,
        }
    }

    /// The bytes at which a row group is closed (an episode then goes on in the next one).
    #[must_use]
    pub(crate) fn row_group_bytes(&self) -> u64 {
        self.row_group_bytes
            .unwrap_or(crate::layout::parquet::ROW_GROUP_BYTES)
            .max(1)
    }

    /// Whether the frames carry `episode_uid` and `sim_time_ns`.
    #[must_use]
    pub(crate) fn writes_frame_provenance(&self) -> bool {
        self.frame_provenance || self.profile == Profile::Hf
    }
}

/// The default task text of our episodes.
pub const DEFAULT_TASK: &str = "crawl to the waypoints";
/// LeRobot's data file cap.
pub const DEFAULT_MAX_FILE_BYTES: u64 = 100 * 1024 * 1024;
/// Frames per second when neither `--fps` nor the file says.
pub const DEFAULT_FPS: u32 = 20;
