//! Convert, stage 6: the dataset's metadata — `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet` (with
//! pandas index metadata), `meta/episodes/chunk-000/file-000.parquet`, the `README.md` card with `configs:`, and
//! `manifest.json` (config + counts), as DATASET.md lays them out.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Int64Array, ListArray, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use serde::{Deserialize, Serialize};

use super::assemble::{DataFile, PlacedEpisode};
use super::config::Profile;
use super::error::{ConvertError, arrow_err, io_err, pq_err};
use super::join::JoinCounts;
use super::quantile::FloatSketches;
use super::split::Split;
use super::stats::FeatureStats;
use super::worker::Damage;
use crate::schema::dataset::{self as cols, FrameLayout, episodes as ep_cols, tasks as task_cols};

/// What `manifest.json` holds: how the dataset was made and what is in it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub snakefarm_version: String,
    pub profile: Profile,
    pub fps: u32,
    pub layout: FrameLayout,
    pub config: serde_json::Value,
    pub total_frames: u64,
    pub total_episodes: u64,
    pub frames_per_split: std::collections::BTreeMap<String, u64>,
    pub episodes_per_split: std::collections::BTreeMap<String, u64>,
    pub counts: JoinCounts,
    pub damaged_inputs: Vec<(String, Damage)>,
    pub files: Vec<DataFile>,
}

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
    episodes: &[PlacedEpisode],
    files: &[DataFile],
    train_stats: &FeatureStats,
    train_quantiles: &FloatSketches,
    manifest: &Manifest,
) -> Result<(), ConvertError> {
    write_json(&root.join("manifest.json"), manifest)?;
    if profile == Profile::Hf {
        return Ok(());
    }
    let meta = root.join("meta");
    fs_err::create_dir_all(meta.join("episodes/chunk-000")).map_err(io_err(&meta))?;
    write_json(
        &meta.join("info.json"),
        &info_json(profile, fps, layout, episodes, files),
    )?;
    write_json(
        &meta.join("stats.json"),
        &stats_json(train_stats, train_quantiles),
    )?;
    let ext = if profile == Profile::Arrow {
        "arrow"
    } else {
        "parquet"
    };
    write_table(&meta.join(format!("tasks.{ext}")), &tasks_batch(task)?)?;
    write_table(
        &meta.join(format!("episodes/chunk-000/file-000.{ext}")),
        &episodes_batch(episodes, task)?,
    )?;
    fs_err::write(root.join("README.md"), card(files, episodes, manifest)).map_err(io_err(root))?;
    Ok(())
}

/// Writes a small table as Parquet (zstd) or Arrow IPC, by extension.
pub fn write_table(path: &Path, batch: &RecordBatch) -> Result<(), ConvertError> {
    let file = fs_err::File::create(path).map_err(io_err(path))?;
    if path.extension().is_some_and(|e| e == "arrow") {
        let mut w = arrow_ipc::writer::FileWriter::try_new(file, &batch.schema())
            .map_err(arrow_err(path))?;
        w.write(batch).map_err(arrow_err(path))?;
        w.finish().map_err(arrow_err(path))?;
    } else {
        let props = parquet::file::properties::WriterProperties::builder()
            .set_compression(parquet::basic::Compression::ZSTD(
                parquet::basic::ZstdLevel::default(),
            ))
            .build();
        let mut w =
            ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(pq_err(path))?;
        w.write(batch).map_err(pq_err(path))?;
        w.close().map_err(pq_err(path))?;
    }
    Ok(())
}

/// `meta/tasks.parquet`: `task_index` and the pandas index column `task` (LeRobot reads it with pandas).
pub fn tasks_batch(task: &str) -> Result<RecordBatch, ConvertError> {
    let pandas = serde_json::json!({
        "index_columns": [task_cols::TASK],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": task_cols::TASK_INDEX, "field_name": task_cols::TASK_INDEX, "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": task_cols::TASK, "field_name": task_cols::TASK, "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "snakefarm", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let schema = Schema::new_with_metadata(
        vec![
            Field::new(task_cols::TASK_INDEX, DataType::Int64, true),
            Field::new(task_cols::TASK, DataType::Utf8, true),
        ],
        HashMap::from([("pandas".to_owned(), pandas.to_string())]),
    );
    RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from(vec![0i64])),
            Arc::new(StringArray::from(vec![task])),
        ],
    )
    .map_err(arrow_err(Path::new("meta/tasks.parquet")))
}

