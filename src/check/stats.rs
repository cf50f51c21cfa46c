//! Check, statistics: `meta/stats.json` has every feature with the right shapes, and the values the train
//! split's data give (recomputed as the converter computes them; only closeness is asked). Another LeRobot
//! dataset's `stats.json` is LeRobot's: its quantiles are weighted means of per-episode histogram estimates and
//! its image statistics come from downsampled frames, so only what any correct computation shares is asked —
//! every numeric feature there, `count`, `min` and `max` as the data give them, `mean` and `std` close, the
//! quantiles ordered within [`min`, `max`], image values in [0, 1] — over every episode, or over the train ones.

use arrow_array::Array as _;
use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Float64Type, Int64Type};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Schema};

use super::target::Target;
use super::{Problems, Rule, Scan};
use crate::convert::meta::stats_json;
use crate::convert::stats::{EpisodeSpan, INDEX_COLUMNS, Moments, VecStats};
use crate::layout::Split;
use crate::layout::columns as cols;
use crate::layout::profile;
use serde::Deserialize as _;

use super::meta::json;
use crate::layout::stats::{FeatureStats, QUANTILES, StatsJson};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0)
}

fn json_close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    match (a, b) {
        (serde_json::Value::Array(x), serde_json::Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(a, b)| json_close(a, b))
        }
        (serde_json::Value::Number(x), serde_json::Value::Number(y)) => close(
            x.as_f64().unwrap_or(f64::NAN),
            y.as_f64().unwrap_or(f64::NAN),
        ),
        _ => a == b,
    }
}

fn shape(v: &serde_json::Value) -> Vec<usize> {
    let mut out = Vec::new();
    let mut v = v;
    while let serde_json::Value::Array(a) = v {
        out.push(a.len());
        match a.first() {
            Some(x) => v = x,
            None => break,
        }
    }
    out
}

/// The values of a numeric column (`float32`, `float64`, `int64`, or a fixed-size list of them) as `f64`,
/// row-major, and the number of elements per row; `None` for any other column.
fn numeric_values(col: &ArrayRef) -> Option<(Vec<f64>, usize)> {
    let flat = |a: &ArrayRef| -> Option<Vec<f64>> {
        if let Some(v) = a.as_primitive_opt::<Float32Type>() {
            return Some(v.iter().map(|x| x.map_or(f64::NAN, f64::from)).collect());
        }
        if let Some(v) = a.as_primitive_opt::<Float64Type>() {
            return Some(v.iter().map(|x| x.unwrap_or(f64::NAN)).collect());
        }
        a.as_primitive_opt::<Int64Type>()
            .map(|v| v.iter().map(|x| x.map_or(f64::NAN, |x| x as f64)).collect())
    };
    if let Some(list) = col.as_fixed_size_list_opt() {
        let dim = list.value_length() as usize;
        let values = list.values().slice(list.offset() * dim, list.len() * dim);
        return flat(&values).map(|v| (v, dim));
    }
    flat(col).map(|v| (v, 1))
}

/// Adds every numeric column of `schema` found in `batch` to `stats` (moments per element; a NaN makes them
/// NaN, as numpy's would).
pub(super) fn push_numeric(stats: &mut Moments, batch: &RecordBatch, schema: &Schema) {
    for field in schema.fields() {
        // `sim_time_ns` (ours, `--frame-provenance`) is a log time with no statistics.
        if matches!(field.data_type(), DataType::Struct(_) | DataType::Utf8)
            || field.name() == cols::SIM_TIME_NS
        {
            continue;
        }
        let Some((values, dim)) = batch.column_by_name(field.name()).and_then(numeric_values)
        else {
            continue;
        };
        let s: &mut VecStats = stats.0.entry(field.name().clone()).or_default();
        s.push_rows_f64(&values, dim);
    }
}

/// The data's value for a statistic of LeRobot's: `(count, min, max, mean, std)` per element.
fn moments(s: &VecStats) -> (u64, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    (s.count, s.min.clone(), s.max.clone(), s.mean(), s.std())
}

