//! Layout, `meta/episodes` and `meta/tasks`: one row per episode (where its rows are, its statistics as LeRobot
//! keeps them, its split, uid, seed, source and task, and the values `generate` drew for it) and the tasks,
//! with the Arrow schemas both tables are written in. Written by `convert` and `merge`, read by the dataset
//! reader (and so by `check` and `merge`).
//! Columns: `docs/dataset-format.md`.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder};
use arrow_array::cast::AsArray as _;
use arrow_array::{
    Array, ArrayRef, Float64Array, Int64Array, ListArray, RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{ArrowError, DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use super::columns::{episodes as ep_cols, tasks as task_cols};
use super::split::Split;
use super::stats::{FeatureStats, StatValues, StatsJson};

/// One row of `meta/episodes`: an episode as placed in the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    pub episode_index: i64,
    pub uid: String,
    /// The simulation seed from the recording's metadata: any `u64` (`uint64` column, null when absent).
    pub seed: Option<u64>,
    pub source: String,
    pub split: Split,
    pub length: i64,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
    pub chunk_index: i64,
    pub file_index: i64,
    /// The episode's task: the text of its row of `meta/tasks` (LeRobot's `tasks` list holds this one).
    #[serde(default)]
    pub task: String,
    /// The values domain randomisation drew for the episode (`rand.*` keys of its recording's metadata): one
    /// `meta/episodes` column per key, named as the key.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub drawn: BTreeMap<String, DrawnValue>,
}

/// The dataset's tasks (`meta/tasks`, by `task_index`) from its episodes' tasks in dataset order: each text
/// once, numbered in order of first appearance; and each episode's `task_index`.
#[must_use]
pub fn task_table<'a>(episode_tasks: impl IntoIterator<Item = &'a str>) -> (Vec<String>, Vec<i64>) {
    let mut tasks: Vec<String> = Vec::new();
    let mut index_of: HashMap<&'a str, i64> = HashMap::new();
    let indexes = episode_tasks
        .into_iter()
        .map(|t| {
            *index_of.entry(t).or_insert_with(|| {
                tasks.push(t.to_owned());
                tasks.len() as i64 - 1
            })
        })
        .collect();
    (tasks, indexes)
}

/// Prefix of the `meta/episodes` columns of drawn values (`rand.<group>.<name>`, as `generate` keys them).
pub const DRAWN_PREFIX: &str = "rand.";

/// One drawn value, typed as its column: `uint64`, `float64` or `string`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum DrawnValue {
    U64(u64),
    F64(f64),
    Text(String),
}

impl DrawnValue {
    /// The Arrow type of its column.
    #[must_use]
    pub fn data_type(&self) -> DataType {
        match self {
            DrawnValue::U64(_) => DataType::UInt64,
            DrawnValue::F64(_) => DataType::Float64,
            DrawnValue::Text(_) => DataType::Utf8,
        }
    }
}

/// The drawn-value columns of `episodes`: every key any episode has, in name order, with its type; an error
/// names a key whose values have two types.
pub fn drawn_columns(episodes: &[EpisodeRow]) -> Result<Vec<(String, DataType)>, ArrowError> {
    let mut out: BTreeMap<&str, DataType> = BTreeMap::new();
    for e in episodes {
        for (key, value) in &e.drawn {
            let t = value.data_type();
            match out.get(key.as_str()) {
                Some(prev) if *prev != t => {
                    return Err(ArrowError::InvalidArgumentError(format!(
                        "drawn value {key} is {prev} in one episode and {t} in episode {}",
                        e.uid
                    )));
                }
                Some(_) => {}
                None => {
                    out.insert(key, t);
                }
            }
        }
    }
    Ok(out.into_iter().map(|(k, t)| (k.to_owned(), t)).collect())
}

