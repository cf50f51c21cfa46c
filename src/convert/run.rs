//! Convert, the whole conversion: input files in parallel (the caller's rayon pool) → temporary per-file
//! Parquet → split assignment → final data files + metadata in a temporary directory, renamed when complete.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use serde::Serialize;

use super::assemble::{EpisodeSource, number_tasks, write_data};
use super::config::ConvertConfig;
use super::error::{ConvertError, DatasetProblem, FileOp, file_err};
use super::meta::write_meta;
use super::quantile::SketchPool;
use super::readback::sketch_train_split;
use super::split::{assign_splits, provisional_split};
use super::stats::Moments;
use super::timing::{Stage, Timer};
use super::worker::{FileOutput, convert_file};
use crate::layout::manifest::{Damage, JoinCounts, RecordedConfig, split_totals};
use crate::layout::{DataFile, Manifest, Split};

/// What a conversion did.
#[derive(Debug, Clone, Serialize)]
pub struct ConvertReport {
    pub out: PathBuf,
    pub inputs: usize,
    pub bytes_in: u64,
    pub episodes: u64,
    pub frames: u64,
    pub frames_per_split: BTreeMap<String, u64>,
    pub counts: JoinCounts,
    /// Per state topic (pose, joints, numeric, …): the dropped (`no_state`) frames at which it had no value
    /// within the tolerance; a frame may count for several topics.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub no_state_by_topic: BTreeMap<String, u64>,
    pub damaged_inputs: Vec<(String, Damage)>,
    pub files: Vec<DataFile>,
}

impl ConvertReport {
    /// Whether input data was lost (damage, or frames without a state in tolerance): exit code 3.
    #[must_use]
    pub fn data_dropped(&self) -> bool {
        self.damaged_inputs
            .iter()
            .any(|(_, d)| d.dropped_anything())
            || self.counts.no_state > 0
    }
}

/// A temporary sibling of `out`, renamed to `out` when the dataset is complete.
pub(crate) fn temp_dir_for(out: &Path) -> PathBuf {
    crate::scratch::sibling(out, "partial", "")
}

/// Runs a conversion. `on_rows` is called with the number of rows written as work progresses.
pub fn convert(
    cfg: &ConvertConfig,
    on_rows: &(dyn Fn(u64) + Sync),
) -> Result<ConvertReport, ConvertError> {
    if cfg.out.exists() {
        return Err(ConvertError::BadDataset {
            path: cfg.out.clone(),
            detail: DatasetProblem("the output directory exists already; choose a new one".into()),
        });
    }
    let started = std::time::Instant::now();
    let _convert = tracing::debug_span!(target: super::timing::TARGET, "convert").entered();
    super::timing::begin();
    let tmp = temp_dir_for(&cfg.out);
    crate::scratch::remove_dead(&cfg.out, "partial", "");
    if tmp.exists() {
        fs_err::remove_dir_all(&tmp).map_err(file_err(FileOp::Remove, &tmp))?;
    }
    let work = tmp.join(".work");
    fs_err::create_dir_all(&work).map_err(file_err(FileOp::Create, &work))?;
    let result = convert_into(cfg, &tmp, &work, on_rows);
    if result.is_err() {
        let _ = fs_err::remove_dir_all(&tmp);
        return result;
    }
    let cleanup = super::timing::phase("clean up and rename");
    fs_err::remove_dir_all(&work).map_err(file_err(FileOp::Remove, &work))?;
    if let Err(e) = fs_err::rename(&tmp, &cfg.out) {
        // Another conversion into the same --out finished first: this one's work goes.
        let _ = fs_err::remove_dir_all(&tmp);
        return Err(file_err(FileOp::Rename, &cfg.out)(e));
    }
    drop(cleanup);
    super::timing::report(started.elapsed().as_secs_f64());
    result.map(|mut r| {
        r.out.clone_from(&cfg.out);
        r
    })
}