/// Another LeRobot dataset's `stats.json` (see the module's doc).
fn check_lerobot_stats(ds: &Target, scan: &Scan, stats: &StatsJson, p: &mut Problems) {
    let f = profile::STATS;
    for (name, _) in &ds.images {
        let Some(s) = stats.get(name) else {
            p.add(Rule::Stats, f, format!("no statistics of {name}"));
            continue;
        };
        for (key, v) in s.entries() {
            if v.shape() != [3, 1, 1]
                || v.values().iter().any(|x| !(-1e-6..=1.0 + 1e-6).contains(x))
            {
                p.add(
                    Rule::Stats,
                    f,
                    format!(
                        "{name}.{key} is {}, expected 3 values in [0, 1] of shape (3, 1, 1)",
                        json(v)
                    ),
                );
            }
        }
    }
    for (name, all) in &scan.all_numeric.0 {
        let Some(s) = stats.get(name) else {
            p.add(Rule::Stats, f, format!("no statistics of {name}"));
            continue;
        };
        let scopes = [Some(all), scan.train_numeric.0.get(name)];
        let problems: Vec<Vec<String>> = scopes
            .iter()
            .flatten()
            .map(|data| lerobot_feature_problems(name, s, data))
            .collect();
        // Either scope may be the one the statistics describe: report the closer one's problems.
        if let Some(least) = problems.iter().min_by_key(|v| v.len())
            && !least.is_empty()
        {
            for detail in least {
                p.add(Rule::Stats, f, detail.clone());
            }
        }
    }
}

/// What is wrong with the statistics `s` of `name` given the data's moments `data`. Of the columns LeRobot's
/// tools renumber (`episode_index`, `index`, `task_index`) only the count is asked: `delete_episodes` and
/// `split_dataset` keep each episode's statistics as they were before the edit.
fn lerobot_feature_problems(name: &str, s: &FeatureStats, data: &VecStats) -> Vec<String> {
    let (count, min, max, mean, std) = moments(data);
    let mut out = Vec::new();
    if s.count[0] != count {
        out.push(format!(
            "{name}.count is {}, the data have {count} rows (over every episode, or over the train ones)",
            s.count[0]
        ));
    }
    if [cols::EPISODE_INDEX, cols::INDEX, cols::TASK_INDEX].contains(&name) {
        return out;
    }
    let scale: Vec<f64> = min
        .iter()
        .zip(&max)
        .map(|(a, b)| a.abs().max(b.abs()).max(1.0))
        .collect();
    let near = |got: &[f64], want: &[f64], rel: f64| {
        got.len() == want.len()
            && got
                .iter()
                .zip(want)
                .zip(&scale)
                .all(|((g, w), s)| (g - w).abs() <= rel * s || (g.is_nan() && w.is_nan()))
    };
    // LeRobot's std of a constant element is not 0 but up to ~1e-3 of its value (float32 sums): the std is
    // compared as a variance.
    let variance = |v: &[f64]| v.iter().map(|x| x * x).collect::<Vec<f64>>();
    let var_near = |got: &[f64], want: &[f64]| {
        got.len() == want.len()
            && variance(got)
                .iter()
                .zip(variance(want))
                .zip(&scale)
                .all(|((g, w), s)| (g - w).abs() <= 1e-5 * s * s)
    };
    for (key, got, want, rel) in [
        ("min", s.min.values(), &min, 1e-6),
        ("max", s.max.values(), &max, 1e-6),
        ("mean", s.mean.values(), &mean, 1e-4),
        ("std", s.std.values(), &std, f64::NAN),
    ] {
        let ok = if key == "std" {
            var_near(&got, want)
        } else {
            near(&got, want, rel)
        };
        if !ok {
            out.push(format!(
                "{name}.{key} is {}, the data give {}",
                json(&got),
                json(want)
            ));
        }
    }
    let mut previous = min.iter().map(|v| v - 1e-6).collect::<Vec<f64>>();
    for (_, key) in QUANTILES {
        let Some(q) = s.quantile(key) else {
            continue;
        };
        let q = q.values();
        let ordered = q.len() == max.len()
            && q.iter()
                .zip(&previous)
                .zip(max.iter().zip(&scale))
                .all(|((v, lo), (hi, sc))| *v >= lo - 1e-6 * sc && *v <= hi + 1e-6 * sc);
        if !ordered {
            out.push(format!(
                "{name}.{key} is {}, not between the quantile before it and max {}",
                json(&q),
                json(&max)
            ));
        }
        previous = q;
    }
    out
}