/// One drawn-value column (null where an episode lacks the key).
fn drawn_array(episodes: &[EpisodeRow], key: &str, t: &DataType) -> ArrayRef {
    fn get<'a>(e: &'a EpisodeRow, key: &str) -> Option<&'a DrawnValue> {
        e.drawn.get(key)
    }
    match t {
        DataType::UInt64 => Arc::new(
            episodes
                .iter()
                .map(|e| match get(e, key) {
                    Some(DrawnValue::U64(v)) => Some(*v),
                    _ => None,
                })
                .collect::<UInt64Array>(),
        ),
        DataType::Float64 => Arc::new(
            episodes
                .iter()
                .map(|e| match get(e, key) {
                    Some(DrawnValue::F64(v)) => Some(*v),
                    _ => None,
                })
                .collect::<Float64Array>(),
        ),
        _ => Arc::new(
            episodes
                .iter()
                .map(|e| match get(e, key) {
                    Some(DrawnValue::Text(v)) => Some(v.as_str()),
                    _ => None,
                })
                .collect::<StringArray>(),
        ),
    }
}

/// The drawn values of row `row` of a `meta/episodes` batch: its non-null `rand.*` columns of type `uint64`,
/// `float64` or `string` (a column of another type is left out; `check` reports it).
#[must_use]
pub fn read_drawn(batch: &RecordBatch, row: usize) -> BTreeMap<String, DrawnValue> {
    let mut out = BTreeMap::new();
    for (field, col) in batch.schema().fields().iter().zip(batch.columns()) {
        if !field.name().starts_with(DRAWN_PREFIX) || !col.is_valid(row) {
            continue;
        }
        let value = match col.data_type() {
            DataType::UInt64 => DrawnValue::U64(
                col.as_primitive::<arrow_array::types::UInt64Type>()
                    .value(row),
            ),
            DataType::Float64 => DrawnValue::F64(
                col.as_primitive::<arrow_array::types::Float64Type>()
                    .value(row),
            ),
            DataType::Utf8 => DrawnValue::Text(col.as_string::<i32>().value(row).to_owned()),
            _ => continue,
        };
        out.insert(field.name().clone(), value);
    }
    out
}

/// The `item` field of the `tasks` list column.
fn task_item() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Utf8, true))
}

/// The statistics of a per-episode `stats/<feature>/<stat>` column, in LeRobot's order.
pub const EPISODE_STAT_KEYS: [&str; 10] = [
    "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
];

/// The name of the `meta/episodes` column of `stat` of `feature`: `stats/<feature>/<stat>`, as LeRobot names it.
#[must_use]
pub fn stat_column(feature: &str, stat: &str) -> String {
    format!("stats/{feature}/{stat}")
}

fn list_of(t: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", t, true)))
}

/// The Arrow type of a statistic as LeRobot writes it: `count` as `list<int64>`, a vector's values as
/// `list<double>`, an image's per channel as `list<list<list<double>>>` (shape (3, 1, 1)).
fn stat_type(stat: &str, per_channel: bool) -> DataType {
    if stat == "count" {
        list_of(DataType::Int64)
    } else if per_channel {
        list_of(list_of(list_of(DataType::Float64)))
    } else {
        list_of(DataType::Float64)
    }
}

/// The features of the per-episode statistics and whether each is per channel (an image), in the order of
/// `features` (the data's columns): those the first episode has statistics of.
fn stat_features(features: &[String], stats: &[StatsJson]) -> Vec<(String, bool)> {
    let Some(first) = stats.first() else {
        return Vec::new();
    };
    features
        .iter()
        .filter_map(|f| {
            first
                .get(f)
                .map(|s| (f.clone(), matches!(s.mean, StatValues::PerChannel(_))))
        })
        .collect()
}

/// The Arrow schema of `meta/episodes`, with the `stats/<feature>/<stat>` columns of `stat_features`
/// (feature, per channel) after `dataset_to_index`, where LeRobot has them, and the nullable drawn-value
/// columns `drawn` (name, type) last.
#[must_use]
pub fn episodes_schema(stat_features: &[(String, bool)], drawn: &[(String, DataType)]) -> Schema {
    let mut fields = vec![
        Field::new(ep_cols::EPISODE_INDEX, DataType::Int64, false),
        Field::new(ep_cols::TASKS, DataType::List(task_item()), false),
        Field::new(ep_cols::LENGTH, DataType::Int64, false),
        Field::new(ep_cols::DATA_CHUNK_INDEX, DataType::Int64, false),
        Field::new(ep_cols::DATA_FILE_INDEX, DataType::Int64, false),
        Field::new(ep_cols::DATASET_FROM_INDEX, DataType::Int64, false),
        Field::new(ep_cols::DATASET_TO_INDEX, DataType::Int64, false),
    ];
    for (feature, per_channel) in stat_features {
        for stat in EPISODE_STAT_KEYS {
            fields.push(Field::new(
                stat_column(feature, stat),
                stat_type(stat, *per_channel),
                true,
            ));
        }
    }
    fields.extend([
        Field::new(ep_cols::META_CHUNK_INDEX, DataType::Int64, false),
        Field::new(ep_cols::META_FILE_INDEX, DataType::Int64, false),
        Field::new(ep_cols::SPLIT, DataType::Utf8, false),
        Field::new(ep_cols::EPISODE_UID, DataType::Utf8, false),
        Field::new(ep_cols::SEED, DataType::UInt64, true),
        Field::new(ep_cols::SOURCE, DataType::Utf8, false),
    ]);
    for (name, t) in drawn {
        fields.push(Field::new(name, t.clone(), true));
    }
    Schema::new(fields)
}

