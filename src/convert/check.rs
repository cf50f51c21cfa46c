//! Check: a dataset directory (any profile) → the list of broken rules, each with the file it is in. The rules
//! are those of DATASET.md and issue 4: each one broke a real loader (LeRobot, Hugging Face `datasets`, the HF
//! viewer) when left out. The data are read once, row group by row group (memory: one row group).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use arrow_array::Array as _;
use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_schema::Schema;
use parquet::file::metadata::ParquetMetaDataReader;
use serde::Serialize;

use super::assemble::PlacedEpisode;
use super::config::Profile;
use super::error::ConvertError;
use super::meta::{Manifest, features_json, stats_json};
use super::ondisk::{self, DatasetDir};
use super::quantile::{FloatSketches, QUANTILES};
use super::split::Split;
use super::stats::{FeatureStats, push_frames};
use super::worker::{IMAGE_STATS_EVERY, timestamp_s};
use crate::schema::dataset::{self as cols, FrameLayout};

/// The Hugging Face viewer rejects row groups above this many bytes (≈ 286 MiB).
pub const MAX_ROW_GROUP_BYTES: u64 = 286 * 1024 * 1024;
/// At most this many problems of one rule in one file are listed; the rest are counted.
pub const MAX_PROBLEMS_PER_RULE_AND_FILE: usize = 5;

/// A rule of the dataset layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// The files of the profile exist and can be read.
    Layout,
    /// `README.md` has a `configs:` block listing exactly the data files of each split.
    Card,
    /// `meta/info.json`: version, fps, path template, features (LeRobot dtypes), totals, splits.
    Info,
    /// `meta/tasks.parquet` has the pandas index metadata (`index_columns: ["task"]`).
    Tasks,
    /// The frame table's columns and types, and the `huggingface` key naming only the image column.
    Schema,
    /// Images are `struct<bytes, path>` PNGs of the layout's size, path null.
    Image,
    /// `index` contiguous over the dataset, `episode_index` 0..E-1, `frame_index` 0..len-1, `task_index` valid.
    Indices,
    /// `timestamp == frame_index / fps` exactly.
    Timestamp,
    /// One row group per episode, each below the viewer's size limit.
    RowGroups,
    /// Data files below the cap (unless one episode alone is larger).
    FileSize,
    /// A file never mixes splits; train episodes come first.
    SplitAlignment,
    /// No episode uid in two episodes or two splits.
    SplitLeak,
    /// `meta/episodes` agrees with the data.
    EpisodesMeta,
    /// `meta/stats.json` has every feature with the right shapes and the values of the train split.
    Stats,
    /// `manifest.json` agrees with the data.
    Manifest,
}

impl Rule {
    /// The name printed with each problem.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Rule::Layout => "layout",
            Rule::Card => "card",
            Rule::Info => "info",
            Rule::Tasks => "tasks",
            Rule::Schema => "schema",
            Rule::Image => "image",
            Rule::Indices => "indices",
            Rule::Timestamp => "timestamp",
            Rule::RowGroups => "row-groups",
            Rule::FileSize => "file-size",
            Rule::SplitAlignment => "split-alignment",
            Rule::SplitLeak => "split-leak",
            Rule::EpisodesMeta => "episodes-meta",
            Rule::Stats => "stats",
            Rule::Manifest => "manifest",
        }
    }
}

/// One broken rule in one file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Problem {
    pub rule: Rule,
    /// Relative to the dataset root, with `/`.
    pub file: String,
    pub detail: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: [{}] {}", self.file, self.rule.as_str(), self.detail)
    }
}

/// What `check` found.
#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    pub root: String,
    pub profile: Option<Profile>,
    pub data_files: usize,
    pub episodes: u64,
    pub frames: u64,
    pub problems: Vec<Problem>,
}

impl CheckReport {
    #[must_use]
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

#[derive(Default)]
struct Problems {
    list: Vec<Problem>,
    per: HashMap<(Rule, String), usize>,
}

impl Problems {
    fn add(&mut self, rule: Rule, file: &str, detail: impl Into<String>) {
        let n = self.per.entry((rule, file.to_owned())).or_insert(0);
        *n += 1;
        if *n <= MAX_PROBLEMS_PER_RULE_AND_FILE {
            self.list.push(Problem {
                rule,
                file: file.to_owned(),
                detail: detail.into(),
            });
        }
    }

