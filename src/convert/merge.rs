//! Merge: datasets written by separate workers (any one profile, same frame layout and fps) → one dataset with
//! episodes renumbered in the converter's order (train first, then by uid), `index` rewritten, metadata
//! rewritten and stats recomputed from the train data. Splits are kept (they are a function of the episode uid).
//! Parquet column chunks are copied by the assembler; Arrow IPC inputs are first rewritten as Parquet.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::Array as _;
use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use parquet::arrow::ArrowWriter;
use serde::{Deserialize, Serialize};

use super::assemble::{EpisodeSource, number_tasks, write_data};
use super::config::{DEFAULT_MAX_FILE_BYTES, DEFAULT_TASK};
use super::error::{ConvertError, DatasetProblem, FileOp, file_err, pq_err};
use super::meta::write_meta;
use super::quantile::{EpisodeQuantiles, FloatSketches};
use super::readback::sketch_train_split;
use super::run::temp_dir_for;
use super::split::assign_splits;
use super::stats::{Moments, push_frames};
use crate::dataset::dir::{self, DatasetDir};
use crate::layout::columns as cols;
use crate::layout::episodes::DrawnValue;
use crate::layout::manifest::{Damage, JoinCounts, RecordedConfig, split_totals};
use crate::layout::parquet::{PageCodecs, ROW_GROUP_BYTES, writer_properties};
use crate::layout::profile::hf_file_split;
use crate::layout::stats::IMAGE_STATS_EVERY;
use crate::layout::{DataFile, Manifest, Profile, Split};

/// Everything that decides what `merge` writes (recorded in `manifest.json` and the Parquet metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MergeConfig {
    /// The datasets to merge, in the order given.
    pub inputs: Vec<PathBuf>,
    pub out: PathBuf,
    /// Data files are closed before they pass this size; `None`: the first input's cap.
    pub max_file_bytes: Option<u64>,
}

/// What a merge did.
#[derive(Debug, Clone, Serialize)]
pub struct MergeReport {
    pub out: PathBuf,
    pub inputs: usize,
    pub episodes: u64,
    pub frames: u64,
    pub frames_per_split: BTreeMap<String, u64>,
    pub files: Vec<DataFile>,
}

fn mismatch(detail: String) -> ConvertError {
    ConvertError::MergeMismatch(DatasetProblem(detail))
}

/// Merges `cfg.inputs` into `cfg.out` (which must not exist), through a temporary directory renamed at the end.
pub fn merge(cfg: &MergeConfig) -> Result<MergeReport, ConvertError> {
    if cfg.out.exists() {
        return Err(ConvertError::BadDataset {
            path: cfg.out.clone(),
            detail: DatasetProblem("the output directory exists already; choose a new one".into()),
        });
    }
    if cfg.inputs.is_empty() {
        return Err(mismatch("no input datasets".into()));
    }
    let inputs = cfg
        .inputs
        .iter()
        .map(|p| {
            if !p.is_dir() {
                return Err(ConvertError::BadDataset {
                    path: p.clone(),
                    detail: DatasetProblem("not a directory".into()),
                });
            }
            Ok(DatasetDir::open(p)?)
        })
        .collect::<Result<Vec<_>, ConvertError>>()?;
    let first = &inputs[0];
    for ds in &inputs[1..] {
        let (a, b) = (&first.manifest, &ds.manifest);
        if b.layout != a.layout {
            return Err(mismatch(format!(
                "{} has the frame layout {:?}, {} has {:?}",
                ds.root.display(),
                b.layout,
                first.root.display(),
                a.layout
            )));
        }
        if b.fps != a.fps {
            return Err(mismatch(format!(
                "{} is at {} fps, {} at {} fps",
                ds.root.display(),
                b.fps,
                first.root.display(),
                a.fps
            )));
        }
        if b.profile != a.profile {
            return Err(mismatch(format!(
                "{} has the profile {}, {} has {}",
                ds.root.display(),
                b.profile.as_str(),
                first.root.display(),
                a.profile.as_str()
            )));
        }
    }
    let tmp = temp_dir_for(&cfg.out);
    if tmp.exists() {
        fs_err::remove_dir_all(&tmp).map_err(file_err(FileOp::Remove, &tmp))?;
    }
    let work = tmp.join(".work");
    fs_err::create_dir_all(&work).map_err(file_err(FileOp::Create, &work))?;
    let result = merge_into(cfg, &inputs, &tmp, &work);
    if result.is_err() {
        let _ = fs_err::remove_dir_all(&tmp);
        return result;
    }
    fs_err::remove_dir_all(&work).map_err(file_err(FileOp::Remove, &work))?;
    fs_err::rename(&tmp, &cfg.out).map_err(file_err(FileOp::Rename, &cfg.out))?;
    result.map(|mut r| {
        r.out.clone_from(&cfg.out);
        r
    })
}

