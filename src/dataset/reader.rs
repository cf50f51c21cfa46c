//! Dataset reader, the entry point: a dataset directory (any profile) → its metadata, episode table, data files
//! per split, projected `RecordBatch` streams of a split and the rows of one episode.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;

use super::error::DatasetError;
use super::meta::{self, Episode, Info, Stats};
use super::shard::{Format, Shard};
use crate::layout::profile::hf_file_split;
use crate::layout::{Profile, Split};

/// A data file of the dataset.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ShardFile {
    /// Relative to the root, `/`-separated.
    pub path: String,
    pub split: Split,
    pub rows: u64,
    pub format: Format,
}

struct Inner {
    root: PathBuf,
    profile: Profile,
    info: Info,
    stats: Option<Stats>,
    /// Sorted by `episode_index`.
    episodes: Vec<Episode>,
    files: Vec<ShardFile>,
    shards: Vec<Shard>,
    /// Index into `files` / `shards` of each episode.
    episode_file: Vec<usize>,
}

/// An opened dataset. Cheap to clone (shared, memory-mapped data files); `Send + Sync`.
#[derive(Clone)]
pub struct Dataset(Arc<Inner>);

impl std::fmt::Debug for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dataset")
            .field("root", &self.0.root)
            .field("profile", &self.0.profile)
            .field("episodes", &self.0.episodes.len())
            .field("files", &self.0.files)
            .finish_non_exhaustive()
    }
}

impl Dataset {
    /// Opens the dataset at `root`: `meta/info.json` → `lerobot` or `arrow` (by the data path's extension),
    /// else `data/*.parquet` → `hf`. Reads the metadata and every data file's footer; no rows yet.
    pub fn open(root: impl AsRef<Path>) -> Result<Dataset, DatasetError> {
        let root = root.as_ref().to_owned();
        let info_path = root.join(crate::layout::profile::INFO);
        let (profile, info, stats, episodes, files) = if info_path.exists() {
            let info = meta::read_info(&info_path)?;
            let data_path = info
                .data_path
                .clone()
                .expect("invariant: info.json has a data path");
            let format = Format::of(Path::new(&data_path));
            let profile = match format {
                Format::ArrowIpc => Profile::Arrow,
                Format::Parquet => Profile::Lerobot,
            };
            let ext = profile.table_ext();
            let stats_path = root.join(crate::layout::profile::STATS);
            let stats = if stats_path.exists() {
                Some(meta::read_stats(&stats_path)?)
            } else {
                None
            };
            let episodes = meta::read_episode_table(&root, ext, &data_path)?;
            let mut files: BTreeMap<String, ShardFile> = BTreeMap::new();
            for e in &episodes {
                let f = files.entry(e.file.clone()).or_insert_with(|| ShardFile {
                    path: e.file.clone(),
                    split: e.split,
                    rows: 0,
                    format,
                });
                f.rows += e.length;
            }
            (
                profile,
                info,
                stats,
                episodes,
                files.into_values().collect(),
            )
        } else {
            let data = super::dir::files_with_ext(
                &root.join(crate::layout::profile::DATA_DIR),
                Profile::Hf.table_ext(),
            )?;
            if data.is_empty() {
                return Err(DatasetError::UnknownLayout { root });
            }
            let mut files = Vec::new();
            for p in &data {
                let rel = relative(&root, p);
                let split = hf_file_split(&rel).ok_or_else(|| DatasetError::BadValue {
                    path: p.clone(),
                    row: 0,
                    field: "file name (split prefix)",
                    value: rel.clone(),
                })?;
                files.push(ShardFile {
                    path: rel,
                    split,
                    rows: 0,
                    format: Format::Parquet,
                });
            }
            (Profile::Hf, Info::default_hf(), None, Vec::new(), files)
        };
        if files.is_empty() {
            return Err(DatasetError::UnknownLayout { root });
        }
        let mut shards = Vec::with_capacity(files.len());
        for f in &files {
            let path = root.join(&f.path);
            if !path.exists()
                && let Some(e) = episodes.iter().find(|e| e.file == f.path)
            {
                return Err(DatasetError::MissingDataFile {
                    path: root.clone(),
                    episode_index: e.episode_index,
                    file: f.path.clone(),
                });
            }
            shards.push(Shard::open(&path)?);
        }
        let (info, episodes, files) = if profile == Profile::Hf {
            let table: Vec<(String, Split, &Shard)> = files
                .iter()
                .zip(&shards)
                .map(|(f, s)| (f.path.clone(), f.split, s))
                .collect();
            let episodes = meta::hf_episodes(&table)?;
            let info = meta::hf_info(&root, shards[0].schema())?;
            let files = files
                .into_iter()
                .zip(&shards)
                .map(|(f, s)| ShardFile {
                    rows: s.rows(),
                    ..f
                })
                .collect();
            (info, episodes, files)
        } else {
            (info, episodes, files)
        };
        for (f, s) in files.iter().zip(&shards) {
            if f.rows != s.rows() {
                return Err(DatasetError::RowCount {
                    path: s.path().to_owned(),
                    expected: f.rows,
                    found: s.rows(),
                });
            }
        }
        let by_path: BTreeMap<&str, usize> = files
            .iter()
            .enumerate()
            .map(|(i, f)| (f.path.as_str(), i))
            .collect();
        let episode_file = episodes.iter().map(|e| by_path[e.file.as_str()]).collect();
        Ok(Dataset(Arc::new(Inner {
            root,
            profile,
            info,
            stats,
            episodes,
            files,
            shards,
            episode_file,
        })))
    }

