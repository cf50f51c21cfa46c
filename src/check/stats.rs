//! Check, statistics: `meta/stats.json` has every feature with the right shapes, and the values the train
//! split's data give (recomputed as the converter computes them; only closeness is asked).

use super::{Problems, Rule, Scan};
use crate::convert::meta::stats_json;
use crate::dataset::dir::DatasetDir;
use crate::layout::profile;
use serde::Deserialize as _;

use super::meta::json;
use crate::layout::stats::{QUANTILES, StatsJson};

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

pub(super) fn check_stats(ds: &DatasetDir, scan: &Scan, p: &mut Problems) {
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
    // Compared as JSON: each value as written, shapes included.
    let stats = json(&stats);
    let want = json(&stats_json(&scan.train_stats, &scan.train_quantiles));
    let layout = &ds.manifest.layout;
    let mut expected_shapes: Vec<(String, Vec<usize>)> = layout
        .image_columns()
        .into_iter()
        .map(|(c, _, _)| (c, vec![3, 1, 1]))
        .collect();
    expected_shapes.extend(
        layout
            .float_columns()
            .into_iter()
            .map(|(n, len, _)| (n, vec![len])),
    );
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
