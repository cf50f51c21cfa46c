//! Convert, stage 6: the dataset's metadata — `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet` (with
//! pandas index metadata), `meta/episodes/chunk-000/file-000.parquet`, the `README.md` card with `configs:`, and
//! `manifest.json` (config + counts), as DATASET.md lays them out.

use std::fmt::Write as _;
use std::path::Path;

use arrow_array::RecordBatch;
use parquet::arrow::ArrowWriter;
use serde::Serialize;

use super::error::{ConvertError, arrow_err, io_err, pq_err};
use super::quantile::FloatSketches;
use super::stats::Moments;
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
    fs_err::write(path, text + "\n").map_err(io_err(path))
}

/// Writes every metadata file of the profile.
pub fn write_meta(
    root: &Path,
    profile: Profile,
    fps: u32,
    layout: &FrameLayout,
    task: &str,
    episodes: &[EpisodeRow],
    files: &[DataFile],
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
    fs_err::create_dir_all(episodes_dir).map_err(io_err(&meta))?;
    write_json(
        &root.join(profile::INFO),
        &InfoJson::new(profile, fps, layout, episodes, files),
    )?;
    write_json(
        &root.join(profile::STATS),
        &stats_json(train_stats, train_quantiles),
    )?;
    let tasks = root.join(profile.tasks_table());
    write_table(&tasks, &tasks_batch(task).map_err(arrow_err(&tasks))?)?;
    write_table(
        &episodes_table,
        &episodes_batch(episodes, task).map_err(arrow_err(&episodes_table))?,
    )?;
    fs_err::write(root.join(profile::CARD), card(files, episodes, manifest))
        .map_err(io_err(root))?;
    Ok(())
}

/// Writes a small table as Parquet (zstd) or Arrow IPC, by extension.
pub fn write_table(path: &Path, batch: &RecordBatch) -> Result<(), ConvertError> {
    let file = fs_err::File::create(path).map_err(io_err(path))?;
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

/// `meta/stats.json` from the train split's accumulators: moments, and quantiles from the image histograms and
/// the float summaries.
#[must_use]
pub fn stats_json(stats: &Moments, quantiles: &FloatSketches) -> StatsJson {
    stats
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
        .collect()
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
