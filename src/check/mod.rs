//! Check: a dataset directory (any profile) → the list of broken rules, each with the file it is in. The rules
//! are those of `docs/dataset-format.md` ("What check checks"): each one broke a real loader (LeRobot, Hugging
//! Face `datasets`, the HF viewer) when left out. The dataset is read through [`crate::dataset::dir`], once, row
//! group by row group (memory: one row group); every image is decoded.
//!
//! | file | rules |
//! |---|---|
//! | [`rule`] | the [`Rule`] enum |
//! | `data` | layout (data files), schema, image, indices, timestamp, row-groups, file-size |
//! | `splits` | split-alignment, split-leak |
//! | `meta` | manifest, info, card, tasks, episodes-meta |
//! | `stats` | stats |

use std::collections::HashMap;
use std::path::Path;

use serde::Serialize;

use crate::convert::quantile::FloatSketches;
use crate::convert::stats::Moments;
use crate::dataset::dir::{self, DatasetDir};
use crate::layout::{Profile, Split, profile};

mod data;
mod meta;
pub mod rule;
mod splits;
mod stats;

pub use rule::Rule;

/// The Hugging Face viewer rejects row groups above this many bytes (≈ 286 MiB).
pub const MAX_ROW_GROUP_BYTES: u64 = 286 * 1024 * 1024;
/// At most this many problems of one rule in one file are listed; the rest are counted.
pub const MAX_PROBLEMS_PER_RULE_AND_FILE: usize = 5;

/// What `check` failed to do: only when the root is not a directory (everything else is a problem).
#[derive(Debug, thiserror::Error)]
#[error("cannot read {path}")]
pub struct CheckError {
    pub path: std::path::PathBuf,
    #[source]
    pub source: std::io::Error,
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
pub fn check(root: &Path) -> Result<CheckReport, CheckError> {
    if !root.is_dir() {
        return Err(CheckError {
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
                profile::MANIFEST,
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
        match dir::read_episodes(&path) {
            Ok(e) => Some(e),
            Err(e) => {
                p.add(Rule::Layout, &rel(root, &path), e.to_string());
                None
            }
        }
    };
    let scan = data::scan_data(&ds, meta_episodes.as_deref(), &mut p);
    splits::check_splits(&ds, &scan, &mut p);
    meta::check_manifest(&ds, &scan, &mut p);
    if m.profile != Profile::Hf {
        meta::check_info(&ds, &scan, &mut p);
        meta::check_card(&ds, &scan, &mut p);
        meta::check_tasks(&ds, &mut p);
        if let Some(meta) = &meta_episodes {
            meta::check_episodes_meta(&ds, meta, &scan, &mut p);
        }
        stats::check_stats(&ds, &scan, &mut p);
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
    train_stats: Moments,
    /// The train rows' float summaries (for the quantiles).
    train_quantiles: FloatSketches,
    stats_error: Option<(String, String)>,
}