/// Seed, source, split, task and drawn values by episode uid.
type EpisodeMeta = BTreeMap<
    String,
    (
        Option<u64>,
        String,
        Split,
        String,
        BTreeMap<String, DrawnValue>,
    ),
>;

/// Seed, source, split and task of each episode uid, and the uid of each `episode_index`, from `meta/episodes`
/// (LeRobot and arrow profiles; the uid is there whether or not the frames carry it).
fn episode_meta(ds: &DatasetDir) -> Result<(EpisodeMeta, BTreeMap<i64, String>), ConvertError> {
    if ds.manifest.profile == Profile::Hf {
        return Ok((BTreeMap::new(), BTreeMap::new()));
    }
    let rows = dir::read_episodes(&ds.episodes_table())?;
    let uids = rows
        .iter()
        .map(|e| (e.episode_index, e.uid.clone()))
        .collect();
    Ok((
        rows.into_iter()
            .map(|e| (e.uid, (e.seed, e.source, e.split, e.task, e.drawn)))
            .collect(),
        uids,
    ))
}

/// Rewrites an Arrow IPC data file as Parquet with one row group per episode, or several for an episode above
/// [`ROW_GROUP_BYTES`] (the assembler copies row groups).
fn ipc_to_parquet(src: &Path, dst: &Path, codecs: PageCodecs) -> Result<(), ConvertError> {
    let mut writer: Option<ArrowWriter<std::io::BufWriter<fs_err::File>>> = None;
    let mut current: Option<i64> = None;
    dir::for_each_unit(src, |_, batch| {
        if writer.is_none() {
            let file = std::io::BufWriter::new(
                fs_err::File::create(dst).map_err(file_err(FileOp::Create, dst))?,
            );
            let props = writer_properties(codecs, Vec::new());
            writer =
                Some(ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(pq_err(dst))?);
        }
        let w = writer.as_mut().expect("invariant: opened above");
        let episodes = dir::i64_column(src, &batch, cols::EPISODE_INDEX)?;
        let n = batch.num_rows();
        let mut start = 0;
        for r in 0..n {
            let e = episodes.value(r);
            if current != Some(e) {
                if r > start {
                    w.write(&batch.slice(start, r - start))
                        .map_err(pq_err(dst))?;
                    start = r;
                }
                if current.is_some() {
                    w.flush().map_err(pq_err(dst))?;
                }
                current = Some(e);
            }
        }
        if n > start {
            w.write(&batch.slice(start, n - start))
                .map_err(pq_err(dst))?;
        }
        if w.in_progress_size() as u64 >= ROW_GROUP_BYTES {
            w.flush().map_err(pq_err(dst))?;
        }
        Ok::<(), ConvertError>(())
    })?;
    if let Some(w) = writer {
        w.close().map_err(pq_err(dst))?;
    }
    Ok(())
}

/// The `validation_fraction` every input was converted (or merged) with; `None` when an input does not
/// record one (its splits are then kept as they are). Different fractions are refused.
fn common_validation_fraction(inputs: &[DatasetDir]) -> Result<Option<f64>, ConvertError> {
    let mut fractions = inputs
        .iter()
        .map(|d| d.manifest.config.settings().validation_fraction);
    let first = fractions.next().flatten();
    for (d, f) in inputs.iter().zip(std::iter::once(first).chain(fractions)) {
        if f.is_none() {
            tracing::warn!(path = %d.root.display(), "no validation_fraction in manifest.json: the splits of all inputs are kept as they are");
            return Ok(None);
        }
        if f != first {
            return Err(mismatch(format!(
                "{} was split with validation fraction {f:?}, {} with {first:?}",
                d.root.display(),
                inputs[0].root.display()
            )));
        }
    }
    Ok(first)
}

/// Assigns the splits of the merged dataset as one conversion of all its episodes would
/// ([`assign_splits`] over every uid): the hash split, plus at least one episode per split when there are
/// two or more. An input split on its own may have moved an episode for its own minimum (a shard of one
/// or two episodes) or had no validation episode at all; such episodes change split here, with a warning.
fn resplit(episodes: &mut [EpisodeSource], validation_fraction: f64) {
    let uids: Vec<&str> = episodes.iter().map(|e| e.uid.as_str()).collect();
    let splits = assign_splits(&uids, validation_fraction);
    for (e, s) in episodes.iter_mut().zip(splits) {
        if e.split != s {
            tracing::warn!(
                uid = %e.uid,
                "episode moves from {} to {} (the split of the merged dataset, as one conversion of all episodes gives)",
                e.split.as_str(),
                s.as_str()
            );
            e.split = s;
        }
    }
}

