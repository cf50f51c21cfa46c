//! Check, the metadata files: `manifest.json`, `meta/info.json`, the card's `configs:`, `meta/tasks` and
//! `meta/episodes` against what the data hold.

use std::collections::BTreeMap;

use serde::Deserialize as _;

use arrow_array::Array as _;
use arrow_array::cast::AsArray as _;
use arrow_array::types::Int64Type;

use super::splits::split_counts;
use super::target::Target;
use super::{Problems, Rule, Scan};
use crate::dataset::dir;
use crate::layout::columns as cols;
use crate::layout::episodes::{EPISODE_STAT_KEYS, PANDAS_METADATA_KEY, stat_column};
use crate::layout::info::{self, InfoJson, LEROBOT_DTYPES};
use crate::layout::profile::{self, chunk_file_of_path};
use crate::layout::{EpisodeRow, Manifest, Split};

pub(super) fn check_manifest(ds: &Target, m: &Manifest, scan: &Scan, p: &mut Problems) {
    let f = profile::MANIFEST;
    if m.total_frames != scan.frames {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "total_frames {} but the data has {}",
                m.total_frames, scan.frames
            ),
        );
    }
    if m.total_episodes != scan.episodes.len() as u64 {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "total_episodes {} but the data has {}",
                m.total_episodes,
                scan.episodes.len()
            ),
        );
    }
    let (frames, episodes) = split_counts(scan);
    if m.frames_per_split != frames {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "frames_per_split {:?} but the data has {frames:?}",
                m.frames_per_split
            ),
        );
    }
    if m.episodes_per_split != episodes {
        p.add(
            Rule::Manifest,
            f,
            format!(
                "episodes_per_split {:?} but the data has {episodes:?}",
                m.episodes_per_split
            ),
        );
    }
    let listed: Vec<&str> = m.files.iter().map(|x| x.path.as_str()).collect();
    let present: Vec<&str> = ds.data_files.iter().map(String::as_str).collect();
    if listed != present {
        p.add(
            Rule::Manifest,
            f,
            format!("lists data files {listed:?} but data/ holds {present:?}"),
        );
        return;
    }
    for (df, (rows, bytes, _)) in m.files.iter().zip(&scan.files) {
        if df.rows != *rows || df.bytes != *bytes {
            p.add(
                Rule::Manifest,
                f,
                format!(
                    "{}: {} rows and {} bytes listed, {rows} rows and {bytes} bytes found",
                    df.path, df.rows, df.bytes
                ),
            );
        }
    }
}

#[allow(clippy::many_single_char_names)] // d(s), s(can), p(roblems), f(ile), n
pub(super) fn check_info(ds: &Target, scan: &Scan, tasks: Option<usize>, p: &mut Problems) {
    let f = profile::INFO;
    let path = ds.root.join(f);
    let value: serde_json::Value = match fs_err::read_to_string(&path)
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
    {
        Ok(v) => v,
        Err(e) => {
            p.add(Rule::Layout, f, format!("cannot read: {e}"));
            return;
        }
    };
    let info = match InfoJson::deserialize(&value) {
        Ok(i) => i,
        Err(e) => {
            p.add(Rule::Info, f, format!("not LeRobot's info.json: {e}"));
            return;
        }
    };
    let n_train = scan
        .episodes
        .iter()
        .filter(|e| e.split == Some(Split::Train))
        .count();
    let n = scan.episodes.len();
    let checks: [(&str, serde_json::Value, serde_json::Value); 6] = [
        (
            "codebase_version",
            json(&info.codebase_version),
            json(&profile::CODEBASE_VERSION),
        ),
        ("fps", json(&info.fps), json(&ds.fps)),
        (
            "data_path",
            json(&info.data_path),
            json(&ds.profile.data_path_template()),
        ),
        ("total_episodes", json(&info.total_episodes), json(&n)),
        ("total_frames", json(&info.total_frames), json(&scan.frames)),
        ("total_tasks", json(&info.total_tasks), json(&tasks)),
    ];
    for (key, got, want) in checks {
        if got != want && !(key == "total_tasks" && tasks.is_none()) {
            p.add(Rule::Info, f, format!("{key} is {got}, expected {want}"));
        }
    }
    let Some(m) = &ds.manifest else {
        // Another dataset: its splits are episode ranges, its features the data's columns (the schema rule).
        for (split, range) in &info.splits {
            let bounds = range
                .split_once(':')
                .and_then(|(a, b)| Some((a.parse::<usize>().ok()?, b.parse::<usize>().ok()?)));
            if !bounds.is_some_and(|(a, b)| a <= b && b <= n) {
                p.add(
                    Rule::Info,
                    f,
                    format!("splits.{split} is {range:?}, not a range a:b of the {n} episodes"),
                );
            }
        }
        for (name, feat) in &info.features {
            if !LEROBOT_DTYPES.contains(&feat.dtype.as_str()) {
                p.add(
                    Rule::Info,
                    f,
                    format!(
                        "feature {name} has dtype {:?}, not one of LeRobot's {LEROBOT_DTYPES:?}",
                        feat.dtype
                    ),
                );
            }
        }
        return;
    };
    let splits = info::splits(n_train, n);
    if info.splits != splits {
        p.add(
            Rule::Info,
            f,
            format!(
                "splits is {}, the episodes say {}",
                json(&info.splits),
                json(&splits)
            ),
        );
    }
    let want = info::features(&m.layout);
    for (name, feat) in &info.features {
        if !LEROBOT_DTYPES.contains(&feat.dtype.as_str()) {
            p.add(
                Rule::Info,
                f,
                format!(
                    "feature {name} has dtype {:?}, not one of LeRobot's {LEROBOT_DTYPES:?}",
                    feat.dtype
                ),
            );
        }
        match want.get(name) {
            None => p.add(
                Rule::Info,
                f,
                format!("feature {name} is not a column of the data"),
            ),
            Some(w) if w != feat => p.add(
                Rule::Info,
                f,
                format!("feature {name} is {}, the data has {}", json(feat), json(w)),
            ),
            Some(_) => {}
        }
    }
    for name in want.keys() {
        if !info.features.contains_key(name) {
            p.add(Rule::Info, f, format!("column {name} has no feature"));
        }
    }
}