/// `meta/episodes/chunk-000/file-000.parquet`: one row per episode.
pub fn episodes_batch(episodes: &[PlacedEpisode], task: &str) -> Result<RecordBatch, ConvertError> {
    let i64s = |f: &dyn Fn(&PlacedEpisode) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(episodes.iter().map(f)))
    };
    let strs = |f: &dyn Fn(&PlacedEpisode) -> String| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(episodes.iter().map(f)))
    };
    let tasks =
        ListArray::from_iter_primitive::<arrow_array::types::Int32Type, _, _>(std::iter::empty::<
            Option<Vec<Option<i32>>>,
        >());
    drop(tasks);
    let task_values = StringArray::from_iter_values(std::iter::repeat_n(task, episodes.len()));
    let offsets = arrow_buffer::OffsetBuffer::from_lengths(std::iter::repeat_n(1, episodes.len()));
    let item = Arc::new(Field::new("item", DataType::Utf8, true));
    let tasks: ArrayRef = Arc::new(ListArray::new(
        item.clone(),
        offsets,
        Arc::new(task_values),
        None,
    ));
    let fields = vec![
        Field::new(ep_cols::EPISODE_INDEX, DataType::Int64, false),
        Field::new(ep_cols::TASKS, DataType::List(item), false),
        Field::new(ep_cols::LENGTH, DataType::Int64, false),
        Field::new(ep_cols::DATA_CHUNK_INDEX, DataType::Int64, false),
        Field::new(ep_cols::DATA_FILE_INDEX, DataType::Int64, false),
        Field::new(ep_cols::DATASET_FROM_INDEX, DataType::Int64, false),
        Field::new(ep_cols::DATASET_TO_INDEX, DataType::Int64, false),
        Field::new(ep_cols::META_CHUNK_INDEX, DataType::Int64, false),
        Field::new(ep_cols::META_FILE_INDEX, DataType::Int64, false),
        Field::new(ep_cols::SPLIT, DataType::Utf8, false),
        Field::new(ep_cols::EPISODE_UID, DataType::Utf8, false),
        Field::new(ep_cols::SEED, DataType::Int64, true),
        Field::new(ep_cols::SOURCE, DataType::Utf8, false),
    ];
    let columns = vec![
        i64s(&|e| e.episode_index),
        tasks,
        i64s(&|e| e.length),
        i64s(&|e| e.chunk_index),
        i64s(&|e| e.file_index),
        i64s(&|e| e.dataset_from_index),
        i64s(&|e| e.dataset_to_index),
        i64s(&|_| 0),
        i64s(&|_| 0),
        strs(&|e| e.split.as_str().to_owned()),
        strs(&|e| e.uid.clone()),
        Arc::new(Int64Array::from(
            episodes.iter().map(|e| e.seed).collect::<Vec<_>>(),
        )),
        strs(&|e| e.source.clone()),
    ];
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .map_err(arrow_err(Path::new("meta/episodes")))
}

/// The LeRobot feature of every frame column.
#[must_use]
pub fn features_json(layout: &FrameLayout) -> serde_json::Map<String, serde_json::Value> {
    let mut f = serde_json::Map::new();
    f.insert(
        cols::IMAGE.into(),
        serde_json::json!({"dtype": "image", "shape": [layout.image_height_px, layout.image_width_px, 3], "names": ["height", "width", "channels"]}),
    );
    for (name, len, names) in layout.float_columns() {
        f.insert(
            name,
            serde_json::json!({"dtype": "float32", "shape": [len], "names": names}),
        );
    }
    for (name, dtype) in [
        (cols::TIMESTAMP, "float32"),
        (cols::FRAME_INDEX, "int64"),
        (cols::EPISODE_INDEX, "int64"),
        (cols::INDEX, "int64"),
        (cols::TASK_INDEX, "int64"),
        (cols::EPISODE_UID, "string"),
        (cols::SIM_TIME_NS, "int64"),
    ] {
        f.insert(
            name.into(),
            serde_json::json!({"dtype": dtype, "shape": [1], "names": null}),
        );
    }
    f
}

fn info_json(
    profile: Profile,
    fps: u32,
    layout: &FrameLayout,
    episodes: &[PlacedEpisode],
    files: &[DataFile],
) -> serde_json::Value {
    let n_train = episodes.iter().filter(|e| e.split == Split::Train).count();
    let total_frames: i64 = episodes.iter().map(|e| e.length).sum();
    let mut splits = serde_json::Map::new();
    splits.insert("train".into(), format!("0:{n_train}").into());
    if n_train < episodes.len() {
        splits.insert(
            "validation".into(),
            format!("{n_train}:{}", episodes.len()).into(),
        );
    }
    let data_mb = files
        .iter()
        .map(|f| f.bytes)
        .max()
        .unwrap_or(0)
        .div_ceil(1_000_000)
        .max(1);
    serde_json::json!({
        "codebase_version": cols::CODEBASE_VERSION,
        "robot_type": "snake",
        "total_episodes": episodes.len(),
        "total_frames": total_frames,
        "total_tasks": 1,
        "chunks_size": cols::CHUNKS_SIZE,
        "data_files_size_in_mb": data_mb.max(100),
        "video_files_size_in_mb": 500,
        "fps": fps,
        "splits": splits,
        "data_path": if profile == Profile::Arrow { cols::DATA_PATH_TEMPLATE_ARROW } else { cols::DATA_PATH_TEMPLATE },
        "video_path": null,
        "features": features_json(layout),
    })
}

/// `meta/stats.json` from the train split's accumulators: moments, and quantiles from the image histograms and
/// the float summaries.
#[must_use]
pub fn stats_json(stats: &FeatureStats, quantiles: &FloatSketches) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for (name, s) in &stats.0 {
        let image = name == cols::IMAGE;
        let q = if image {
            s.hist_quantiles()
        } else {
            quantiles.quantiles(name)
        };
        m.insert(name.clone(), s.to_json(image, q));
    }
    serde_json::Value::Object(m)
}

fn card(files: &[DataFile], episodes: &[PlacedEpisode], manifest: &Manifest) -> String {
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
