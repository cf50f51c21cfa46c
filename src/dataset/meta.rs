//! Dataset reader, metadata: `meta/info.json` (fps, features), `meta/stats.json` (normalisation) and the
//! episode table (`meta/episodes/**`, or for the `hf` profile rebuilt from the data files' own columns).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray as _;
use arrow_array::types::Int64Type;
use arrow_array::{Array as _, RecordBatch};
use arrow_schema::DataType;
use serde::{Deserialize, Serialize};

use super::error::{DatasetError, io_err};
use super::shard::Shard;
use crate::convert::Split;
use crate::schema::dataset::{self as cols, episodes as ep_cols};

/// One entry of `info.json` `features`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Option<Vec<String>>,
}

/// What `meta/info.json` says (or, for `hf`, what `manifest.json` and the schema say).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Frames per second; `None` only for an `hf` dataset without `manifest.json`.
    pub fps: Option<u32>,
    pub features: BTreeMap<String, Feature>,
    /// The data path template (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`); `None` for `hf`.
    pub data_path: Option<String>,
}

#[derive(Deserialize)]
struct InfoJson {
    fps: u32,
    features: BTreeMap<String, Feature>,
    data_path: String,
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DatasetError> {
    let text = fs_err::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|source| DatasetError::Json {
        path: path.to_owned(),
        source,
    })
}

/// Reads `meta/info.json`.
pub fn read_info(path: &Path) -> Result<Info, DatasetError> {
    let j: InfoJson = read_json(path)?;
    Ok(Info {
        fps: Some(j.fps),
        features: j.features,
        data_path: Some(j.data_path),
    })
}

/// Info of an `hf` dataset: fps and features from `manifest.json` when present, else the features from the
/// Arrow schema of the first data file (vector lengths only).
pub fn hf_info(root: &Path, schema: &arrow_schema::Schema) -> Result<Info, DatasetError> {
    let manifest = root.join("manifest.json");
    if manifest.exists() {
        let m: crate::convert::meta::Manifest = read_json(&manifest)?;
        let features = crate::convert::meta::features_json(&m.layout)
            .into_iter()
            .map(|(k, v)| {
                serde_json::from_value(v)
                    .map(|f| (k, f))
                    .map_err(|source| DatasetError::Json {
                        path: manifest.clone(),
                        source,
                    })
            })
            .collect::<Result<_, _>>()?;
        return Ok(Info {
            fps: Some(m.fps),
            features,
            data_path: None,
        });
    }
    let features = schema
        .fields()
        .iter()
        .map(|f| {
            let (dtype, shape) = match f.data_type() {
                DataType::FixedSizeList(_, n) => ("float32", vec![*n as usize]),
                DataType::Struct(_) => ("image", vec![]),
                DataType::Int64 => ("int64", vec![1]),
                DataType::Float32 => ("float32", vec![1]),
                DataType::Float64 => ("float64", vec![1]),
                DataType::Boolean => ("bool", vec![1]),
                _ => ("string", vec![1]),
            };
            (
                f.name().clone(),
                Feature {
                    dtype: dtype.to_owned(),
                    shape,
                    names: None,
                },
            )
        })
        .collect();
    Ok(Info {
        fps: None,
        features,
        data_path: None,
    })
}

/// Statistics of one feature from `meta/stats.json` (images: per channel).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    pub min: Vec<f32>,
    pub max: Vec<f32>,
    pub count: u64,
}

/// `meta/stats.json`, computed by `convert` on the train split only.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats(pub BTreeMap<String, FeatureStats>);

/// Flattens `[v, …]` or the image form `[[[v]], …]` to `[v, …]`.
fn flat(v: &serde_json::Value, out: &mut Vec<f32>) -> bool {
    match v {
        serde_json::Value::Number(n) => {
            out.push(n.as_f64().unwrap_or(f64::NAN) as f32);
            true
        }
        serde_json::Value::Array(a) => a.iter().all(|x| flat(x, out)),
        _ => false,
    }
}

/// Reads `meta/stats.json`.
pub fn read_stats(path: &Path) -> Result<Stats, DatasetError> {
    let j: BTreeMap<String, serde_json::Value> = read_json(path)?;
    let mut out = BTreeMap::new();
    for (name, s) in j {
        let get = |key: &str| -> Result<Vec<f32>, DatasetError> {
            let mut v = Vec::new();
            if s.get(key).is_some_and(|x| flat(x, &mut v)) {
                Ok(v)
            } else {
                Err(DatasetError::MissingField {
                    path: path.to_owned(),
                    field: format!("{name}.{key}"),
                })
            }
        };
        let count = get("count")?.first().copied().unwrap_or(0.0) as u64;
        out.insert(
            name.clone(),
            FeatureStats {
                mean: get("mean")?,
                std: get("std")?,
                min: get("min")?,
                max: get("max")?,
                count,
            },
        );
    }
    Ok(Stats(out))
}

