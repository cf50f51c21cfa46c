//! Layout, profiles and paths: where each file of a dataset lives, and the one rule from profile to table
//! extension (`.parquet`, or `.arrow` for the `arrow` profile). See `docs/dataset-format.md`, "Directory tree".

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::split::Split;

/// Which layout the dataset is written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// LeRobot v3.0: `data/chunk-000/file-000.parquet`, `meta/…`, `README.md` with `configs:`.
    #[default]
    Lerobot,
    /// Hugging Face only: `data/{split}-NNNNN-of-NNNNN.parquet`.
    Hf,
    /// The LeRobot layout with every table as an Arrow IPC file (`.arrow`), for memory-mapped reading.
    Arrow,
}

/// The manifest file at the dataset root.
pub const MANIFEST: &str = "manifest.json";
/// The Hugging Face dataset card at the dataset root.
pub const CARD: &str = "README.md";
/// LeRobot's `meta/info.json`.
pub const INFO: &str = "meta/info.json";
/// LeRobot's `meta/stats.json`.
pub const STATS: &str = "meta/stats.json";
/// The episodes table of the LeRobot layout (without extension).
pub const EPISODES_TABLE: &str = "meta/episodes/chunk-000/file-000";
/// The directory of the episodes tables.
pub const EPISODES_DIR: &str = "meta/episodes";
/// The tasks table of the LeRobot layout (without extension).
pub const TASKS_TABLE: &str = "meta/tasks";
/// The directory of the data files.
pub const DATA_DIR: &str = "data";
/// LeRobot's codebase version of the layout we write.
pub const CODEBASE_VERSION: &str = "v3.0";
/// LeRobot's number of files per chunk directory.
pub const CHUNKS_SIZE: usize = 1000;
/// LeRobot's default data path template.
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// Data path template of the `arrow` profile.
pub const DATA_PATH_TEMPLATE_ARROW: &str =
    "data/chunk-{chunk_index:03d}/file-{file_index:03d}.arrow";

/// The extension of a table file (Parquet or Arrow IPC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableFormat {
    Parquet,
    ArrowIpc,
}

impl TableFormat {
    /// The file extension, without the dot.
    #[must_use]
    pub fn ext(self) -> &'static str {
        match self {
            TableFormat::Parquet => "parquet",
            TableFormat::ArrowIpc => "arrow",
        }
    }

    /// The format a path's extension says: `.arrow` is Arrow IPC, anything else Parquet.
    #[must_use]
    pub fn of_path(path: &Path) -> TableFormat {
        if path.extension().is_some_and(|e| e == "arrow") {
            TableFormat::ArrowIpc
        } else {
            TableFormat::Parquet
        }
    }
}

impl Profile {
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Profile::Lerobot => "lerobot",
            Profile::Hf => "hf",
            Profile::Arrow => "arrow",
        }
    }

    /// The format of every table of the profile (data files and `meta/` tables).
    #[must_use]
    pub fn table_format(self) -> TableFormat {
        if self == Profile::Arrow {
            TableFormat::ArrowIpc
        } else {
            TableFormat::Parquet
        }
    }

    /// The table extension of the profile: `parquet` or `arrow`.
    #[must_use]
    pub fn table_ext(self) -> &'static str {
        self.table_format().ext()
    }

    /// Whether the profile writes `meta/` and the card (all but `hf`).
    #[must_use]
    pub fn has_meta(self) -> bool {
        self != Profile::Hf
    }

    /// The `data_path` of `info.json`.
    #[must_use]
    pub fn data_path_template(self) -> &'static str {
        if self == Profile::Arrow {
            DATA_PATH_TEMPLATE_ARROW
        } else {
            DATA_PATH_TEMPLATE
        }
    }

    /// `meta/episodes/chunk-000/file-000.<ext>`, relative to the root.
    #[must_use]
    pub fn episodes_table(self) -> String {
        format!("{EPISODES_TABLE}.{}", self.table_ext())
    }

    /// `meta/tasks.<ext>`, relative to the root.
    #[must_use]
    pub fn tasks_table(self) -> String {
        format!("{TASKS_TABLE}.{}", self.table_ext())
    }

    /// The relative path of the data file number `file_no` of the dataset, the `no`-th of `of` files of its
    /// split (`hf` names files by split; the LeRobot layouts by chunk and file index).
    #[must_use]
    pub fn data_file(self, file_no: usize, split: Split, no: usize, of: usize) -> String {
        match self {
            Profile::Hf => format!("data/{}-{no:05}-of-{of:05}.parquet", split.as_str()),
            Profile::Lerobot | Profile::Arrow => {
                let (chunk, file) = chunk_and_file(file_no);
                format!("data/chunk-{chunk:03}/file-{file:03}.{}", self.table_ext())
            }
        }
    }
}

