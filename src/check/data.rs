//! Check, the data files: one pass over every data file, unit by unit — schema and metadata keys, images
//! (each decoded), indices and timestamps, row groups and file sizes — collecting the episodes found and the
//! train split's statistics for the rules of `stats` and `splits`.

use std::path::Path;

use arrow_array::Array as _;
use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_schema::Schema;
use parquet::file::metadata::ParquetMetaDataReader;
use rayon::prelude::*;

use super::target::{Target, same_type};
use super::{MAX_ROW_GROUP_BYTES, Problems, Rule, Scan, SeenEpisode};
use crate::convert::stats::{Moments, push_frames};
use crate::dataset::DatasetError;
use crate::dataset::dir;
use crate::layout::columns::{self as cols, timestamp_s};
use crate::layout::png::png_dimensions;
use crate::layout::profile::hf_file_split;
use crate::layout::stats::IMAGE_STATS_EVERY;
use crate::layout::{EpisodeRow, Profile, Split};

struct Cursor {
    next_index: i64,
    next_frame: i64,
}

pub(super) fn scan_data(ds: &Target, meta: Option<&[EpisodeRow]>, p: &mut Problems) -> Scan {
    let float_names = &ds.floats;
    let cap = ds.max_file_bytes;
    let mut scan = Scan::default();
    let mut cur = Cursor {
        next_index: 0,
        next_frame: 0,
    };
    let mut episode_stats = Moments::default();
    if ds.data_files.is_empty() {
        p.add(Rule::Layout, "data", "no data files");
    }
    for (fi, relpath) in ds.data_files.iter().enumerate() {
        let path = ds.root.join(relpath);
        let bytes = fs_err::metadata(&path).map_or(0, |m| m.len());
        let file_split = if ds.profile == Profile::Hf {
            let s = hf_file_split(relpath);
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
        let result = dir::for_each_unit(&path, |unit, batch| {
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
                float_names,
                p,
            );
            Ok::<(), DatasetError>(())
        });
        match result {
            Ok(schema) => check_schema(relpath, &schema, ds, p),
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

pub(super) fn flush_episode(scan: &mut Scan, episode_stats: &mut Moments) {
    if let Some(last) = scan.episodes.last()
        && last.split == Some(Split::Train)
    {
        scan.train_stats.merge(episode_stats);
    }
    *episode_stats = Moments::default();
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

fn check_schema(relpath: &str, schema: &Schema, ds: &Target, p: &mut Problems) {
    let expected = &ds.schema;
    // Ours in column order; another dataset's features come from `info.json`, whose order is not kept.
    let names = |s: &Schema| -> Vec<String> {
        let mut n: Vec<String> = s.fields().iter().map(|f| f.name().clone()).collect();
        if !ds.is_ours() {
            n.sort();
        }
        n
    };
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
            && !(if ds.is_ours() {
                g.data_type() == f.data_type()
            } else {
                same_type(g.data_type(), f.data_type())
            })
        {
            let rule = if f.data_type() == &cols::image_type() {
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
    let want: serde_json::Value = serde_json::from_str(
        expected
            .metadata()
            .get(cols::HUGGINGFACE_METADATA_KEY)
            .map_or(&cols::huggingface_metadata(), |v| v),
    )
    .expect("invariant: our JSON parses");
    let got = schema.metadata().get(cols::HUGGINGFACE_METADATA_KEY);
    if !ds.is_ours() {
        // LeRobot writes every feature there (`datasets` 4.x's form); what a loader needs is each image named.
        let features = got
            .and_then(|v| serde_json::from_str::<serde_json::Value>(v).ok())
            .and_then(|v| v.get("info")?.get("features").cloned());
        for (name, _) in &ds.images {
            let ty = features
                .as_ref()
                .and_then(|f| f.get(name)?.get("_type")?.as_str().map(str::to_owned));
            if ty.as_deref() != Some("Image") {
                p.add(
                    Rule::Schema,
                    relpath,
                    format!(
                        "the {:?} schema metadata does not name {name} an Image: datasets would not decode it",
                        cols::HUGGINGFACE_METADATA_KEY
                    ),
                );
            }
        }
        return;
    }
    match got {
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
    if ds.profile != Profile::Arrow && !schema.metadata().contains_key(cols::CONFIG_METADATA_KEY) {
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

fn check_images(relpath: &str, batch: &RecordBatch, ds: &Target, p: &mut Problems) {
    for (column, dims) in &ds.images {
        check_image_column(relpath, batch, column, *dims, ds.is_ours(), p);
    }
}

/// The images of one column; `ours`: the path must be null (LeRobot keeps the image's file name there).
fn check_image_column(
    relpath: &str,
    batch: &RecordBatch,
    column: &str,
    want: (u32, u32),
    ours: bool,
    p: &mut Problems,
) {
    let Some(img) = batch.column_by_name(column).and_then(|c| c.as_struct_opt()) else {
        return;
    };
    let (Some(bytes), Some(paths)) = (
        img.column_by_name("bytes")
            .and_then(|b| b.as_binary_opt::<i32>()),
        img.column_by_name("path"),
    ) else {
        return;
    };
    let index = batch
        .column_by_name(cols::INDEX)
        .and_then(|c| c.as_primitive_opt::<Int64Type>());
    // Every image is decoded (in parallel; the problems in row order): an image whose header is fine may still
    // not decode, and a loader fails on it wherever it is.
    let undecodable: Vec<Option<String>> = (0..batch.num_rows())
        .into_par_iter()
        .map(|r| {
            if img.is_null(r) || bytes.is_null(r) || png_dimensions(bytes.value(r)).is_none() {
                return None;
            }
            image::load_from_memory_with_format(bytes.value(r), image::ImageFormat::Png)
                .err()
                .map(|e| e.to_string())
        })
        .collect();
    for (r, undecodable) in undecodable.into_iter().enumerate() {
        if img.is_null(r) || bytes.is_null(r) {
            p.add(Rule::Image, relpath, format!("row {r}: no image bytes"));
            continue;
        }
        match png_dimensions(bytes.value(r)) {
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
        if let Some(e) = undecodable {
            let at = index.map_or_else(String::new, |i| format!(" (index {})", i.value(r)));
            p.add(
                Rule::Image,
                relpath,
                format!("row {r}{at}: the PNG does not decode: {e}"),
            );
        }
        if ours && paths.is_valid(r) {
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
    ds: &Target,
    relpath: &str,
    fi: usize,
    unit: usize,
    batch: &RecordBatch,
    file_split: Option<Split>,
    meta: Option<&[EpisodeRow]>,
    cur: &mut Cursor,
    scan: &mut Scan,
    episode_stats: &mut Moments,
    float_names: &[String],
    p: &mut Problems,
) {
    check_images(relpath, batch, ds, p);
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
        if task.value(r) < 0 {
            p.add(
                Rule::Indices,
                relpath,
                format!("row {r}: task_index {} is negative", task.value(r)),
            );
        }
        scan.max_task_index = scan.max_task_index.max(task.value(r));
        let row_uid = uid.map_or("", |u| u.value(r));
        let same = scan.episodes.last().is_some_and(|l| l.index == e);
        if !same {
            if r > start {
                push_segment(
                    ds,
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
                        "episode {e} appears again (first in {}): an episode's rows must be contiguous",
                        ds.data_files[prev.file]
                    ),
                );
            }
            // A row group of ours holds one episode (random access); LeRobot's tools write several per group.
            if ds.is_ours()
                && relpath.ends_with(".parquet")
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
            let meta_row = meta.and_then(|m| m.iter().find(|x| x.episode_index == e));
            let split = file_split.or_else(|| meta_row.map(|x| x.split));
            // Without the frame provenance columns, the uid is meta/episodes' alone.
            let episode_uid = match (uid, meta_row) {
                (None, Some(x)) => x.uid.clone(),
                _ => row_uid.to_owned(),
            };
            scan.episodes.push(SeenEpisode {
                index: e,
                uid: episode_uid,
                file: fi,
                units: vec![unit],
                from: i,
                rows: 0,
                split,
                task: task.value(r),
            });
            cur.next_frame = 0;
        }
        let ep = scan.episodes.last_mut().expect("invariant: pushed above");
        if ep.file != fi || !ep.units.contains(&unit) {
            // An episode above the row group bytes goes on in the next row groups of its file; never in
            // another file (`meta/episodes` names one).
            if ds.is_ours() && relpath.ends_with(".parquet") && ep.file != fi {
                p.add(
                    Rule::RowGroups,
                    relpath,
                    format!(
                        "episode {e} spans two data files ({} and this one)",
                        ds.data_files[ep.file]
                    ),
                );
            }
            if !ep.units.contains(&unit) {
                ep.units.push(unit);
            }
        }
        ep.rows += 1;
        if uid.is_some() && row_uid != ep.uid {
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
            let want = timestamp_s(f, ds.fps);
            if ts.value(r).to_bits() != want.to_bits() {
                p.add(
                    Rule::Timestamp,
                    relpath,
                    format!(
                        "row {r}: timestamp {} != frame_index {f} / fps {} = {want}",
                        ts.value(r),
                        ds.fps
                    ),
                );
            }
        } else {
            p.add(Rule::Schema, relpath, "no float32 timestamp column");
        }
    }
    if batch.num_rows() > start {
        push_segment(
            ds,
            relpath,
            &batch.slice(start, batch.num_rows() - start),
            episode_stats,
            float_names,
            scan,
        );
    }
}

/// Adds the rows of one episode to the statistics: ours as the converter computes them (train only); another
/// dataset's numeric columns over every episode and over the train ones (its `stats.json` is LeRobot's, whose
/// image statistics come from downsampled frames: see `stats`).
fn push_segment(
    ds: &Target,
    relpath: &str,
    batch: &RecordBatch,
    episode_stats: &mut Moments,
    float_names: &[String],
    scan: &mut Scan,
) {
    if ds.is_ours() {
        push_stats(relpath, batch, episode_stats, float_names, scan);
        return;
    }
    super::stats::push_numeric(&mut scan.all_numeric, batch, &ds.schema);
    if scan
        .episodes
        .last()
        .is_some_and(|e| e.split == Some(Split::Train))
    {
        super::stats::push_numeric(&mut scan.train_numeric, batch, &ds.schema);
    }
}

fn push_stats(
    relpath: &str,
    batch: &RecordBatch,
    episode_stats: &mut Moments,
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