/// One episode of the dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Episode {
    pub episode_index: i64,
    /// Frames (rows).
    pub length: u64,
    pub split: Split,
    /// The stable id the split was hashed from (empty if the table has none).
    pub episode_uid: String,
    /// `index` of the episode's first row and one past its last.
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
    /// The data file holding it (relative to the root, `/`-separated).
    pub file: String,
    /// Its first row within that file.
    pub row_in_file: u64,
}

/// Fills a data path template such as `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`.
#[must_use]
pub fn fill_template(template: &str, chunk_index: i64, file_index: i64) -> String {
    let mut s = template.to_owned();
    for (key, v) in [("chunk_index", chunk_index), ("file_index", file_index)] {
        for (pat, text) in [
            (format!("{{{key}:03d}}"), format!("{v:03}")),
            (format!("{{{key}}}"), v.to_string()),
        ] {
            s = s.replace(&pat, &text);
        }
    }
    s
}

fn i64_col(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<i64>, DatasetError> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| DatasetError::MissingColumn {
            path: path.to_owned(),
            column: name.to_owned(),
        })?;
    let a = col
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| DatasetError::ColumnType {
            column: name.to_owned(),
            expected: "int64",
            found: col.data_type().to_string(),
        })?;
    Ok(a.values().to_vec())
}

fn str_col(batch: &RecordBatch, name: &str) -> Option<Vec<String>> {
    let col = batch.column_by_name(name)?;
    let a = col.as_string_opt::<i32>()?;
    Some(
        (0..a.len())
            .map(|i| {
                if a.is_null(i) {
                    String::new()
                } else {
                    a.value(i).to_owned()
                }
            })
            .collect(),
    )
}