    fn finish(mut self) -> Vec<Problem> {
        let mut more: Vec<((Rule, String), usize)> = self
            .per
            .into_iter()
            .filter(|(_, n)| *n > MAX_PROBLEMS_PER_RULE_AND_FILE)
            .collect();
        more.sort();
        for ((rule, file), n) in more {
            self.list.push(Problem {
                rule,
                file,
                detail: format!(
                    "… and {} more of this rule in this file",
                    n - MAX_PROBLEMS_PER_RULE_AND_FILE
                ),
            });
        }
        self.list
    }
}

/// An episode as found in the data.
#[derive(Debug, Clone)]
struct SeenEpisode {
    index: i64,
    uid: String,
    file: usize,
    units: Vec<usize>,
    from: i64,
    rows: i64,
    split: Option<Split>,
}

/// Checks the dataset at `root`. Errors only when `root` is not a directory; everything else is a problem.
pub fn check(root: &Path) -> Result<CheckReport, ConvertError> {
    if !root.is_dir() {
        return Err(ConvertError::Io {
            path: root.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a directory"),
        });
    }
    let mut p = Problems::default();
    let ds = match DatasetDir::open(root) {
        Ok(ds) => ds,
        Err(e) => {
            p.add(
                Rule::Manifest,
                ondisk::MANIFEST,
                format!("cannot read the manifest: {e}"),
            );
            return Ok(CheckReport {
                root: root.display().to_string(),
                profile: None,
                data_files: 0,
                episodes: 0,
                frames: 0,
                problems: p.finish(),
            });
        }
    };
    let m = &ds.manifest;
    let meta_episodes = if m.profile == Profile::Hf {
        None
    } else {
        let path = ds.episodes_table();
        match ondisk::read_episodes(&path) {
            Ok(e) => Some(e),
            Err(e) => {
                p.add(Rule::Layout, &rel(root, &path), e.to_string());
                None
            }
        }
    };
    let scan = scan_data(&ds, meta_episodes.as_deref(), &mut p);
    check_splits(&ds, &scan, &mut p);
    check_manifest(&ds, &scan, &mut p);
    if m.profile != Profile::Hf {
        check_info(&ds, &scan, &mut p);
        check_card(&ds, &scan, &mut p);
        check_tasks(&ds, &mut p);
        if let Some(meta) = &meta_episodes {
            check_episodes_meta(&ds, meta, &scan, &mut p);
        }
        check_stats(&ds, &scan, &mut p);
    }
    Ok(CheckReport {
        root: root.display().to_string(),
        profile: Some(m.profile),
        data_files: ds.data_files.len(),
        episodes: scan.episodes.len() as u64,
        frames: scan.frames,
        problems: p.finish(),
    })
}

fn rel(root: &Path, path: &Path) -> String {
    path.strip_prefix(root)
        .unwrap_or(path)
        .to_string_lossy()
        .replace('\\', "/")
}

/// What one pass over the data found.
#[derive(Default)]
struct Scan {
    episodes: Vec<SeenEpisode>,
    frames: u64,
    /// Per data file: rows, bytes, the splits of its episodes.
    files: Vec<(u64, u64, Vec<Split>)>,
    train_stats: FeatureStats,
    /// The train rows' float summaries (for the quantiles).
    train_quantiles: FloatSketches,
    stats_error: Option<(String, String)>,
}

struct Cursor {
    next_index: i64,
    next_frame: i64,
}

fn scan_data(ds: &DatasetDir, meta: Option<&[PlacedEpisode]>, p: &mut Problems) -> Scan {
    let m = &ds.manifest;
    let expected = m.layout.arrow_schema();
    let float_names: Vec<String> = m.layout.float_columns().into_iter().map(|c| c.0).collect();
    let cap = m
        .config
        .get("max_file_bytes")
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(super::config::DEFAULT_MAX_FILE_BYTES);
    let mut scan = Scan::default();
    let mut cur = Cursor {
        next_index: 0,
        next_frame: 0,
    };
    let mut episode_stats = FeatureStats::default();
    if ds.data_files.is_empty() {
        p.add(Rule::Layout, "data", "no data files");
    }
    for (fi, relpath) in ds.data_files.iter().enumerate() {
        let path = ds.root.join(relpath);
        let bytes = fs_err::metadata(&path).map_or(0, |m| m.len());
        let file_split = if m.profile == Profile::Hf {
            let s = ondisk::hf_file_split(relpath);
            if s.is_none() {
                p.add(
                    Rule::Layout,
                    relpath,
                    "hf data file name is not {split}-NNNNN-of-NNNNN.parquet",
                );
            }
            s
        } else {
            None
        };
        let mut rows = 0u64;
        if relpath.ends_with(".parquet") {
            check_row_groups(&path, relpath, p);
        }
        let before = scan.episodes.len();
        let result = ondisk::for_each_unit(&path, |unit, batch| {
            rows += batch.num_rows() as u64;
            check_batch(
                ds,
                relpath,
                fi,
                unit,
                &batch,
                file_split,
                meta,
                &mut cur,
                &mut scan,
                &mut episode_stats,
                &float_names,
                p,
            );
            Ok(())
        });
        match result {
            Ok(schema) => check_schema(relpath, &schema, &expected, m.profile, p),
            Err(e) => p.add(Rule::Layout, relpath, format!("cannot read: {e}")),
        }
        let episodes_in_file = scan.episodes.len() - before;
        if bytes > cap && episodes_in_file > 1 {
            p.add(
                Rule::FileSize,
                relpath,
                format!(
                    "{bytes} bytes with {episodes_in_file} episodes is above the cap of {cap} bytes"
                ),
            );
        }
        let splits = scan
            .episodes
            .iter()
            .filter(|e| e.file == fi)
            .filter_map(|e| e.split)
            .collect();
        scan.files.push((rows, bytes, splits));
        scan.frames += rows;
    }
    flush_episode(&mut scan, &mut episode_stats);
    scan
}

fn flush_episode(scan: &mut Scan, episode_stats: &mut FeatureStats) {
    if let Some(last) = scan.episodes.last()
        && last.split == Some(Split::Train)
    {
        scan.train_stats.merge(episode_stats);
    }
    *episode_stats = FeatureStats::default();
}

fn check_row_groups(path: &Path, relpath: &str, p: &mut Problems) {
    let Ok(file) = fs_err::File::open(path) else {
        return;
    };
    let Ok(meta) = ParquetMetaDataReader::new().parse_and_finish(&file.into_parts().0) else {
        return;
    };
    for (i, rg) in meta.row_groups().iter().enumerate() {
        let bytes = rg.compressed_size() as u64;
        if bytes > MAX_ROW_GROUP_BYTES {
            p.add(
                Rule::RowGroups,
                relpath,
                format!(
                    "row group {i} has {bytes} bytes, above the viewer's {MAX_ROW_GROUP_BYTES}"
                ),
            );
        }
    }
}

fn check_schema(
    relpath: &str,
    schema: &Schema,
    expected: &Schema,
    profile: Profile,
    p: &mut Problems,
) {
    let names =
        |s: &Schema| -> Vec<String> { s.fields().iter().map(|f| f.name().clone()).collect() };
    if names(schema) != names(expected) {
        p.add(
            Rule::Schema,
            relpath,
            format!(
                "columns {:?}, the layout wants {:?}",
                names(schema),
                names(expected)
            ),
        );
    }
    for f in expected.fields() {
        if let Ok(g) = schema.field_with_name(f.name())
            && g.data_type() != f.data_type()
        {
            let rule = if f.name() == cols::IMAGE {
                Rule::Image
            } else {
                Rule::Schema
            };
            p.add(
                rule,
                relpath,
                format!(
                    "column {} is {}, the layout wants {}",
                    f.name(),
                    g.data_type(),
                    f.data_type()
                ),
            );
        }
    }
    let want: serde_json::Value =
        serde_json::from_str(&cols::huggingface_metadata()).expect("invariant: our JSON parses");
    match schema.metadata().get(cols::HUGGINGFACE_METADATA_KEY) {
        None => p.add(
            Rule::Schema,
            relpath,
            format!(
                "no {:?} schema metadata: datasets would not decode the images",
                cols::HUGGINGFACE_METADATA_KEY
            ),
        ),
        Some(v) => {
            if serde_json::from_str::<serde_json::Value>(v).ok().as_ref() != Some(&want) {
                p.add(
                    Rule::Schema,
                    relpath,
                    format!(
                        "{:?} schema metadata is {v}, it must name only the image column: {want}",
                        cols::HUGGINGFACE_METADATA_KEY
                    ),
                );
            }
        }
    }
    if profile != Profile::Arrow && !schema.metadata().contains_key(cols::CONFIG_METADATA_KEY) {
        p.add(
            Rule::Schema,
            relpath,
            format!(
                "no {:?} key-value metadata (the converter's config)",
                cols::CONFIG_METADATA_KEY
            ),
        );
    }
}

/// Width and height from a PNG's IHDR, if `bytes` starts like a PNG.
fn png_dims(bytes: &[u8]) -> Option<(u32, u32)> {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    if bytes.len() < 24 || bytes[..8] != SIGNATURE || &bytes[12..16] != b"IHDR" {
        return None;
    }
    let w = u32::from_be_bytes(bytes[16..20].try_into().ok()?);
    let h = u32::from_be_bytes(bytes[20..24].try_into().ok()?);
    Some((w, h))
}

fn check_images(relpath: &str, batch: &RecordBatch, layout: &FrameLayout, p: &mut Problems) {
    let Some(img) = batch
        .column_by_name(cols::IMAGE)
        .and_then(|c| c.as_struct_opt())
    else {
        return;
    };
    let (Some(bytes), Some(paths)) = (
        img.column_by_name("bytes")
            .and_then(|b| b.as_binary_opt::<i32>()),
        img.column_by_name("path"),
    ) else {
        return;
    };
    let want = (layout.image_width_px, layout.image_height_px);
    for r in 0..batch.num_rows() {
        if img.is_null(r) || bytes.is_null(r) {
            p.add(Rule::Image, relpath, format!("row {r}: no image bytes"));
            continue;
        }
        match png_dims(bytes.value(r)) {
            None => p.add(
                Rule::Image,
                relpath,
                format!("row {r}: the image bytes are not a PNG"),
            ),
            Some(d) if d != want => p.add(
                Rule::Image,
                relpath,
                format!(
                    "row {r}: PNG is {}x{}, the layout says {}x{}",
                    d.0, d.1, want.0, want.1
                ),
            ),
            Some(_) => {}
        }
        if paths.is_valid(r) {
            p.add(
                Rule::Image,
                relpath,
                format!("row {r}: image path is not null"),
            );
        }
    }
}

#[allow(clippy::many_single_char_names)] // r(ow), i(ndex), e(pisode), f(rame), p(roblems)
fn check_batch(
    ds: &DatasetDir,
    relpath: &str,
    fi: usize,
    unit: usize,
    batch: &RecordBatch,
    file_split: Option<Split>,
    meta: Option<&[PlacedEpisode]>,
    cur: &mut Cursor,
    scan: &mut Scan,
    episode_stats: &mut FeatureStats,
    float_names: &[String],
    p: &mut Problems,
) {
    let m = &ds.manifest;
    check_images(relpath, batch, &m.layout, p);
    let col = |name: &str| {
        batch
            .column_by_name(name)
            .and_then(|c| c.as_primitive_opt::<Int64Type>())
    };
    let (Some(index), Some(episode), Some(frame), Some(task)) = (
        col(cols::INDEX),
        col(cols::EPISODE_INDEX),
        col(cols::FRAME_INDEX),
        col(cols::TASK_INDEX),
    ) else {
        p.add(
            Rule::Schema,
            relpath,
            "index, episode_index, frame_index or task_index is missing or not int64",
        );
        return;
    };
    let timestamp = batch
        .column_by_name(cols::TIMESTAMP)
        .and_then(|c| c.as_primitive_opt::<Float32Type>());
    let uid = batch
        .column_by_name(cols::EPISODE_UID)
        .and_then(|c| c.as_string_opt::<i32>());
    // Rows are pushed to the stats per episode: split a batch at episode boundaries.
    let mut start = 0;
    for r in 0..batch.num_rows() {
        let (i, e, f) = (index.value(r), episode.value(r), frame.value(r));
        if i != cur.next_index {
            p.add(
                Rule::Indices,
                relpath,
                format!(
                    "row {r}: index {i}, expected {} (contiguous over the dataset)",
                    cur.next_index
                ),
            );
        }
        cur.next_index = i + 1;
        if task.value(r) != 0 {
            p.add(
                Rule::Indices,
                relpath,
                format!(
                    "row {r}: task_index {} is not in meta/tasks (only 0)",
                    task.value(r)
                ),
            );
        }
        let row_uid = uid.map_or("", |u| u.value(r));
        let same = scan.episodes.last().is_some_and(|l| l.index == e);
        if !same {
            if r > start {
                push_stats(
                    relpath,
                    &batch.slice(start, r - start),
                    episode_stats,
                    float_names,
                    scan,
                );
            }
            start = r;
            flush_episode(scan, episode_stats);
            let want = scan.episodes.last().map_or(0, |l| l.index + 1);
            if e != want {
                p.add(
                    Rule::Indices,
                    relpath,
                    format!(
                        "row {r}: episode_index {e} follows {}, expected {want}",
                        want - 1
                    ),
                );
            }
            if let Some(prev) = scan.episodes.iter().find(|x| x.index == e) {
                p.add(
                    Rule::RowGroups,
                    relpath,
                    format!(
                        "episode {e} appears again (first in {}): an episode must be one contiguous row group",
                        ds.data_files[prev.file]
                    ),
                );
            }
            if relpath.ends_with(".parquet")
                && scan
                    .episodes
                    .last()
                    .is_some_and(|x| x.file == fi && x.units.contains(&unit))
            {
                p.add(
                    Rule::RowGroups,
                    relpath,
                    format!(
                        "row group {unit} holds more than one episode (episode {e} among them)"
                    ),
                );
            }
            let split = file_split.or_else(|| {
                meta.and_then(|m| m.iter().find(|x| x.episode_index == e))
                    .map(|x| x.split)
            });
            scan.episodes.push(SeenEpisode {
                index: e,
                uid: row_uid.to_owned(),
                file: fi,
                units: vec![unit],
                from: i,
                rows: 0,
                split,
            });
            cur.next_frame = 0;
        }
        let ep = scan.episodes.last_mut().expect("invariant: pushed above");
        if ep.file != fi || !ep.units.contains(&unit) {
            if relpath.ends_with(".parquet") {
                p.add(
                    Rule::RowGroups,
                    relpath,
                    format!("episode {e} spans more than one row group"),
                );
            }
            if !ep.units.contains(&unit) {
                ep.units.push(unit);
            }
        }
        ep.rows += 1;
        if row_uid != ep.uid {
            p.add(
                Rule::Indices,
                relpath,
                format!("row {r}: episode {e} has uids {:?} and {row_uid:?}", ep.uid),
            );
        }
        if f != cur.next_frame {
            p.add(
                Rule::Indices,
                relpath,
                format!(
                    "row {r}: frame_index {f} in episode {e}, expected {}",
                    cur.next_frame
                ),
            );
        }
        cur.next_frame = f + 1;
        if let Some(ts) = timestamp {
            let want = timestamp_s(f, m.fps);
            if ts.value(r).to_bits() != want.to_bits() {
                p.add(
                    Rule::Timestamp,
                    relpath,
                    format!(
                        "row {r}: timestamp {} != frame_index {f} / fps {} = {want}",
                        ts.value(r),
                        m.fps
                    ),
                );
            }
        } else {
            p.add(Rule::Schema, relpath, "no float32 timestamp column");
        }
    }
    if batch.num_rows() > start {
        push_stats(
            relpath,
            &batch.slice(start, batch.num_rows() - start),
            episode_stats,
            float_names,
            scan,
        );
    }
}

fn push_stats(
    relpath: &str,
    batch: &RecordBatch,
    episode_stats: &mut FeatureStats,
    float_names: &[String],
    scan: &mut Scan,
) {
    if scan
        .episodes
        .last()
        .is_some_and(|e| e.split != Some(Split::Train))
    {
        return;
    }
    scan.train_quantiles.push_batch(batch, float_names);
    if let Err((row, e)) = push_frames(episode_stats, batch, float_names, IMAGE_STATS_EVERY)
        && scan.stats_error.is_none()
    {
        scan.stats_error = Some((relpath.to_owned(), format!("row {row}: {e}")));
    }
}

fn check_splits(ds: &DatasetDir, scan: &Scan, p: &mut Problems) {
    for (fi, (_, _, splits)) in scan.files.iter().enumerate() {
        let mut distinct = splits.clone();
        distinct.sort();
        distinct.dedup();
        if distinct.len() > 1 {
            p.add(
                Rule::SplitAlignment,
                &ds.data_files[fi],
                "the file holds episodes of both train and validation",
            );
        }
    }
    let mut seen_validation = None;
    for e in &scan.episodes {
        match e.split {
            Some(Split::Validation) => {
                seen_validation.get_or_insert(e.index);
            }
            Some(Split::Train) => {
                if let Some(v) = seen_validation {
                    p.add(
                        Rule::SplitAlignment,
                        &ds.data_files[e.file],
                        format!(
                            "train episode {} comes after validation episode {v}: train episodes must come first",
                            e.index
                        ),
                    );
                }
            }
            None => p.add(
                Rule::SplitAlignment,
                &ds.data_files[e.file],
                format!("episode {} has no split", e.index),
            ),
        }
    }
    let mut by_uid: BTreeMap<&str, Vec<&SeenEpisode>> = BTreeMap::new();
    for e in &scan.episodes {
        by_uid.entry(e.uid.as_str()).or_default().push(e);
    }
    for (uid, eps) in by_uid {
        if eps.len() > 1 {
            let splits: Vec<&str> = eps
                .iter()
                .map(|e| e.split.map_or("?", Split::as_str))
                .collect();
            let indices: Vec<i64> = eps.iter().map(|e| e.index).collect();
            p.add(
                Rule::SplitLeak,
                &ds.data_files[eps[1].file],
                format!("episode uid {uid} is in episodes {indices:?} (splits {splits:?})"),
            );
        }
    }
}

fn split_counts(scan: &Scan) -> (BTreeMap<String, u64>, BTreeMap<String, u64>) {
    let mut frames = BTreeMap::new();
    let mut episodes = BTreeMap::new();
    for e in &scan.episodes {
        let name = e.split.map_or("?", Split::as_str).to_owned();
        *frames.entry(name.clone()).or_insert(0) += e.rows as u64;
        *episodes.entry(name).or_insert(0) += 1;
    }
    (frames, episodes)
}

fn check_manifest(ds: &DatasetDir, scan: &Scan, p: &mut Problems) {
    let m: &Manifest = &ds.manifest;
    let f = ondisk::MANIFEST;
    if m.total_frames != scan.frames {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "total_frames {} but the data has {}",
                m.total_frames, scan.frames
            ),
        );
    }
    if m.total_episodes != scan.episodes.len() as u64 {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "total_episodes {} but the data has {}",
                m.total_episodes,
                scan.episodes.len()
            ),
        );
    }
    let (frames, episodes) = split_counts(scan);
    if m.frames_per_split != frames {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "frames_per_split {:?} but the data has {frames:?}",
                m.frames_per_split
            ),
        );
    }
    if m.episodes_per_split != episodes {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "episodes_per_split {:?} but the data has {episodes:?}",
                m.episodes_per_split
            ),
        );
    }
    let listed: Vec<&str> = m.files.iter().map(|x| x.path.as_str()).collect();
    let present: Vec<&str> = ds.data_files.iter().map(String::as_str).collect();
    if listed != present {
        p.add(
            Rule::Manifest,
            f,
            format!("lists data files {listed:?} but data/ holds {present:?}"),
        );
        return;
    }
    for (df, (rows, bytes, _)) in m.files.iter().zip(&scan.files) {
        if df.rows != *rows || df.bytes != *bytes {
            p.add(
                Rule::Manifest,
                f,
                format!(
                    "{}: {} rows and {} bytes listed, {rows} rows and {bytes} bytes found",
                    df.path, df.rows, df.bytes
                ),
            );
        }
    }
}