/// The episodes of one input dataset, one per row group of its (Parquet) data files, or per run of consecutive
/// row groups of one file that go on with the same `episode_index`, with their train stats.
fn input_episodes(
    ds: &DatasetDir,
    work: &Path,
    input_no: usize,
    codecs: PageCodecs,
    default_task: &str,
) -> Result<Vec<EpisodeSource>, ConvertError> {
    let (meta, uid_of_index) = episode_meta(ds)?;
    let float_names: Vec<String> = ds
        .manifest
        .layout
        .float_columns()
        .into_iter()
        .map(|c| c.0)
        .collect();
    let mut out: Vec<EpisodeSource> = Vec::new();
    // The float summaries of the episode being read, its quantiles taken when it ends (a new episode, or the
    // end of its file: an episode never spans two data files), so the meta phase need not read them back.
    let mut sketch = FloatSketches::default();
    let finish = |out: &mut Vec<EpisodeSource>, sketch: &mut FloatSketches| {
        if let Some(ep) = out.last_mut().filter(|e| e.quantiles.is_none()) {
            ep.quantiles = Some(EpisodeQuantiles::of(&std::mem::take(sketch)));
        }
    };
    for (fi, rel) in ds.data_files.iter().enumerate() {
        let mut file = ds.root.join(rel);
        if ds.manifest.profile == Profile::Arrow {
            let dst = work.join(format!("input-{input_no:04}-{fi:06}.parquet"));
            ipc_to_parquet(&file, &dst, codecs)?;
            file = dst;
        }
        let hf_split = hf_file_split(rel);
        let mut last_group: Option<usize> = None;
        // The episode_index of the last row group's first row: a row group that starts with it goes on with
        // that episode (one above the row group bytes).
        let mut last_episode: Option<i64> = None;
        dir::for_each_unit(&file, |rg, batch: RecordBatch| {
            let first_index = || {
                batch
                    .column_by_name(cols::EPISODE_INDEX)
                    .and_then(|c| c.as_primitive_opt::<arrow_array::types::Int64Type>())
                    .filter(|c| !c.is_empty())
                    .map(|c| c.value(0))
            };
            if last_group != Some(rg)
                && last_group.is_some()
                && last_episode.is_some()
                && first_index() == last_episode
            {
                last_group = Some(rg);
                out.last_mut()
                    .expect("invariant: an episode was pushed for the last row group")
                    .row_groups
                    .end = rg + 1;
            } else if last_group != Some(rg) {
                last_group = Some(rg);
                last_episode = first_index();
                let from_frames = batch
                    .column_by_name(cols::EPISODE_UID)
                    .and_then(|c| c.as_string_opt::<i32>())
                    .filter(|c| !c.is_empty() && c.is_valid(0))
                    .map(|c| c.value(0).to_owned());
                // Without `--frame-provenance` the uid is in meta/episodes only, by episode_index.
                let from_meta = || {
                    batch
                        .column_by_name(cols::EPISODE_INDEX)
                        .and_then(|c| c.as_primitive_opt::<arrow_array::types::Int64Type>())
                        .filter(|c| !c.is_empty())
                        .and_then(|c| uid_of_index.get(&c.value(0)).cloned())
                };
                let uid = from_frames.or_else(from_meta).ok_or_else(|| {
                    ConvertError::BadDataset {
                        path: file.clone(),
                        detail: DatasetProblem(format!(
                            "row group {rg} has no episode_uid, in its frames or in meta/episodes"
                        )),
                    }
                })?;
                let (seed, source, split, task, drawn) = match (meta.get(&uid), hf_split) {
                    (Some((seed, source, split, task, drawn)), _) => {
                        (*seed, source.clone(), *split, task.clone(), drawn.clone())
                    }
                    (None, Some(split)) => (
                        None,
                        ds.root.display().to_string(),
                        split,
                        default_task.to_owned(),
                        BTreeMap::new(),
                    ),
                    (None, None) => {
                        return Err(ConvertError::BadDataset {
                            path: ds.episodes_table(),
                            detail: DatasetProblem(format!("no row for episode uid {uid}")),
                        });
                    }
                };
                finish(&mut out, &mut sketch);
                out.push(EpisodeSource {
                    uid,
                    seed,
                    source,
                    split,
                    drawn,
                    rows: 0,
                    file: file.clone(),
                    row_groups: rg..rg + 1,
                    stats: Moments::default(),
                    quantiles: None,
                    scratch: false,
                    task: if task.is_empty() {
                        default_task.to_owned()
                    } else {
                        task
                    },
                    task_index: 0,
                    file_task_index: batch
                        .column_by_name(cols::TASK_INDEX)
                        .and_then(|c| c.as_primitive_opt::<arrow_array::types::Int64Type>())
                        .filter(|c| !c.is_empty())
                        .map_or(0, |c| c.value(0)),
                });
            }
            sketch.push_batch(&batch, &float_names);
            let ep = out.last_mut().expect("invariant: pushed above");
            ep.rows += batch.num_rows() as u64;
            // Every episode's stats: the merge may move an episode into train (see `resplit`).
            push_frames(&mut ep.stats, &batch, &float_names, IMAGE_STATS_EVERY).map_err(
                |(row, e)| ConvertError::BadDataset {
                    path: file.clone(),
                    detail: DatasetProblem(format!("row group {rg}, row {row}: {e}")),
                },
            )?;
            Ok(())
        })?;
        finish(&mut out, &mut sketch);
    }
    Ok(out)
}