/// Every file under `dir` (recursively) with extension `ext`, sorted.
pub fn files_with_ext(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, DatasetError> {
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in fs_err::read_dir(&d).map_err(io_err(&d))? {
            let p = entry.map_err(io_err(&d))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == ext) {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Reads the episode table of a `lerobot` / `arrow` dataset (every `meta/episodes/**` file, in order).
pub fn read_episode_table(
    root: &Path,
    ext: &str,
    data_path: &str,
) -> Result<Vec<Episode>, DatasetError> {
    let files = files_with_ext(&root.join("meta/episodes"), ext)?;
    if files.is_empty() {
        return Err(DatasetError::Io {
            path: root.join("meta/episodes"),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no episode table"),
        });
    }
    let mut out = Vec::new();
    for path in files {
        let shard = Shard::open(&path)?;
        for unit in 0..shard.units() {
            let b = shard.read_unit(unit, &[])?;
            let ep = i64_col(&path, &b, ep_cols::EPISODE_INDEX)?;
            let len = i64_col(&path, &b, ep_cols::LENGTH)?;
            let from = i64_col(&path, &b, ep_cols::DATASET_FROM_INDEX)?;
            let to = i64_col(&path, &b, ep_cols::DATASET_TO_INDEX)?;
            let chunk = i64_col(&path, &b, ep_cols::DATA_CHUNK_INDEX)?;
            let file = i64_col(&path, &b, ep_cols::DATA_FILE_INDEX)?;
            let split = str_col(&b, ep_cols::SPLIT);
            let uid = str_col(&b, ep_cols::EPISODE_UID);
            for i in 0..b.num_rows() {
                let split = match split.as_ref().map(|s| s[i].as_str()) {
                    None => Split::Train,
                    Some(name) => Split::from_name(name).ok_or_else(|| DatasetError::BadValue {
                        path: path.clone(),
                        row: i,
                        field: "split",
                        value: name.to_owned(),
                    })?,
                };
                if len[i] < 0 || to[i] - from[i] != len[i] {
                    return Err(DatasetError::BadValue {
                        path: path.clone(),
                        row: i,
                        field: "length",
                        value: format!(
                            "{} (dataset_from_index {}, dataset_to_index {})",
                            len[i], from[i], to[i]
                        ),
                    });
                }
                out.push(Episode {
                    episode_index: ep[i],
                    length: len[i] as u64,
                    split,
                    episode_uid: uid.as_ref().map(|u| u[i].clone()).unwrap_or_default(),
                    dataset_from_index: from[i],
                    dataset_to_index: to[i],
                    file: fill_template(data_path, chunk[i], file[i]),
                    row_in_file: 0,
                });
            }
        }
    }
    place_in_files(&mut out);
    Ok(out)
}

/// Sets `row_in_file`: episodes of one file follow each other in `index` order.
fn place_in_files(episodes: &mut [Episode]) {
    episodes.sort_by_key(|e| (e.file.clone(), e.dataset_from_index));
    let mut at: BTreeMap<String, u64> = BTreeMap::new();
    for e in episodes.iter_mut() {
        let row = at.entry(e.file.clone()).or_insert(0);
        e.row_in_file = *row;
        *row += e.length;
    }
    episodes.sort_by_key(|e| e.episode_index);
}

/// The split of an `hf` data file, from its name (`{split}-NNNNN-of-NNNNN.parquet`).
#[must_use]
pub fn hf_split(rel: &str) -> Option<Split> {
    let name = rel.rsplit('/').next()?;
    Split::from_name(name.split('-').next()?)
}

/// Rebuilds the episode table of an `hf` dataset from `episode_index`, `index` and `episode_uid` of each file.
pub fn hf_episodes(shards: &[(String, Split, &Shard)]) -> Result<Vec<Episode>, DatasetError> {
    let mut out: Vec<Episode> = Vec::new();
    for (rel, split, shard) in shards {
        let path = shard.path();
        let mut row = 0u64;
        for unit in 0..shard.units() {
            let b = shard.read_unit(unit, &[cols::EPISODE_INDEX, cols::INDEX])?;
            let ep = i64_col(path, &b, cols::EPISODE_INDEX)?;
            let idx = i64_col(path, &b, cols::INDEX)?;
            let uid = if shard.schema().index_of(cols::EPISODE_UID).is_ok() {
                str_col(
                    &shard.read_unit(unit, &[cols::EPISODE_UID])?,
                    cols::EPISODE_UID,
                )
            } else {
                None
            };
            for i in 0..b.num_rows() {
                match out.last_mut() {
                    Some(e) if e.episode_index == ep[i] && &e.file == rel => {
                        e.length += 1;
                        e.dataset_to_index = idx[i] + 1;
                    }
                    _ => out.push(Episode {
                        episode_index: ep[i],
                        length: 1,
                        split: *split,
                        episode_uid: uid.as_ref().map(|u| u[i].clone()).unwrap_or_default(),
                        dataset_from_index: idx[i],
                        dataset_to_index: idx[i] + 1,
                        file: rel.clone(),
                        row_in_file: row,
                    }),
                }
                row += 1;
            }
        }
    }
    out.sort_by_key(|e| e.episode_index);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn template_is_filled_like_python_format() {
        assert_eq!(
            fill_template(cols::DATA_PATH_TEMPLATE, 0, 12),
            "data/chunk-000/file-012.parquet"
        );
        assert_eq!(
            fill_template("d/{chunk_index}/{file_index}.arrow", 3, 4),
            "d/3/4.arrow"
        );
    }

    #[test]
    fn hf_split_comes_from_the_file_name() {
        assert_eq!(
            hf_split("data/validation-00000-of-00002.parquet"),
            Some(Split::Validation)
        );
        assert_eq!(
            hf_split("data/train-00001-of-00002.parquet"),
            Some(Split::Train)
        );
        assert_eq!(hf_split("data/other.parquet"), None);
    }

    #[test]
    fn episodes_are_placed_in_index_order_within_a_file() {
        let ep = |i: i64, from: i64, len: u64, file: &str| Episode {
            episode_index: i,
            length: len,
            split: Split::Train,
            episode_uid: String::new(),
            dataset_from_index: from,
            dataset_to_index: from + len as i64,
            file: file.into(),
            row_in_file: 99,
        };
        let mut v = vec![ep(1, 10, 5, "a"), ep(0, 0, 10, "a"), ep(2, 15, 7, "b")];
        place_in_files(&mut v);
        let rows: Vec<(i64, u64)> = v.iter().map(|e| (e.episode_index, e.row_in_file)).collect();
        assert_eq!(rows, vec![(0, 0), (1, 10), (2, 0)]);
    }

    #[test]
    fn stats_flatten_image_and_vector_forms() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("stats.json");
        fs_err::write(
            &p,
            r#"{"observation.image": {"mean": [[[0.5]], [[0.25]], [[1.0]]], "std": [[[0.1]], [[0.2]], [[0.3]]],
                 "min": [[[0]], [[0]], [[0]]], "max": [[[1]], [[1]], [[1]]], "count": [7]},
                "action": {"mean": [1, 2], "std": [3, 4], "min": [0, 0], "max": [5, 5], "count": [3]}}"#,
        )
        .unwrap();
        let s = read_stats(&p).unwrap();
        assert_eq!(s.0["observation.image"].mean, vec![0.5, 0.25, 1.0]);
        assert_eq!(s.0["observation.image"].count, 7);
        assert_eq!(s.0["action"].std, vec![3.0, 4.0]);
        fs_err::write(&p, r#"{"action": {"mean": [1], "count": [2]}}"#).unwrap();
        let err = read_stats(&p).unwrap_err().to_string();
        assert!(err.contains("action.std"), "{err}");
    }
}
