//! Check: a dataset directory (any profile, or any LeRobot v3 dataset) → the list of broken rules, each with
//! the file it is in. The rules are those of `docs/dataset-format.md` ("What check checks"): each one broke a
//! real loader (LeRobot, Hugging Face `datasets`, the HF viewer) when left out. The dataset is read through
//! [`crate::dataset::dir`], once, row group by row group (memory: one row group); every image is decoded. A
//! dataset without our `manifest.json` (LeRobot wrote it, or its tools edited one of ours) is checked against
//! its `meta/info.json`; the rules that need the manifest are skipped and listed as such.
//!
//! | file | rules |
//! |---|---|
//! | [`rule`] | the [`Rule`] enum |
//! | [`target`] | what the rules check against: our manifest, or another dataset's `info.json` |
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
pub mod target;

pub use rule::Rule;
use target::{SKIPPED_WITHOUT_MANIFEST, Target};

/// The Hugging Face viewer rejects row groups above this many bytes (≈ 286 MiB).
pub(crate) const MAX_ROW_GROUP_BYTES: u64 = 286 * 1024 * 1024;
/// At most this many problems of one rule in one file are listed; the rest are counted.
pub(crate) const MAX_PROBLEMS_PER_RULE_AND_FILE: usize = 5;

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

/// A rule `check` did not apply, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Skipped {
    pub rule: Rule,
    pub reason: String,
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}] {}", self.rule.as_str(), self.reason)
    }
}

/// What `check` found.
#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    pub root: String,
    pub profile: Option<Profile>,
    /// Whether the dataset has our `manifest.json` (else it was checked as any LeRobot v3 dataset).
    pub manifest: bool,
    pub data_files: usize,
    pub episodes: u64,
    pub frames: u64,
    pub problems: Vec<Problem>,
    /// The rules not applied (those that need our manifest, on a dataset without one).
    pub skipped: Vec<Skipped>,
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
    /// `task_index` of its first row (ours hold one task per episode).
    task: i64,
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
    let unreadable = |mut p: Problems, rule: Rule, file: &str, detail: String| CheckReport {
        root: root.display().to_string(),
        profile: None,
        manifest: false,
        data_files: 0,
        episodes: 0,
        frames: 0,
        problems: {
            p.add(rule, file, detail);
            p.finish()
        },
        skipped: Vec::new(),
    };
    let ds = if root.join(profile::MANIFEST).exists() {
        match DatasetDir::open(root) {
            Ok(ds) => Target::ours(ds),
            Err(e) => {
                return Ok(unreadable(
                    p,
                    Rule::Manifest,
                    profile::MANIFEST,
                    format!("cannot read the manifest: {e}"),
                ));
            }
        }
    } else if root.join(profile::INFO).exists() {
        match Target::lerobot(root) {
            Ok(t) => t,
            Err(e) => {
                return Ok(unreadable(
                    p,
                    Rule::Info,
                    profile::INFO,
                    format!("no manifest.json, and not a LeRobot v3 dataset: {e}"),
                ));
            }
        }
    } else {
        return Ok(unreadable(
            p,
            Rule::Manifest,
            profile::MANIFEST,
            "neither manifest.json nor meta/info.json: not a snakefarm or LeRobot v3 dataset"
                .to_owned(),
        ));
    };
    let skipped: Vec<Skipped> = if ds.is_ours() {
        Vec::new()
    } else {
        SKIPPED_WITHOUT_MANIFEST
            .iter()
            .map(|&(rule, reason)| Skipped {
                rule,
                reason: reason.to_owned(),
            })
            .collect()
    };
    let meta_episodes = if ds.profile == Profile::Hf {
        None
    } else {
        let path = ds.episodes_table();
        let read = if ds.is_ours() {
            dir::read_episodes(&path)
        } else {
            dir::read_lerobot_episodes(&path)
        };
        match read {
            Ok(e) => Some(e),
            Err(e) => {
                p.add(Rule::Layout, &rel(root, &path), e.to_string());
                None
            }
        }
    };
    let scan = data::scan_data(&ds, meta_episodes.as_deref(), &mut p);
    splits::check_splits(&ds, &scan, &mut p);
    if let Some(m) = &ds.manifest {
        meta::check_manifest(&ds, m, &scan, &mut p);
    }
    if ds.profile != Profile::Hf {
        let tasks = meta::check_tasks(&ds, &mut p);
        meta::check_info(&ds, &scan, tasks.as_ref().map(Vec::len), &mut p);
        if ds.is_ours() {
            meta::check_card(&ds, &scan, &mut p);
        }
        meta::check_task_indices(&ds, &scan, tasks.as_ref().map(Vec::len), &mut p);
        if let Some(meta) = &meta_episodes {
            meta::check_episodes_meta(&ds, meta, &scan, &mut p);
            // Ours hold one task per episode; LeRobot's `tasks` list may name several, in any order.
            if let Some(tasks) = tasks.as_ref().filter(|_| ds.is_ours()) {
                meta::check_episode_tasks(&ds, meta, &scan, tasks, &mut p);
            }
        }
        stats::check_stats(&ds, &scan, &mut p);
    }
    Ok(CheckReport {
        root: root.display().to_string(),
        profile: Some(ds.profile),
        manifest: ds.is_ours(),
        data_files: ds.data_files.len(),
        episodes: scan.episodes.len() as u64,
        frames: scan.frames,
        problems: p.finish(),
        skipped,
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
    /// The largest `task_index` of any frame (the tasks rule wants it in `meta/tasks`).
    max_task_index: i64,
    /// Another LeRobot dataset: the moments of its numeric columns over every episode (what LeRobot's
    /// `stats.json` is computed over), by column.
    all_numeric: Moments,
    /// The same over its train episodes (after LeRobot's merge of one of ours, `stats.json` adds our train-only
    /// statistics to the other dataset's: the episodes whose `split` is train, or who have none).
    train_numeric: Moments,
}