#[allow(clippy::many_single_char_names)]
fn check_info(ds: &DatasetDir, scan: &Scan, p: &mut Problems) {
    let f = "meta/info.json";
    let path = ds.root.join(f);
    let info: serde_json::Value = match fs_err::read_to_string(&path)
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
    {
        Ok(v) => v,
        Err(e) => {
            p.add(Rule::Layout, f, format!("cannot read: {e}"));
            return;
        }
    };
    let m = &ds.manifest;
    let template = if m.profile == Profile::Arrow {
        cols::DATA_PATH_TEMPLATE_ARROW
    } else {
        cols::DATA_PATH_TEMPLATE
    };
    let n_train = scan
        .episodes
        .iter()
        .filter(|e| e.split == Some(Split::Train))
        .count();
    let n = scan.episodes.len();
    let checks: [(&str, serde_json::Value); 6] = [
        ("codebase_version", cols::CODEBASE_VERSION.into()),
        ("fps", m.fps.into()),
        ("data_path", template.into()),
        ("total_episodes", n.into()),
        ("total_frames", scan.frames.into()),
        ("total_tasks", 1.into()),
    ];
    for (key, want) in checks {
        if info.get(key) != Some(&want) {
            p.add(
                Rule::Info,
                f,
                format!(
                    "{key} is {}, expected {want}",
                    info.get(key).unwrap_or(&serde_json::Value::Null)
                ),
            );
        }
    }
    let mut splits = serde_json::Map::new();
    splits.insert("train".into(), format!("0:{n_train}").into());
    if n_train < n {
        splits.insert("validation".into(), format!("{n_train}:{n}").into());
    }
    if info.get("splits") != Some(&serde_json::Value::Object(splits.clone())) {
        p.add(
            Rule::Info,
            f,
            format!(
                "splits is {}, the episodes say {}",
                info.get("splits").unwrap_or(&serde_json::Value::Null),
                serde_json::Value::Object(splits)
            ),
        );
    }
    let want = features_json(&m.layout);
    match info.get("features").and_then(serde_json::Value::as_object) {
        None => p.add(Rule::Info, f, "no features object"),
        Some(features) => {
            for (name, feat) in features {
                let dtype = feat
                    .get("dtype")
                    .and_then(serde_json::Value::as_str)
                    .unwrap_or("");
                if !cols::LEROBOT_DTYPES.contains(&dtype) {
                    p.add(
                        Rule::Info,
                        f,
                        format!(
                            "feature {name} has dtype {dtype:?}, not one of LeRobot's {:?}",
                            cols::LEROBOT_DTYPES
                        ),
                    );
                }
                match want.get(name) {
                    None => p.add(
                        Rule::Info,
                        f,
                        format!("feature {name} is not a column of the data"),
                    ),
                    Some(w) if w != feat => p.add(
                        Rule::Info,
                        f,
                        format!("feature {name} is {feat}, the data has {w}"),
                    ),
                    Some(_) => {}
                }
            }
            for name in want.keys() {
                if !features.contains_key(name) {
                    p.add(Rule::Info, f, format!("column {name} has no feature"));
                }
            }
        }
    }
}