/// A value as JSON, for the messages (what the file says and what it should say, as they would be written).
pub(super) fn json(v: &(impl serde::Serialize + ?Sized)) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

/// The `configs:` data files of the card's front matter, by split, in order (our card's YAML subset).
fn card_data_files(text: &str) -> Option<BTreeMap<String, Vec<String>>> {
    let front = text.strip_prefix("---\n")?;
    let front = &front[..front.find("\n---")?];
    let mut in_configs = false;
    let mut config_default = false;
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut split: Option<String> = None;
    for line in front.lines() {
        if !line.starts_with(' ') && !line.starts_with('-') {
            in_configs = line.trim_end() == "configs:";
            continue;
        }
        if !in_configs {
            continue;
        }
        let t = line.trim();
        if let Some(name) = t.strip_prefix("- config_name:") {
            config_default = name.trim() == "default";
        } else if let Some(s) = t.strip_prefix("- split:") {
            split = Some(s.trim().to_owned());
            out.entry(s.trim().to_owned()).or_default();
        } else if let Some(path) = t.strip_prefix("- ")
            && config_default
            && let Some(s) = &split
        {
            out.get_mut(s)
                .expect("invariant: inserted with the split")
                .push(path.trim().to_owned());
        }
    }
    config_default.then_some(out)
}

pub(super) fn check_card(ds: &Target, scan: &Scan, p: &mut Problems) {
    let f = profile::CARD;
    let text = match fs_err::read_to_string(ds.root.join(f)) {
        Ok(t) => t,
        Err(e) => {
            p.add(Rule::Layout, f, format!("cannot read: {e}"));
            return;
        }
    };
    let Some(listed) = card_data_files(&text) else {
        p.add(
            Rule::Card,
            f,
            "no `configs:` block with a default config in the front matter: load_dataset(root) would also glob \
             meta/*.parquet and fail",
        );
        return;
    };
    let mut want: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (fi, (_, _, splits)) in scan.files.iter().enumerate() {
        if let Some(s) = splits.first() {
            want.entry(s.as_str().to_owned())
                .or_default()
                .push(ds.data_files[fi].clone());
        }
    }
    if listed != want {
        p.add(
            Rule::Card,
            f,
            format!("configs data_files are {listed:?}, the data files by split are {want:?}"),
        );
    }
}