fn merge_into(
    cfg: &MergeConfig,
    inputs: &[DatasetDir],
    root: &Path,
    work: &Path,
) -> Result<MergeReport, ConvertError> {
    let first = &inputs[0].manifest;
    let settings = first.config.settings();
    let codecs = PageCodecs::recorded(settings);
    let max_file_bytes = cfg
        .max_file_bytes
        .unwrap_or_else(|| settings.max_file_bytes.unwrap_or(DEFAULT_MAX_FILE_BYTES));
    let task = settings.task.as_deref().unwrap_or(DEFAULT_TASK).to_owned();
    let mut episodes = Vec::new();
    let mut seen: BTreeMap<String, PathBuf> = BTreeMap::new();
    for (i, ds) in inputs.iter().enumerate() {
        let _span = tracing::info_span!("merge input", path = %ds.root.display()).entered();
        let ds_task = &ds.manifest.config.settings().task;
        let ds_task = ds_task.as_deref().unwrap_or(DEFAULT_TASK);
        for e in input_episodes(ds, work, i, codecs, ds_task)? {
            if let Some(prev) = seen.insert(e.uid.clone(), ds.root.clone()) {
                return Err(mismatch(format!(
                    "episode uid {} is in both {} and {}",
                    e.uid,
                    prev.display(),
                    ds.root.display()
                )));
            }
            episodes.push(e);
        }
    }
    let validation_fraction = common_validation_fraction(inputs)?;
    if let Some(f) = validation_fraction {
        resplit(&mut episodes, f);
    }
    // The converter's order: train first, then by uid; the tasks numbered in that order.
    episodes.sort_by(|a, b| (a.split, &a.uid).cmp(&(b.split, &b.uid)));
    let tasks = number_tasks(&mut episodes);
    let config = serde_json::json!({
        "merge": cfg,
        "max_file_bytes": max_file_bytes,
        "validation_fraction": validation_fraction,
        "zstd_level": codecs.zstd_level,
        "image_zstd_level": codecs.image_zstd_level,
        "task": task,
        "sources": inputs.iter().map(|d| d.manifest.config.to_value()).collect::<Vec<_>>(),
    });
    let config_json = config.to_string();
    let layout = first.layout.clone();
    let schema = Arc::new(layout.arrow_schema());
    let (placed, files) = write_data(
        root,
        first.profile,
        &episodes,
        max_file_bytes,
        codecs,
        &config_json,
        &schema,
    )?;
    let mut train_stats = Moments::default();
    for e in episodes.iter().filter(|e| e.split == Split::Train) {
        train_stats.merge(&e.stats);
    }
    let train_quantiles = sketch_train_split(root, &files, &layout)?;
    let mut counts = JoinCounts::default();
    let mut damaged_inputs: Vec<(String, Damage)> = Vec::new();
    for ds in inputs {
        counts.add(&ds.manifest.counts);
        damaged_inputs.extend(ds.manifest.damaged_inputs.iter().cloned());
    }
    let (frames_per_split, episodes_per_split, frames) = split_totals(&placed);
    let manifest = Manifest {
        snakefarm_version: env!("CARGO_PKG_VERSION").to_owned(),
        profile: first.profile,
        fps: first.fps,
        layout: layout.clone(),
        config: RecordedConfig::from_value(config)
            .expect("invariant: the merge config is a JSON object"),
        total_frames: frames,
        total_episodes: placed.len() as u64,
        frames_per_split: frames_per_split.clone(),
        episodes_per_split,
        counts,
        damaged_inputs,
        files: files.clone(),
    };
    write_meta(
        root,
        first.profile,
        first.fps,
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
    Ok(MergeReport {
        out: root.to_owned(),
        inputs: inputs.len(),
        episodes: placed.len() as u64,
        frames,
        frames_per_split,
        files,
    })
}