/// The `configs:` data files of the card's front matter, by split, in order (our card's YAML subset).
fn card_data_files(text: &str) -> Option<BTreeMap<String, Vec<String>>> {
    let front = text.strip_prefix("---\n")?;
    let front = &front[..front.find("\n---")?];
    let mut in_configs = false;
    let mut config_default = false;
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut split: Option<String> = None;
    for line in front.lines() {
        if !line.starts_with(' ') && !line.starts_with('-') {
            in_configs = line.trim_end() == "configs:";
            continue;
        }
        if !in_configs {
            continue;
        }
        let t = line.trim();
        if let Some(name) = t.strip_prefix("- config_name:") {
            config_default = name.trim() == "default";
        } else if let Some(s) = t.strip_prefix("- split:") {
            split = Some(s.trim().to_owned());
            out.entry(s.trim().to_owned()).or_default();
        } else if let Some(path) = t.strip_prefix("- ")
            && config_default
            && let Some(s) = &split
        {
            out.get_mut(s)
                .expect("invariant: inserted with the split")
                .push(path.trim().to_owned());
        }
    }
    config_default.then_some(out)
}

fn check_card(ds: &DatasetDir, scan: &Scan, p: &mut Problems) {
    let f = "README.md";
    let text = match fs_err::read_to_string(ds.root.join(f)) {
        Ok(t) => t,
        Err(e) => {
            p.add(Rule::Layout, f, format!("cannot read: {e}"));
            return;
        }
    };
    let Some(listed) = card_data_files(&text) else {
        p.add(
            Rule::Card,
            f,
            "no `configs:` block with a default config in the front matter: load_dataset(root) would also glob \
             meta/*.parquet and fail",
        );
        return;
    };
    let mut want: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (fi, (_, _, splits)) in scan.files.iter().enumerate() {
        if let Some(s) = splits.first() {
            want.entry(s.as_str().to_owned())
                .or_default()
                .push(ds.data_files[fi].clone());
        }
    }
    if listed != want {
        p.add(
            Rule::Card,
            f,
            format!("configs data_files are {listed:?}, the data files by split are {want:?}"),
        );
    }
}