/// The tasks rule on `meta/tasks`; returns its texts by `task_index` (`None` when it cannot be read).
pub(super) fn check_tasks(ds: &Target, p: &mut Problems) -> Option<Vec<String>> {
    let f = ds.profile.tasks_table();
    let (schema, batches) = match dir::read_table(&ds.root.join(&f)) {
        Ok(t) => t,
        Err(e) => {
            p.add(Rule::Layout, &f, format!("cannot read: {e}"));
            return None;
        }
    };
    let index_columns = schema
        .metadata()
        .get(PANDAS_METADATA_KEY)
        .and_then(|v| serde_json::from_str::<serde_json::Value>(v).ok())
        .and_then(|v| v.get("index_columns").cloned());
    if index_columns != Some(serde_json::json!([cols::tasks::TASK])) {
        p.add(
            Rule::Tasks,
            &f,
            "no pandas index metadata with index_columns [\"task\"]: LeRobot would return task = 0",
        );
    }
    let mut n = 0i64;
    let mut texts = Vec::new();
    for b in &batches {
        let idx = b
            .column_by_name(cols::tasks::TASK_INDEX)
            .and_then(|c| c.as_primitive_opt::<Int64Type>());
        let task = b
            .column_by_name(cols::tasks::TASK)
            .and_then(|c| c.as_string_opt::<i32>());
        let (Some(idx), Some(task)) = (idx, task) else {
            p.add(
                Rule::Tasks,
                &f,
                "columns task_index (int64) and task (string) are required",
            );
            return None;
        };
        for r in 0..b.num_rows() {
            if idx.value(r) != n || task.is_null(r) || task.value(r).is_empty() {
                p.add(
                    Rule::Tasks,
                    &f,
                    format!(
                        "row {r}: task_index {} (expected {n}) or empty task",
                        idx.value(r)
                    ),
                );
            }
            texts.push(if task.is_null(r) {
                String::new()
            } else {
                task.value(r).to_owned()
            });
            n += 1;
        }
    }
    if n == 0 {
        p.add(Rule::Tasks, &f, "no task: a dataset has at least one");
    }
    Some(texts)
}

/// Each episode's task in `meta/episodes` (the first of its `tasks` list) is the `meta/tasks` row its frames'
/// `task_index` names.
pub(super) fn check_episode_tasks(
    ds: &Target,
    meta: &[EpisodeRow],
    scan: &Scan,
    tasks: &[String],
    p: &mut Problems,
) {
    let f = ds.profile.episodes_table();
    for seen in &scan.episodes {
        let Some(row) = meta.iter().find(|m| m.episode_index == seen.index) else {
            continue;
        };
        let named = usize::try_from(seen.task).ok().and_then(|t| tasks.get(t));
        if let Some(named) = named
            && !row.task.is_empty()
            && *named != row.task
        {
            p.add(
                Rule::Tasks,
                &f,
                format!(
                    "episode {}: meta/episodes gives task {:?}, its frames' task_index {} is {named:?}",
                    seen.index, row.task, seen.task
                ),
            );
        }
    }
}

/// Every frame's `task_index` is a row of `meta/tasks` (`tasks` of them).
pub(super) fn check_task_indices(ds: &Target, scan: &Scan, tasks: Option<usize>, p: &mut Problems) {
    if let Some(n) = tasks
        && scan.frames > 0
        && scan.max_task_index >= n as i64
    {
        p.add(
            Rule::Indices,
            &ds.profile.tasks_table(),
            format!(
                "a frame has task_index {}, meta/tasks has {n} tasks (0..{n})",
                scan.max_task_index
            ),
        );
    }
}

/// The per-episode statistics columns LeRobot's `delete_episodes` and `split_dataset` aggregate into the new
/// `stats.json` (without them it is written empty): `stats/<feature>/<stat>` of every image and numeric feature.
fn check_episode_stat_columns(ds: &Target, p: &mut Problems) {
    let f = ds.profile.episodes_table();
    let Ok((schema, _)) = dir::read_table(&ds.root.join(&f)) else {
        return;
    };
    let numeric = |t: &arrow_schema::DataType| match t {
        arrow_schema::DataType::FixedSizeList(item, _) => item.data_type().is_numeric(),
        t => t.is_numeric(),
    };
    let features = ds.images.iter().map(|(name, _)| name.as_str()).chain(
        ds.schema
            .fields()
            .iter()
            // Our provenance column (`--frame-provenance`) is a log time, not a feature to normalise.
            .filter(|x| numeric(x.data_type()) && x.name() != cols::SIM_TIME_NS)
            .map(|x| x.name().as_str()),
    );
    for feature in features {
        let missing: Vec<&str> = EPISODE_STAT_KEYS
            .into_iter()
            .filter(|stat| schema.index_of(&stat_column(feature, stat)).is_err())
            .collect();
        if !missing.is_empty() {
            p.add(
                Rule::EpisodesMeta,
                &f,
                format!(
                    "no per-episode statistics stats/{feature}/{{{}}}: LeRobot's delete_episodes and \
                     split_dataset would write a stats.json without {feature}",
                    missing.join(",")
                ),
            );
        }
    }
}

