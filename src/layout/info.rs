//! Layout, `meta/info.json`: LeRobot's description of a dataset (version, fps, path template, features,
//! totals, splits) as one serde type — written by `convert` and `merge`, read by the dataset reader, checked
//! by `check`. Fields: `docs/dataset-format.md`, "meta/info.json".

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::columns::{self as cols, FrameLayout};
use super::episodes::EpisodeRow;
use super::manifest::DataFile;
use super::profile::{CHUNKS_SIZE, CODEBASE_VERSION, Profile};
use super::split::Split;

/// The dtypes LeRobot accepts in `meta/info.json` features.
pub const LEROBOT_DTYPES: [&str; 7] = [
    "float32", "float64", "int64", "bool", "string", "image", "video",
];

/// LeRobot's data file cap in MB, the least `data_files_size_in_mb` we record.
pub const DATA_FILES_SIZE_IN_MB: u64 = 100;
/// LeRobot's video file cap in MB (what LeRobot 0.6.1 writes; we write no videos).
pub const VIDEO_FILES_SIZE_IN_MB: u64 = 200;

/// One entry of `info.json` `features`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    /// Names of the elements (`null` for scalars).
    #[serde(default)]
    pub names: Option<Vec<String>>,
    pub shape: Vec<usize>,
}

/// `meta/info.json`. Fields are in the order they are written (alphabetical, as LeRobot's own files are read
/// back by `json.load`, which keeps any order). Fields a reader does not need default when absent, so that a
/// dataset LeRobot wrote reads too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InfoJson {
    #[serde(default)]
    pub chunks_size: usize,
    #[serde(default)]
    pub codebase_version: String,
    #[serde(default)]
    pub data_files_size_in_mb: u64,
    /// The data path template (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`).
    pub data_path: String,
    pub features: BTreeMap<String, Feature>,
    pub fps: u32,
    #[serde(default)]
    pub robot_type: Option<String>,
    /// Episode ranges per split (`"0:N"`): informational for LeRobot; the episodes table has the real split.
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    #[serde(default)]
    pub total_episodes: u64,
    #[serde(default)]
    pub total_frames: u64,
    #[serde(default)]
    pub total_tasks: u64,
    #[serde(default)]
    pub video_files_size_in_mb: u64,
    #[serde(default)]
    pub video_path: Option<String>,
}

/// The LeRobot feature of every frame column of `layout`.
#[must_use]
pub fn features(layout: &FrameLayout) -> BTreeMap<String, Feature> {
    let mut f = BTreeMap::new();
    for (column, height_px, width_px) in layout.image_columns() {
        f.insert(
            column,
            Feature {
                dtype: "image".into(),
                names: Some(vec!["height".into(), "width".into(), "channels".into()]),
                shape: vec![height_px as usize, width_px as usize, 3],
            },
        );
    }
    for (name, len, names) in layout.float_columns() {
        f.insert(
            name,
            Feature {
                dtype: "float32".into(),
                names: Some(names),
                shape: vec![len],
            },
        );
    }
    for (name, dtype) in [
        (cols::TIMESTAMP, "float32"),
        (cols::FRAME_INDEX, "int64"),
        (cols::EPISODE_INDEX, "int64"),
        (cols::INDEX, "int64"),
        (cols::TASK_INDEX, "int64"),
        (cols::EPISODE_UID, "string"),
        (cols::SIM_TIME_NS, "int64"),
    ]
    .into_iter()
    .filter(|(name, _)| {
        layout.frame_provenance || ![cols::EPISODE_UID, cols::SIM_TIME_NS].contains(name)
    }) {
        f.insert(
            name.to_owned(),
            Feature {
                dtype: dtype.into(),
                names: None,
                shape: vec![1],
            },
        );
    }
    f
}

/// `splits` of `n` episodes of which the first `n_train` are train: `{"train": "0:n_train"}`, and
/// `"validation": "n_train:n"` when there are validation episodes.
#[must_use]
pub fn splits(n_train: usize, n: usize) -> BTreeMap<String, String> {
    let mut s = BTreeMap::new();
    s.insert(Split::Train.as_str().to_owned(), format!("0:{n_train}"));
    if n_train < n {
        s.insert(
            Split::Validation.as_str().to_owned(),
            format!("{n_train}:{n}"),
        );
    }
    s
}

impl InfoJson {
    /// The `info.json` of a dataset of `episodes` (in dataset order) in `files`.
    #[must_use]
    pub fn new(
        profile: Profile,
        fps: u32,
        layout: &FrameLayout,
        episodes: &[EpisodeRow],
        files: &[DataFile],
    ) -> InfoJson {
        let n_train = episodes.iter().filter(|e| e.split == Split::Train).count();
        let total_frames: i64 = episodes.iter().map(|e| e.length).sum();
        let data_mb = files
            .iter()
            .map(|f| f.bytes)
            .max()
            .unwrap_or(0)
            .div_ceil(1_000_000)
            .max(1);
        InfoJson {
            chunks_size: CHUNKS_SIZE,
            codebase_version: CODEBASE_VERSION.to_owned(),
            data_files_size_in_mb: data_mb.max(DATA_FILES_SIZE_IN_MB),
            data_path: profile.data_path_template().to_owned(),
            features: features(layout),
            fps,
            robot_type: Some("snake".to_owned()),
            splits: splits(n_train, episodes.len()),
            total_episodes: episodes.len() as u64,
            total_frames: total_frames as u64,
            total_tasks: episodes
                .iter()
                .map(|e| e.task.as_str())
                .collect::<std::collections::HashSet<_>>()
                .len()
                .max(1) as u64,
            video_files_size_in_mb: VIDEO_FILES_SIZE_IN_MB,
            video_path: None,
        }
    }
}
