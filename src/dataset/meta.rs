//! Dataset reader, metadata: `meta/info.json` (fps, features), `meta/stats.json` (normalisation) and the
//! episode table (`meta/episodes/**`, or for the `hf` profile rebuilt from the data files' own columns).

use std::collections::BTreeMap;
use std::path::Path;

use arrow_array::cast::AsArray as _;
use arrow_array::{Array as _, RecordBatch};
use arrow_schema::DataType;
use serde::{Deserialize, Serialize};

use super::dir::{i64_column, read_json};
use super::error::DatasetError;
use super::shard::Shard;
use crate::layout::columns::{self as cols, episodes as ep_cols};
use crate::layout::info::{Feature, InfoJson};
use crate::layout::profile::{self, fill_template};
use crate::layout::stats::StatsJson;
use crate::layout::{Manifest, Split};

/// What `meta/info.json` says (or, for `hf`, what `manifest.json` and the schema say).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Frames per second; `None` only for an `hf` dataset without `manifest.json`.
    pub fps: Option<u32>,
    pub features: BTreeMap<String, Feature>,
    /// The data path template (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`); `None` for `hf`.
    pub data_path: Option<String>,
}

impl Info {
    /// The image features (`dtype` `image`: PNG columns the reader decodes), by name: `observation.image` for
    /// a run with one camera, one `observation.images.<name>` per camera of a run with several.
    #[must_use]
    pub fn image_features(&self) -> Vec<&str> {
        self.features
            .iter()
            .filter(|(_, f)| f.dtype == "image")
            .map(|(name, _)| name.as_str())
            .collect()
    }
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
    let manifest = root.join(profile::MANIFEST);
    if manifest.exists() {
        let m: Manifest = read_json(&manifest)?;
        return Ok(Info {
            fps: Some(m.fps),
            features: crate::layout::info::features(&m.layout),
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

/// `meta/stats.json`, computed by `convert` on the train split only.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats(pub StatsJson);

/// Reads `meta/stats.json`.
pub fn read_stats(path: &Path) -> Result<Stats, DatasetError> {
    // Feature by feature, so that an error names the feature whose entry is malformed.
    let raw: std::collections::BTreeMap<String, serde_json::Value> = read_json(path)?;
    raw.into_iter()
        .map(|(feature, value)| match serde_json::from_value(value) {
            Ok(stats) => Ok((feature, stats)),
            Err(source) => Err(DatasetError::StatsEntry {
                path: path.to_owned(),
                feature,
                source,
            }),
        })
        .collect::<Result<_, _>>()
        .map(Stats)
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

fn i64_col(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<i64>, DatasetError> {
    Ok(i64_column(path, batch, name)?.values().to_vec())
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

/// Reads the episode table of a `lerobot` / `arrow` dataset (every `meta/episodes/**` file, in order).
pub fn read_episode_table(
    root: &Path,
    ext: &str,
    data_path: &str,
) -> Result<Vec<Episode>, DatasetError> {
    let files = super::dir::files_with_ext(&root.join(profile::EPISODES_DIR), ext)?;
    if files.is_empty() {
        return Err(DatasetError::Io {
            path: root.join(profile::EPISODES_DIR),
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

    fn anyhow_chain(e: &dyn std::error::Error) -> String {
        use std::fmt::Write as _;
        let mut out = e.to_string();
        let mut src = e.source();
        while let Some(s) = src {
            let _ = write!(out, ": {s}");
            src = s.source();
        }
        out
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
        assert_eq!(
            s.0["observation.image"].mean.values_f32(),
            vec![0.5, 0.25, 1.0]
        );
        assert_eq!(s.0["observation.image"].count, [7]);
        assert_eq!(s.0["action"].std.values_f32(), vec![3.0, 4.0]);
        fs_err::write(&p, r#"{"action": {"mean": [1], "count": [2]}}"#).unwrap();
        let err = format!("{:#}", anyhow_chain(&read_stats(&p).unwrap_err()));
        assert!(err.contains("stats.json") && err.contains("`max`"), "{err}");
    }
}