    #[must_use]
    pub fn root(&self) -> &Path {
        &self.0.root
    }

    #[must_use]
    pub fn profile(&self) -> Profile {
        self.0.profile
    }

    #[must_use]
    pub fn info(&self) -> &Info {
        &self.0.info
    }

    /// Frames per second (`None` only for an `hf` dataset without `manifest.json`).
    #[must_use]
    pub fn fps(&self) -> Option<u32> {
        self.0.info.fps
    }

    /// `meta/stats.json` (train split only); `None` for the `hf` profile, which has no `meta/`.
    #[must_use]
    pub fn stats(&self) -> Option<&Stats> {
        self.0.stats.as_ref()
    }

    /// The Arrow schema of the frame table (of the first data file).
    #[must_use]
    pub fn schema(&self) -> SchemaRef {
        self.0.shards[0].schema().clone()
    }

    /// Every episode, by `episode_index`.
    #[must_use]
    pub fn episodes(&self) -> &[Episode] {
        &self.0.episodes
    }

    /// The episodes of one split, by `episode_index`.
    pub fn split_episodes(&self, split: Split) -> impl Iterator<Item = &Episode> {
        self.0.episodes.iter().filter(move |e| e.split == split)
    }

    /// Rows (frames) in a split.
    #[must_use]
    pub fn split_rows(&self, split: Split) -> u64 {
        self.split_episodes(split).map(|e| e.length).sum()
    }

    /// The data files, in path order.
    #[must_use]
    pub fn files(&self) -> &[ShardFile] {
        &self.0.files
    }

    /// Positions (into [`Dataset::episodes`]) of a split's episodes.
    pub(crate) fn split_positions(&self, split: Split) -> Vec<usize> {
        (0..self.0.episodes.len())
            .filter(|&i| self.0.episodes[i].split == split)
            .collect()
    }

    /// The rows of the episode at position `pos` of [`Dataset::episodes`].
    pub(crate) fn read_position(
        &self,
        pos: usize,
        columns: &[&str],
    ) -> Result<RecordBatch, DatasetError> {
        let (from, to) = self.position_rows(pos)?;
        self.0.shards[self.0.episode_file[pos]].read_rows(from, to, columns)
    }

    /// The rows of the episode at position `pos` in its data file, refused when the file is shorter.
    fn position_rows(&self, pos: usize) -> Result<(u64, u64), DatasetError> {
        let e = &self.0.episodes[pos];
        let shard = &self.0.shards[self.0.episode_file[pos]];
        let (from, to) = (e.row_in_file, e.row_in_file + e.length);
        if to > shard.rows() {
            return Err(DatasetError::EpisodeOutOfRange {
                path: shard.path().to_owned(),
                episode_index: e.episode_index,
                from,
                to,
                rows: shard.rows(),
            });
        }
        Ok((from, to))
    }