/// One statistic of every episode as a column of [`stat_type`] (null where an episode lacks it).
fn stat_array(stats: &[StatsJson], feature: &str, stat: &str, per_channel: bool) -> ArrayRef {
    let get = |s: &StatsJson| -> Option<Vec<f64>> {
        let f: &FeatureStats = s.get(feature)?;
        match stat {
            "min" => Some(f.min.values()),
            "max" => Some(f.max.values()),
            "mean" => Some(f.mean.values()),
            "std" => Some(f.std.values()),
            key => f.quantile(key).map(StatValues::values),
        }
    };
    if stat == "count" {
        let mut b = ListBuilder::new(Int64Builder::new()).with_field(Arc::new(Field::new(
            "item",
            DataType::Int64,
            true,
        )));
        for s in stats {
            match s.get(feature) {
                Some(f) => {
                    b.values().append_value(f.count[0] as i64);
                    b.append(true);
                }
                None => b.append(false),
            }
        }
        return Arc::new(b.finish());
    }
    let item = |t: DataType| Arc::new(Field::new("item", t, true));
    if per_channel {
        let inner = ListBuilder::new(Float64Builder::new()).with_field(item(DataType::Float64));
        let middle = ListBuilder::new(inner).with_field(item(list_of(DataType::Float64)));
        let mut b = ListBuilder::new(middle).with_field(item(list_of(list_of(DataType::Float64))));
        for s in stats {
            match get(s) {
                Some(values) => {
                    for v in values {
                        let middle = b.values();
                        middle.values().values().append_value(v);
                        middle.values().append(true);
                        middle.append(true);
                    }
                    b.append(true);
                }
                None => b.append(false),
            }
        }
        return Arc::new(b.finish());
    }
    let mut b = ListBuilder::new(Float64Builder::new()).with_field(item(DataType::Float64));
    for s in stats {
        match get(s) {
            Some(values) => {
                b.values().append_slice(&values);
                b.append(true);
            }
            None => b.append(false),
        }
    }
    Arc::new(b.finish())
}

/// `meta/episodes/chunk-000/file-000`: one row per episode, each with its task and its statistics
/// (`stats`, one per episode, in the same order; the features in the order of `features`, the data's columns).
pub fn episodes_batch(
    episodes: &[EpisodeRow],
    features: &[String],
    stats: &[StatsJson],
) -> Result<RecordBatch, ArrowError> {
    let i64s = |f: &dyn Fn(&EpisodeRow) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(episodes.iter().map(f)))
    };
    let strs = |f: &dyn Fn(&EpisodeRow) -> String| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(episodes.iter().map(f)))
    };
    let task_values = StringArray::from_iter_values(episodes.iter().map(|e| e.task.as_str()));
    let offsets = arrow_buffer::OffsetBuffer::from_lengths(std::iter::repeat_n(1, episodes.len()));
    let tasks: ArrayRef = Arc::new(ListArray::new(
        task_item(),
        offsets,
        Arc::new(task_values),
        None,
    ));
    let stat_features = if stats.len() == episodes.len() {
        stat_features(features, stats)
    } else {
        Vec::new()
    };
    let mut columns = vec![
        i64s(&|e| e.episode_index),
        tasks,
        i64s(&|e| e.length),
        i64s(&|e| e.chunk_index),
        i64s(&|e| e.file_index),
        i64s(&|e| e.dataset_from_index),
        i64s(&|e| e.dataset_to_index),
    ];
    for (feature, per_channel) in &stat_features {
        for stat in EPISODE_STAT_KEYS {
            columns.push(stat_array(stats, feature, stat, *per_channel));
        }
    }
    columns.extend([
        i64s(&|_| 0),
        i64s(&|_| 0),
        strs(&|e| e.split.as_str().to_owned()),
        strs(&|e| e.uid.clone()),
        Arc::new(UInt64Array::from(
            episodes.iter().map(|e| e.seed).collect::<Vec<_>>(),
        )),
        strs(&|e| e.source.clone()),
    ]);
    let drawn = drawn_columns(episodes)?;
    for (key, t) in &drawn {
        columns.push(drawn_array(episodes, key, t));
    }
    RecordBatch::try_new(Arc::new(episodes_schema(&stat_features, &drawn)), columns)
}