fn check_tasks(ds: &DatasetDir, p: &mut Problems) {
    let f = format!(
        "{}.{}",
        ondisk::TASKS_TABLE,
        ondisk::table_ext(ds.manifest.profile)
    );
    let (schema, batches) = match ondisk::read_table(&ds.root.join(&f)) {
        Ok(t) => t,
        Err(e) => {
            p.add(Rule::Layout, &f, format!("cannot read: {e}"));
            return;
        }
    };
    let index_columns = schema
        .metadata()
        .get("pandas")
        .and_then(|v| serde_json::from_str::<serde_json::Value>(v).ok())
        .and_then(|v| v.get("index_columns").cloned());
    if index_columns != Some(serde_json::json!([cols::tasks::TASK])) {
        p.add(
            Rule::Tasks,
            &f,
            "no pandas index metadata with index_columns [\"task\"]: LeRobot would return task = 0",
        );
    }
    let mut n = 0i64;
    for b in &batches {
        let idx = b
            .column_by_name(cols::tasks::TASK_INDEX)
            .and_then(|c| c.as_primitive_opt::<Int64Type>());
        let task = b
            .column_by_name(cols::tasks::TASK)
            .and_then(|c| c.as_string_opt::<i32>());
        let (Some(idx), Some(task)) = (idx, task) else {
            p.add(
                Rule::Tasks,
                &f,
                "columns task_index (int64) and task (string) are required",
            );
            return;
        };
        for r in 0..b.num_rows() {
            if idx.value(r) != n || task.is_null(r) || task.value(r).is_empty() {
                p.add(
                    Rule::Tasks,
                    &f,
                    format!(
                        "row {r}: task_index {} (expected {n}) or empty task",
                        idx.value(r)
                    ),
                );
            }
            n += 1;
        }
    }
    if n != 1 {
        p.add(
            Rule::Tasks,
            &f,
            format!("{n} tasks, the frames use task 0 of exactly one"),
        );
    }
}