/// (chunk index, file index) of the data file number `file_no`.
#[must_use]
pub fn chunk_and_file(file_no: usize) -> (usize, usize) {
    (file_no / CHUNKS_SIZE, file_no % CHUNKS_SIZE)
}

/// The split an `hf` data file name says (`data/{split}-NNNNN-of-NNNNN.parquet`).
#[must_use]
pub fn hf_file_split(rel: &str) -> Option<Split> {
    let name = rel.rsplit('/').next()?;
    Split::from_name(name.split('-').next()?)
}

/// (chunk, file) indices of a LeRobot data path `data/chunk-XXX/file-YYY.ext`.
#[must_use]
pub fn chunk_file_of_path(rel: &str) -> Option<(i64, i64)> {
    let mut parts = rel.split('/');
    let _data = parts.next()?;
    let chunk = parts.next()?.strip_prefix("chunk-")?.parse().ok()?;
    let file = parts
        .next()?
        .strip_prefix("file-")?
        .split('.')
        .next()?
        .parse()
        .ok()?;
    Some((chunk, file))
}

/// Fills a data path template such as `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet` as Python's
/// `str.format` does for the two keys.
#[must_use]
pub fn fill_template(template: &str, chunk_index: i64, file_index: i64) -> String {
    let mut s = template.to_owned();
    for (key, v) in [("chunk_index", chunk_index), ("file_index", file_index)] {
        for (pat, text) in [
            (format!("{{{key}:03d}}"), format!("{v:03}")),
            (format!("{{{key}}}"), v.to_string()),
        ] {
            s = s.replace(&pat, &text);
        }
    }
    s
}

/// A path relative to a dataset root, `/`-separated.
#[must_use]
pub fn relative(root: &Path, path: &Path) -> String {
    path.strip_prefix(root)
        .unwrap_or(path)
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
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
        assert_eq!(hf_file_split("data/other.parquet"), None);
    }

    #[test]
    fn chunk_and_file_from_path() {
        assert_eq!(
            chunk_file_of_path("data/chunk-001/file-017.parquet"),
            Some((1, 17))
        );
        assert_eq!(
            chunk_file_of_path("data/train-00000-of-00001.parquet"),
            None
        );
    }

    #[test]
    fn data_files_are_named_by_profile() {
        assert_eq!(
            Profile::Lerobot.data_file(1001, Split::Train, 0, 1),
            "data/chunk-001/file-001.parquet"
        );
        assert_eq!(
            Profile::Arrow.data_file(2, Split::Validation, 0, 1),
            "data/chunk-000/file-002.arrow"
        );
        assert_eq!(
            Profile::Hf.data_file(3, Split::Validation, 1, 2),
            "data/validation-00001-of-00002.parquet"
        );
        // The template info.json records names the same files.
        for p in [Profile::Lerobot, Profile::Arrow] {
            assert_eq!(
                fill_template(p.data_path_template(), 1, 1),
                p.data_file(1001, Split::Train, 0, 1)
            );
        }
    }

    #[test]
    fn template_is_filled_like_python_format() {
        assert_eq!(
            fill_template(DATA_PATH_TEMPLATE, 0, 12),
            "data/chunk-000/file-012.parquet"
        );
        assert_eq!(
            fill_template("d/{chunk_index}/{file_index}.arrow", 3, 4),
            "d/3/4.arrow"
        );
    }
}
