//! Convert, stage 6: the dataset's metadata — `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet` (with
//! pandas index metadata), `meta/episodes/chunk-000/file-000.parquet`, the `README.md` card with `configs:`, and
//! `manifest.json` (config + counts), as DATASET.md lays them out.

use std::fmt::Write as _;
use std::path::Path;

use arrow_array::RecordBatch;
use parquet::arrow::ArrowWriter;
use serde::Serialize;

use super::error::{ConvertError, FileOp, arrow_err, file_err, pq_err};
use super::quantile::{EpisodeQuantiles, FloatSketches};
use super::readback::episode_floats;
use super::stats::{EpisodeSpan, INDEX_COLUMNS, Moments, index_column_stats};
use crate::layout::columns::{self as cols, FrameLayout};
use crate::layout::episodes::{episodes_batch, tasks_batch};
use crate::layout::info::InfoJson;
use crate::layout::parquet::table_properties;
use crate::layout::profile::{self, TableFormat};
use crate::layout::stats::StatsJson;
use crate::layout::{DataFile, EpisodeRow, Manifest, Profile, Split};

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ConvertError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| ConvertError::Json {
        path: path.to_owned(),
        source,
    })?;
    fs_err::write(path, text + "\n").map_err(file_err(FileOp::Write, path))
}

/// Writes every metadata file of the profile. `episode_moments` are the moments of each episode (in dataset
/// order, as `episodes`) the writer kept: their image statistics go into `meta/episodes` (the float columns'
/// are read back from the data files, quantiles included).
pub(crate) fn write_meta(
    root: &Path,
    profile: Profile,
    fps: u32,
    layout: &FrameLayout,
    tasks: &[String],
    episodes: &[EpisodeRow],
    files: &[DataFile],
    episode_moments: &[(&Moments, Option<&EpisodeQuantiles>)],
    train_stats: &Moments,
    train_quantiles: &FloatSketches,
    manifest: &Manifest,
) -> Result<(), ConvertError> {
    write_json(&root.join(profile::MANIFEST), manifest)?;
    if !profile.has_meta() {
        return Ok(());
    }
    let meta = root.join("meta");
    let episodes_table = root.join(profile.episodes_table());
    let episodes_dir = episodes_table
        .parent()
        .expect("invariant: the episodes table is in a directory");
    fs_err::create_dir_all(episodes_dir).map_err(file_err(FileOp::Create, &meta))?;
    write_json(
        &root.join(profile::INFO),
        &InfoJson::new(profile, fps, layout, episodes, files),
    )?;
    let train_spans: Vec<EpisodeSpan> = episodes
        .iter()
        .filter(|e| e.split == Split::Train)
        .map(|e| span(e, tasks))
        .collect();
    write_json(
        &root.join(profile::STATS),
        &stats_json(train_stats, train_quantiles, &train_spans, fps),
    )?;
    let tasks_table = root.join(profile.tasks_table());
    write_table(
        &tasks_table,
        &tasks_batch(tasks).map_err(arrow_err(&tasks_table))?,
    )?;
    let stats_phase = super::timing::phase("episode stats");
    let per_episode = episode_stats(root, fps, layout, tasks, episodes, files, episode_moments)?;
    drop(stats_phase);
    let _table_phase = super::timing::phase("episodes table");
    let features: Vec<String> = layout
        .image_columns()
        .into_iter()
        .map(|c| c.0)
        .chain(layout.float_columns().into_iter().map(|c| c.0))
        .chain(INDEX_COLUMNS.iter().map(|&c| c.to_owned()))
        .collect();
    write_table(
        &episodes_table,
        &episodes_batch(episodes, &features, &per_episode).map_err(arrow_err(&episodes_table))?,
    )?;
    fs_err::write(root.join(profile::CARD), card(files, episodes, manifest))
        .map_err(file_err(FileOp::Write, root))?;
    Ok(())
}

/// Writes a small table as Parquet (zstd) or Arrow IPC, by extension.
pub(crate) fn write_table(path: &Path, batch: &RecordBatch) -> Result<(), ConvertError> {
    let file = fs_err::File::create(path).map_err(file_err(FileOp::Create, path))?;
    if TableFormat::of_path(path) == TableFormat::ArrowIpc {
        let mut w = arrow_ipc::writer::FileWriter::try_new(file, &batch.schema())
            .map_err(arrow_err(path))?;
        w.write(batch).map_err(arrow_err(path))?;
        w.finish().map_err(arrow_err(path))?;
    } else {
        let mut w = ArrowWriter::try_new(file, batch.schema(), Some(table_properties()))
            .map_err(pq_err(path))?;
        w.write(batch).map_err(pq_err(path))?;
        w.close().map_err(pq_err(path))?;
    }
    Ok(())
}

/// The rows of an episode, for the statistics of the bookkeeping columns (`tasks`: the dataset's, by
/// `task_index`).
#[must_use]
pub fn span(e: &EpisodeRow, tasks: &[String]) -> EpisodeSpan {
    EpisodeSpan {
        episode_index: e.episode_index,
        from: e.dataset_from_index,
        length: e.length.max(0) as u64,
        task_index: tasks.iter().position(|t| *t == e.task).unwrap_or(0) as i64,
    }
}