/// (chunk, file) indices of a LeRobot data path `data/chunk-XXX/file-YYY.ext`.
fn chunk_file(rel: &str) -> Option<(i64, i64)> {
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

fn check_episodes_meta(ds: &DatasetDir, meta: &[PlacedEpisode], scan: &Scan, p: &mut Problems) {
    let f = format!(
        "{}.{}",
        ondisk::EPISODES_TABLE,
        ondisk::table_ext(ds.manifest.profile)
    );
    if meta.len() != scan.episodes.len() {
        p.add(
            Rule::EpisodesMeta,
            &f,
            format!(
                "{} rows, the data has {} episodes",
                meta.len(),
                scan.episodes.len()
            ),
        );
    }
    for (row, (m, e)) in meta.iter().zip(&scan.episodes).enumerate() {
        let (chunk, file) = chunk_file(&ds.data_files[e.file]).unwrap_or((-1, -1));
        let found = (
            e.index,
            e.uid.as_str(),
            e.rows,
            e.from,
            e.from + e.rows,
            chunk,
            file,
        );
        let listed = (
            m.episode_index,
            m.uid.as_str(),
            m.length,
            m.dataset_from_index,
            m.dataset_to_index,
            m.chunk_index,
            m.file_index,
        );
        if found != listed {
            p.add(
                Rule::EpisodesMeta,
                &f,
                format!(
                    "row {row}: (episode_index, uid, length, from, to, chunk, file) = {listed:?}, the data has {found:?}"
                ),
            );
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0)
}

fn json_close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    match (a, b) {
        (serde_json::Value::Array(x), serde_json::Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(a, b)| json_close(a, b))
        }
        (serde_json::Value::Number(x), serde_json::Value::Number(y)) => close(
            x.as_f64().unwrap_or(f64::NAN),
            y.as_f64().unwrap_or(f64::NAN),
        ),
        _ => a == b,
    }
}