fn convert_into(
    cfg: &ConvertConfig,
    root: &Path,
    work: &Path,
    on_rows: &(dyn Fn(u64) + Sync),
) -> Result<ConvertReport, ConvertError> {
    // A file's reading gets its own thread only when files alone would leave threads idle: with enough files
    // the extra thread costs CPU (buffers freed on another thread than the one that allocated them) and
    // gains nothing (measured on our RawImage episodes: --jobs 2 at 8.4k rows/s pipelined vs 16k inline).
    let pipelined =
        rayon::current_num_threads() > 1 && cfg.inputs.len() < rayon::current_num_threads();
    // The workers summarise the floats of the episodes that hash into train as they write them, so that the
    // quantiles need no second read of the train files (unless the split assignment moves an episode).
    let train_sketches = SketchPool::default();
    let fold_sketches = |out: Result<FileOutput, ConvertError>| {
        out.map(|mut o| {
            train_sketches.add(&std::mem::take(&mut o.train_sketches));
            o
        })
    };
    // One task per input. Rayon's adaptive split leaves runs of up to a quarter of the inputs (with two threads)
    // that one thread works through alone: the other, done with its share, had nothing to steal (a 26 ms tail
    // of a 125 ms run on 20 of our PNG episodes, three inputs converted after the other thread had finished).
    let inputs = super::timing::phase("inputs");
    let results: Vec<Result<FileOutput, ConvertError>> = if let Some(mapping) = &cfg.mapping {
        // A feature mapping: one task per recording (a file, or a rosbag2 directory's files).
        let plan = super::mapping::plan::Plan::new(mapping);
        let recordings = super::mapping::worker::Recording::of_inputs(&cfg.inputs)?;
        recordings
            .par_iter()
            .with_max_len(1)
            .enumerate()
            .map(|(i, rec)| {
                let _span = tracing::info_span!("input", path = %rec.path.display()).entered();
                fold_sketches(super::mapping::worker::convert_recording(
                    cfg,
                    &plan,
                    rec,
                    &work.join(format!("input-{i:06}.parquet")),
                    pipelined,
                    on_rows,
                ))
            })
            .collect()
    } else {
        cfg.inputs
            .par_iter()
            .with_max_len(1)
            .enumerate()
            .map(|(i, path)| {
                let _span = tracing::info_span!("input", path = %path.display()).entered();
                // Threads idle with files alone: a large file is first cut into time ranges, one task each (no
                // thread waits on another); a file that cannot be cut is pipelined.
                if pipelined
                    && let Some(out) = super::ranges::convert_in_ranges(
                        cfg,
                        path,
                        &work.join(format!("input-{i:06}")),
                        on_rows,
                    )
                {
                    return fold_sketches(Ok(out));
                }
                fold_sketches(convert_file(
                    cfg,
                    path,
                    &work.join(format!("input-{i:06}.parquet")),
                    pipelined,
                    on_rows,
                ))
            })
            .collect()
    };
    drop(inputs);
    let total = results.len();
    let (outputs, failures): (Vec<_>, Vec<_>) = results.into_iter().partition(Result::is_ok);
    let mut failures: Vec<ConvertError> = failures
        .into_iter()
        .map(|r| r.expect_err("invariant: partitioned"))
        .collect();
    if !failures.is_empty() {
        for f in &failures {
            tracing::error!("{f}");
        }
        if total == 1 {
            return Err(failures.remove(0));
        }
        return Err(ConvertError::Batch {
            failed: failures.len(),
            total,
            first: Box::new(failures.remove(0)),
        });
    }
    let outputs: Vec<FileOutput> = outputs
        .into_iter()
        .map(|r| r.expect("invariant: partitioned"))
        .collect();
    let with_rows: Vec<&FileOutput> = outputs.iter().filter(|o| o.layout.is_some()).collect();
    let Some(first) = with_rows.first() else {
        if let Some((o, d)) = outputs
            .iter()
            .find_map(|o| o.damage.as_ref().map(|d| (o, d)))
        {
            return Err(ConvertError::Unreadable {
                path: o.path.clone(),
                offset: d.offset,
                detail: d.error.clone(),
            });
        }
        return Err(ConvertError::Empty(total));
    };
    let layout = first.layout.clone().expect("invariant: filtered");
    let fps = first.fps;
    for o in &with_rows {
        if o.layout.as_ref() != Some(&layout) || o.fps != fps {
            return Err(ConvertError::LayoutMismatch {
                path: o.path.clone(),
                detail: format!(
                    "{:?} at {} fps vs {:?} at {fps} fps in {}",
                    o.layout,
                    o.fps,
                    layout,
                    first.path.display()
                ),
            });
        }
    }
    let mut episodes: Vec<EpisodeSource> = Vec::new();
    let mut seen: BTreeMap<String, PathBuf> = BTreeMap::new();
    for o in &outputs {
        for e in &o.episodes {
            if let Some(prev) = seen.insert(e.uid.clone(), o.path.clone()) {
                return Err(ConvertError::BadDataset {
                    path: o.path.clone(),
                    detail: DatasetProblem(format!(
                        "episode uid {} also comes from {}",
                        e.uid,
                        prev.display()
                    )),
                });
            }
            episodes.push(EpisodeSource {
                uid: e.uid.clone(),
                seed: e.seed,
                source: e.source.clone(),
                split: Split::Train,
                drawn: e.drawn.clone(),
                rows: e.rows,
                file: e.file.clone(),
                row_groups: e.row_groups.clone(),
                stats: e.stats.clone(),
                quantiles: Some(e.quantiles.clone()),
                scratch: true,
                task: e.task.clone().unwrap_or_else(|| cfg.task.clone()),
                task_index: 0,
                file_task_index: 0,
            });
        }
    }
    let uids: Vec<&str> = episodes.iter().map(|e| e.uid.as_str()).collect();
    let splits = assign_splits(&uids, cfg.validation_fraction);
    for (e, s) in episodes.iter_mut().zip(splits) {
        e.split = s;
    }
    episodes.sort_by(|a, b| (a.split, &a.uid).cmp(&(b.split, &b.uid)));
    if let Some(topic) = cfg.mapping.as_ref().and_then(|m| m.task_topic.as_deref()) {
        let untasked: Vec<&str> = outputs
            .iter()
            .flat_map(|o| &o.episodes)
            .filter(|e| e.task.is_none())
            .map(|e| e.uid.as_str())
            .collect();
        if !untasked.is_empty() {
            tracing::warn!(
                episodes = untasked.len(),
                first = untasked[0],
                "no message on the task topic {topic} before the episode ended: task {:?}",
                cfg.task
            );
        }
    }
    let tasks = number_tasks(&mut episodes);
    let config_json = serde_json::to_string(cfg).expect("invariant: the config serializes");
    let schema = Arc::new(layout.arrow_schema());
    let assemble_timer = Timer::start(Stage::Assemble);
    let data_files = super::timing::phase("data files");
    let (placed, files) = write_data(
        root,
        cfg.profile,
        &episodes,
        cfg.max_file_bytes,
        cfg.page_codecs(),
        &config_json,
        &schema,
    )?;
    drop((data_files, assemble_timer));
    let _meta_timer = Timer::start(Stage::Meta);
    let quantiles = super::timing::phase("quantiles");
    let mut train_stats = Moments::default();
    for e in episodes.iter().filter(|e| e.split == Split::Train) {
        train_stats.merge(&e.stats);
    }
    let moved = episodes
        .iter()
        .any(|e| e.split != provisional_split(&e.uid, cfg.validation_fraction));
    let train_quantiles = if moved {
        // Rare (a handful of episodes, all hashing into one split): read the train files back.
        drop(train_sketches);
        sketch_train_split(root, &files, &layout)?
    } else {
        train_sketches.finish()
    };
    drop(quantiles);
    let _meta = super::timing::phase("meta");
    let mut counts = JoinCounts::default();
    let mut no_state_by_topic: BTreeMap<String, u64> = BTreeMap::new();
    for o in &outputs {
        counts.add(&o.counts);
        for (topic, n) in &o.no_state_by_topic {
            *no_state_by_topic.entry(topic.clone()).or_default() += n;
        }
    }
    let (frames_per_split, episodes_per_split, frames) = split_totals(&placed);
    let damaged_inputs: Vec<(String, Damage)> = outputs
        .iter()
        .filter_map(|o| o.damage.clone().map(|d| (o.path.display().to_string(), d)))
        .collect();
    let manifest = Manifest {
        snakefarm_version: env!("CARGO_PKG_VERSION").to_owned(),
        profile: cfg.profile,
        fps,
        layout: layout.clone(),
        config: RecordedConfig::of(cfg),
        total_frames: frames,
        total_episodes: placed.len() as u64,
        frames_per_split: frames_per_split.clone(),
        episodes_per_split,
        counts,
        damaged_inputs: damaged_inputs.clone(),
        files: files.clone(),
    };
    write_meta(
        root,
        cfg.profile,
        fps,
        &layout,
        &tasks,
        &placed,
        &files,
        &episodes
            .iter()
            .map(|e| (&e.stats, e.quantiles.as_ref()))
            .collect::<Vec<_>>(),
        &train_stats,
        &train_quantiles,
        &manifest,
    )?;
    Ok(ConvertReport {
        out: root.to_owned(),
        inputs: total,
        bytes_in: outputs.iter().map(|o| o.bytes_in).sum(),
        episodes: placed.len() as u64,
        frames,
        frames_per_split,
        counts,
        no_state_by_topic,
        damaged_inputs,
        files,
    })
}