/// The drawn-value columns (`rand.*`, one per key `generate` recorded): a key of the table in
/// `schema::drawn` has its type (`uint64`, `float64` with finite values, `string` holding a lower-case word),
/// another `rand.*` column one of those three types.
fn check_drawn_columns(ds: &Target, p: &mut Problems) {
    use crate::schema::drawn::{self, ValueType};
    use arrow_schema::DataType;
    let f = ds.profile.episodes_table();
    let Ok((schema, batches)) = dir::read_table(&ds.root.join(&f)) else {
        return;
    };
    for (i, field) in schema.fields().iter().enumerate() {
        let name = field.name();
        if !name.starts_with(crate::layout::episodes::DRAWN_PREFIX) {
            continue;
        }
        let t = field.data_type();
        let want = drawn::value_type(name);
        let expected = match want {
            Some(ValueType::U64) => Some(DataType::UInt64),
            Some(ValueType::F64) => Some(DataType::Float64),
            Some(ValueType::Word) => Some(DataType::Utf8),
            None => None,
        };
        let type_ok = match &expected {
            Some(e) => t == e,
            None => matches!(t, DataType::UInt64 | DataType::Float64 | DataType::Utf8),
        };
        if !type_ok {
            p.add(
                Rule::EpisodesMeta,
                &f,
                format!(
                    "drawn-value column {name} is {t}, expected {}",
                    expected
                        .map_or_else(|| "uint64, float64 or string".to_owned(), |e| e.to_string())
                ),
            );
            continue;
        }
        for b in &batches {
            let col = b.column(i);
            let bad: Option<String> = match t {
                DataType::Float64 => col
                    .as_primitive::<arrow_array::types::Float64Type>()
                    .iter()
                    .flatten()
                    .find(|v| !v.is_finite())
                    .map(|v| v.to_string()),
                DataType::Utf8 if want == Some(ValueType::Word) => col
                    .as_string::<i32>()
                    .iter()
                    .flatten()
                    .find(|v| !ValueType::Word.parses(v))
                    .map(|v| format!("{v:?}")),
                _ => None,
            };
            if let Some(v) = bad {
                p.add(
                    Rule::EpisodesMeta,
                    &f,
                    format!("drawn-value column {name} holds {v}, not a value generate draws"),
                );
                break;
            }
        }
    }
}

pub(super) fn check_episodes_meta(ds: &Target, meta: &[EpisodeRow], scan: &Scan, p: &mut Problems) {
    let f = ds.profile.episodes_table();
    check_episode_stat_columns(ds, p);
    check_drawn_columns(ds, p);
    if meta.len() != scan.episodes.len() {
        p.add(
            Rule::EpisodesMeta,
            &f,
            format!(
                "{} rows, the data has {} episodes",
                meta.len(),
                scan.episodes.len()
            ),
        );
    }
    for (row, (m, e)) in meta.iter().zip(&scan.episodes).enumerate() {
        let (chunk, file) = chunk_file_of_path(&ds.data_files[e.file]).unwrap_or((-1, -1));
        let found = (
            e.index,
            e.uid.as_str(),
            e.rows,
            e.from,
            e.from + e.rows,
            chunk,
            file,
        );
        // LeRobot's tools drop our uid from meta/episodes (the frames may still carry it).
        let uid = if m.uid.is_empty() && !ds.is_ours() {
            e.uid.as_str()
        } else {
            m.uid.as_str()
        };
        let listed = (
            m.episode_index,
            uid,
            m.length,
            m.dataset_from_index,
            m.dataset_to_index,
            m.chunk_index,
            m.file_index,
        );
        if found != listed {
            p.add(
                Rule::EpisodesMeta,
                &f,
                format!(
                    "row {row}: (episode_index, uid, length, from, to, chunk, file) = {listed:?}, the data has {found:?}"
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn card_configs_are_parsed_by_split() {
        let text = "---\nconfigs:\n- config_name: default\n  data_files:\n  - split: train\n    path:\n    - data/a.parquet\n    - data/b.parquet\n  - split: validation\n    path:\n    - data/c.parquet\ntags:\n- LeRobot\n---\n# x\n";
        let got = card_data_files(text).expect("configs found");
        assert_eq!(got["train"], vec!["data/a.parquet", "data/b.parquet"]);
        assert_eq!(got["validation"], vec!["data/c.parquet"]);
        assert_eq!(card_data_files("---\ntags:\n- x\n---\n"), None);
    }
}