fn shape(v: &serde_json::Value) -> Vec<usize> {
    let mut out = Vec::new();
    let mut v = v;
    while let serde_json::Value::Array(a) = v {
        out.push(a.len());
        match a.first() {
            Some(x) => v = x,
            None => break,
        }
    }
    out
}

fn check_stats(ds: &DatasetDir, scan: &Scan, p: &mut Problems) {
    let f = "meta/stats.json";
    if let Some((file, e)) = &scan.stats_error {
        p.add(
            Rule::Image,
            file,
            format!("cannot decode an image for the stats: {e}"),
        );
    }
    let stats: serde_json::Value = match fs_err::read_to_string(ds.root.join(f))
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
    {
        Ok(v) => v,
        Err(e) => {
            p.add(Rule::Layout, f, format!("cannot read: {e}"));
            return;
        }
    };
    let want = stats_json(&scan.train_stats, &scan.train_quantiles);
    let layout = &ds.manifest.layout;
    let mut expected_shapes: Vec<(String, Vec<usize>)> =
        vec![(cols::IMAGE.to_owned(), vec![3, 1, 1])];
    expected_shapes.extend(
        layout
            .float_columns()
            .into_iter()
            .map(|(n, len, _)| (n, vec![len])),
    );
    for (name, shp) in expected_shapes {
        let Some(got) = stats.get(&name) else {
            p.add(Rule::Stats, f, format!("no statistics of {name}"));
            continue;
        };
        let quantile_keys = QUANTILES.iter().map(|q| q.1);
        for key in ["min", "max", "mean", "std"]
            .into_iter()
            .chain(quantile_keys.clone())
        {
            let s = got.get(key).map(shape).unwrap_or_default();
            if s != shp {
                p.add(
                    Rule::Stats,
                    f,
                    format!("{name}.{key} has shape {s:?}, expected {shp:?}"),
                );
            }
        }
        let Some(w) = want.get(&name) else {
            continue;
        };
        for key in ["min", "max", "mean", "std", "count"]
            .into_iter()
            .chain(quantile_keys)
        {
            let (g, w) = (got.get(key), w.get(key));
            if !matches!((g, w), (Some(g), Some(w)) if json_close(g, w)) {
                p.add(
                    Rule::Stats,
                    f,
                    format!(
                        "{name}.{key} is {}, the train split's data give {} (stats must be from train only)",
                        g.unwrap_or(&serde_json::Value::Null),
                        w.unwrap_or(&serde_json::Value::Null)
                    ),
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn card_configs_are_parsed_by_split() {
        let text = "---\nconfigs:\n- config_name: default\n  data_files:\n  - split: train\n    path:\n    - data/a.parquet\n    - data/b.parquet\n  - split: validation\n    path:\n    - data/c.parquet\ntags:\n- LeRobot\n---\n# x\n";
        let got = card_data_files(text).expect("configs found");
        assert_eq!(got["train"], vec!["data/a.parquet", "data/b.parquet"]);
        assert_eq!(got["validation"], vec!["data/c.parquet"]);
        assert_eq!(card_data_files("---\ntags:\n- x\n---\n"), None);
    }

    #[test]
    fn png_header_gives_dimensions() {
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&[0u8; 5 * 3 * 3], 5, 3, image::ExtendedColorType::Rgb8)
            .expect("encodes");
        assert_eq!(png_dims(&png), Some((5, 3)));
        assert_eq!(png_dims(b"not a png at all, really not"), None);
    }

    #[test]
    fn chunk_and_file_from_path() {
        assert_eq!(chunk_file("data/chunk-001/file-017.parquet"), Some((1, 17)));
        assert_eq!(chunk_file("data/train-00000-of-00001.parquet"), None);
    }

    use image::ImageEncoder as _;
}