#[allow(clippy::many_single_char_names)] // d(s), s(can), p(roblems), f(ile), m(anifest), w(ant), g(ot)
pub(super) fn check_stats(ds: &Target, scan: &Scan, p: &mut Problems) {
    let f = profile::STATS;
    if let Some((file, e)) = &scan.stats_error {
        p.add(
            Rule::Image,
            file,
            format!("cannot decode an image for the stats: {e}"),
        );
    }
    let value: serde_json::Value = match fs_err::read_to_string(ds.root.join(f))
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
    {
        Ok(v) => v,
        Err(e) => {
            p.add(Rule::Layout, f, format!("cannot read: {e}"));
            return;
        }
    };
    let stats = match StatsJson::deserialize(&value) {
        Ok(s) => s,
        Err(e) => {
            p.add(Rule::Stats, f, format!("not LeRobot's stats.json: {e}"));
            return;
        }
    };
    if !ds.is_ours() {
        check_lerobot_stats(ds, scan, &stats, p);
        return;
    }
    // Compared as JSON: each value as written, shapes included.
    let stats = json(&stats);
    let train: Vec<EpisodeSpan> = scan
        .episodes
        .iter()
        .filter(|e| e.split == Some(Split::Train))
        .map(|e| EpisodeSpan {
            episode_index: e.index,
            from: e.from,
            length: e.rows.max(0) as u64,
            task_index: e.task,
        })
        .collect();
    let want = json(&stats_json(
        &scan.train_stats,
        &scan.train_quantiles,
        &train,
        ds.fps,
    ));
    let Some(m) = &ds.manifest else {
        return;
    };
    let mut expected_shapes: Vec<(String, Vec<usize>)> = m
        .layout
        .image_columns()
        .into_iter()
        .map(|(c, _, _)| (c, vec![3, 1, 1]))
        .collect();
    expected_shapes.extend(
        m.layout
            .float_columns()
            .into_iter()
            .map(|(n, len, _)| (n, vec![len])),
    );
    expected_shapes.extend(INDEX_COLUMNS.iter().map(|&c| (c.to_owned(), vec![1])));
    for (name, shp) in expected_shapes {
        let Some(got) = stats.get(&name) else {
            p.add(Rule::Stats, f, format!("no statistics of {name}"));
            continue;
        };
        let quantile_keys = QUANTILES.iter().map(|q| q.1);
        for key in ["min", "max", "mean", "std"]
            .into_iter()
            .chain(quantile_keys.clone())
        {
            let s = got.get(key).map(shape).unwrap_or_default();
            if s != shp {
                p.add(
                    Rule::Stats,
                    f,
                    format!("{name}.{key} has shape {s:?}, expected {shp:?}"),
                );
            }
        }
        let Some(w) = want.get(&name) else {
            continue;
        };
        for key in ["min", "max", "mean", "std", "count"]
            .into_iter()
            .chain(quantile_keys)
        {
            let (g, w) = (got.get(key), w.get(key));
            if !matches!((g, w), (Some(g), Some(w)) if json_close(g, w)) {
                p.add(
                    Rule::Stats,
                    f,
                    format!(
                        "{name}.{key} is {}, the train split's data give {} (stats must be from train only)",
                        g.unwrap_or(&serde_json::Value::Null),
                        w.unwrap_or(&serde_json::Value::Null)
                    ),
                );
            }
        }
    }
}