/// `meta/stats.json` from the train split's accumulators: moments, and quantiles from the image histograms and
/// the float summaries; and the bookkeeping columns (`timestamp`, `frame_index`, `episode_index`, `index`,
/// `task_index`) of the train episodes `train`, as LeRobot records them.
#[must_use]
pub fn stats_json(
    stats: &Moments,
    quantiles: &FloatSketches,
    train: &[EpisodeSpan],
    fps: u32,
) -> StatsJson {
    let mut out: StatsJson = stats
        .0
        .iter()
        .map(|(name, s)| {
            // Images (ours, and a mapped dataset's `observation.images.*`) keep per-channel histograms.
            let image = name == cols::IMAGE || !s.hist.is_empty();
            let q = if image {
                s.hist_quantiles()
            } else {
                quantiles.quantiles(name)
            };
            (name.clone(), s.to_feature_stats(image, q))
        })
        .collect();
    for (name, s) in index_column_stats(train, fps) {
        out.insert(name.to_owned(), s);
    }
    out
}

/// The statistics of each episode (in `episodes` order), as LeRobot keeps them in `meta/episodes`
/// (`stats/<feature>/<stat>`): the image's from the writer's moments, the float columns' from the writer's
/// moments and quantiles, or, where no quantiles were taken, read back from the data files
/// (the same numbers: a summary's quantiles depend only on the values it saw), the bookkeeping columns' from
/// where the episode is.
fn episode_stats(
    root: &Path,
    fps: u32,
    layout: &FrameLayout,
    tasks: &[String],
    episodes: &[EpisodeRow],
    files: &[DataFile],
    episode_moments: &[(&Moments, Option<&EpisodeQuantiles>)],
) -> Result<Vec<StatsJson>, ConvertError> {
    let float_names: Vec<String> = layout.float_columns().into_iter().map(|c| c.0).collect();
    let image_names: Vec<String> = layout.image_columns().into_iter().map(|c| c.0).collect();
    let read_back = if episode_moments.iter().all(|(_, q)| q.is_some()) {
        None
    } else {
        let paths: Vec<std::path::PathBuf> = files.iter().map(|f| root.join(&f.path)).collect();
        Some(episode_floats(&paths, &float_names)?)
    };
    Ok(episodes
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let mut out = StatsJson::new();
            let (moments, quantiles) = episode_moments
                .get(i)
                .map_or((None, None), |&(m, q)| (Some(m), q));
            for name in &image_names {
                if let Some(img) = moments.and_then(|m| m.0.get(name)) {
                    out.insert(
                        name.clone(),
                        img.to_feature_stats(true, img.hist_quantiles()),
                    );
                }
            }
            match (&read_back, moments, quantiles) {
                (None, Some(m), Some(q)) => {
                    for name in &float_names {
                        if let Some(s) = m.0.get(name) {
                            out.insert(name.clone(), s.to_feature_stats(false, q.get(name)));
                        }
                    }
                }
                _ => {
                    if let Some((m, q)) = read_back.as_ref().and_then(|f| f.get(&e.episode_index)) {
                        for name in &float_names {
                            if let Some(s) = m.0.get(name) {
                                out.insert(
                                    name.clone(),
                                    s.to_feature_stats(false, q.quantiles(name)),
                                );
                            }
                        }
                    }
                }
            }
            for (name, s) in index_column_stats(&[span(e, tasks)], fps) {
                out.insert(name.to_owned(), s);
            }
            out
        })
        .collect())
}

fn card(files: &[DataFile], episodes: &[EpisodeRow], manifest: &Manifest) -> String {
    let mut s = String::from("---\nconfigs:\n- config_name: default\n  data_files:\n");
    for split in Split::ALL {
        let paths: Vec<&str> = files
            .iter()
            .filter(|f| f.split == split)
            .map(|f| f.path.as_str())
            .collect();
        if paths.is_empty() {
            continue;
        }
        let _ = write!(s, "  - split: {}\n    path:\n", split.as_str());
        for p in paths {
            let _ = writeln!(s, "    - {p}");
        }
    }
    s += "tags:\n- LeRobot\n- snakefarm\n---\n\n# snakefarm dataset\n\n";
    let _ = write!(
        s,
        "LeRobot v3.0 layout, {} fps, {} frames in {} episodes. Splits are by episode, from SHA-256 of the \
         episode uid; normalisation statistics (`meta/stats.json`) are computed on the train split only.\n\n\
         | split | episodes | frames |\n|---|---|---|\n",
        manifest.fps, manifest.total_frames, manifest.total_episodes
    );
    for (split, n) in &manifest.episodes_per_split {
        let _ = writeln!(
            s,
            "| {split} | {n} | {} |",
            manifest.frames_per_split.get(split).copied().unwrap_or(0)
        );
    }
    s += "\n## Episode assignment\n\n| episode_index | episode_uid | split | length |\n|---|---|---|---|\n";
    for e in episodes {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            e.episode_index,
            e.uid,
            e.split.as_str(),
            e.length
        );
    }
    s
}