    /// A split's episodes as pieces that each read one row group at most (an episode above the row group
    /// bytes is several), by `episode_index`: the units a reader holds in memory one at a time. An episode of
    /// one row group is one piece.
    pub(crate) fn split_pieces(&self, split: Split) -> Result<Vec<Piece>, DatasetError> {
        let mut out = Vec::new();
        for pos in self.split_positions(split) {
            let (from, to) = self.position_rows(pos)?;
            let shard = &self.0.shards[self.0.episode_file[pos]];
            out.extend(
                shard
                    .unit_ranges(from, to)
                    .into_iter()
                    .map(|(from, to)| Piece { pos, from, to }),
            );
        }
        Ok(out)
    }

    /// The rows of one piece of an episode.
    pub(crate) fn read_piece(
        &self,
        piece: Piece,
        columns: &[&str],
    ) -> Result<RecordBatch, DatasetError> {
        self.0.shards[self.0.episode_file[piece.pos]].read_rows(piece.from, piece.to, columns)
    }

    /// All rows of one episode (one Parquet row group, or several for one above the row group bytes) with
    /// `columns` in the order given (all when empty).
    pub fn episode(
        &self,
        episode_index: i64,
        columns: &[&str],
    ) -> Result<RecordBatch, DatasetError> {
        let pos = self
            .0
            .episodes
            .binary_search_by_key(&episode_index, |e| e.episode_index)
            .map_err(|_| DatasetError::NoSuchEpisode {
                episode_index,
                count: self.0.episodes.len(),
            })?;
        self.read_position(pos, columns)
    }

    /// Streams a split in dataset order, one row group at a time, as batches of at most `max_rows` rows with
    /// `columns` in the order given (all when empty). Memory: one row group's projected columns (one
    /// episode's, unless it is above the row group bytes).
    #[must_use]
    pub fn stream(&self, split: Split, columns: &[&str], max_rows: usize) -> SplitStream {
        let (pieces, failed) = match self.split_pieces(split) {
            Ok(p) => (p, None),
            Err(e) => (Vec::new(), Some(e)),
        };
        SplitStream {
            ds: self.clone(),
            columns: columns.iter().map(|c| (*c).to_owned()).collect(),
            pieces: pieces.into_iter(),
            failed,
            current: None,
            max_rows: max_rows.max(1),
        }
    }
}

impl Info {
    fn default_hf() -> Info {
        Info {
            fps: None,
            features: BTreeMap::new(),
            data_path: None,
        }
    }
}

/// Rows `from..to` of the data file of the episode at position `pos` (within one row group).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Piece {
    pub pos: usize,
    pub from: u64,
    pub to: u64,
}

fn relative(root: &Path, p: &Path) -> String {
    p.strip_prefix(root)
        .unwrap_or(p)
        .components()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}

/// The iterator of [`Dataset::stream`].
pub struct SplitStream {
    ds: Dataset,
    columns: Vec<String>,
    pieces: std::vec::IntoIter<Piece>,
    /// An episode out of its file's range, reported once as the stream's first item.
    failed: Option<DatasetError>,
    current: Option<(RecordBatch, usize)>,
    max_rows: usize,
}

impl Iterator for SplitStream {
    type Item = Result<RecordBatch, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(e) = self.failed.take() {
            return Some(Err(e));
        }
        loop {
            if let Some((batch, at)) = &mut self.current {
                if *at < batch.num_rows() {
                    let n = self.max_rows.min(batch.num_rows() - *at);
                    let out = batch.slice(*at, n);
                    *at += n;
                    return Some(Ok(out));
                }
                self.current = None;
            }
            let piece = self.pieces.next()?;
            let cols: Vec<&str> = self.columns.iter().map(String::as_str).collect();
            match self.ds.read_piece(piece, &cols) {
                Ok(b) => self.current = Some((b, 0)),
                Err(e) => return Some(Err(e)),
            }
        }
    }
}