/// The `pandas` schema metadata of `meta/tasks`: `task` is the index column (LeRobot reads the table with
/// pandas; without it LeRobot returns `task = 0` instead of the text).
#[must_use]
pub fn tasks_pandas_metadata() -> serde_json::Value {
    serde_json::json!({
        "index_columns": [task_cols::TASK],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": task_cols::TASK_INDEX, "field_name": task_cols::TASK_INDEX, "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": task_cols::TASK, "field_name": task_cols::TASK, "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "snakefarm", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    })
}

/// The schema metadata key of the pandas metadata.
pub const PANDAS_METADATA_KEY: &str = "pandas";

/// `meta/tasks`: `task_index` (0..) and the pandas index column `task`, one row per task.
pub fn tasks_batch(tasks: &[String]) -> Result<RecordBatch, ArrowError> {
    let schema = Schema::new_with_metadata(
        vec![
            Field::new(task_cols::TASK_INDEX, DataType::Int64, true),
            Field::new(task_cols::TASK, DataType::Utf8, true),
        ],
        HashMap::from([(
            PANDAS_METADATA_KEY.to_owned(),
            tasks_pandas_metadata().to_string(),
        )]),
    );
    RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
            Arc::new(StringArray::from_iter_values(tasks)),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(index: i64, drawn: &[(&str, DrawnValue)]) -> EpisodeRow {
        EpisodeRow {
            episode_index: index,
            uid: format!("e{index}"),
            seed: None,
            source: String::new(),
            split: Split::Train,
            length: 1,
            dataset_from_index: index,
            dataset_to_index: index + 1,
            chunk_index: 0,
            file_index: 0,
            task: "t".to_owned(),
            drawn: drawn
                .iter()
                .map(|(k, v)| ((*k).to_owned(), v.clone()))
                .collect(),
        }
    }

    #[test]
    fn drawn_values_are_typed_nullable_columns_that_read_back() {
        let rows = [
            row(
                0,
                &[
                    ("rand.a.n", DrawnValue::U64(u64::MAX)),
                    ("rand.a.x", DrawnValue::F64(0.1)),
                    ("rand.b.kind", DrawnValue::Text("box".into())),
                ],
            ),
            row(1, &[("rand.a.x", DrawnValue::F64(-2.5))]),
        ];
        let batch = episodes_batch(&rows, &[], &[]).unwrap();
        let schema = batch.schema();
        let tail: Vec<(&str, &DataType, bool)> = schema.fields()[schema.fields().len() - 3..]
            .iter()
            .map(|f| (f.name().as_str(), f.data_type(), f.is_nullable()))
            .collect();
        assert_eq!(
            tail,
            [
                ("rand.a.n", &DataType::UInt64, true),
                ("rand.a.x", &DataType::Float64, true),
                ("rand.b.kind", &DataType::Utf8, true),
            ]
        );
        assert_eq!(read_drawn(&batch, 0), rows[0].drawn);
        assert_eq!(read_drawn(&batch, 1), rows[1].drawn);
        let clash = [
            row(0, &[("rand.a.x", DrawnValue::F64(1.0))]),
            row(1, &[("rand.a.x", DrawnValue::U64(1))]),
        ];
        assert!(episodes_batch(&clash, &[], &[]).is_err());
        // Without drawn values the schema is as before.
        let plain = episodes_batch(&[row(0, &[])], &[], &[]).unwrap();
        assert_eq!(
            plain.schema().fields().last().unwrap().name(),
            ep_cols::SOURCE
        );
    }
}
