//! Layout, `meta/stats.json`: per feature min/max/mean/std/count and the quantiles q01..q99, computed on the
//! train split only; an image's values are per channel with shape (3, 1, 1). One serde type, written by
//! `convert` and `merge`, read by the dataset reader (normalisation), checked by `check`.
//! See `docs/dataset-format.md`, "meta/stats.json".

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The quantiles LeRobot writes, with their `stats.json` keys.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];

/// Every this many frames of an episode (`frame_index % IMAGE_STATS_EVERY == 0`), the image goes into the
/// image statistics.
pub const IMAGE_STATS_EVERY: u64 = 50;

/// The values of one statistic: one per element (`[v, …]`), or for an image one per channel as `[[v]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StatValues {
    Flat(Vec<f64>),
    PerChannel(Vec<[[f64; 1]; 1]>),
}

impl StatValues {
    /// `values` as written for a feature: per channel (`[[v]]`) for an image, else flat.
    #[must_use]
    pub fn new(values: Vec<f64>, image: bool) -> StatValues {
        if image {
            StatValues::PerChannel(values.into_iter().map(|v| [[v]]).collect())
        } else {
            StatValues::Flat(values)
        }
    }

    /// One value per element (channel).
    #[must_use]
    pub fn values(&self) -> Vec<f64> {
        match self {
            StatValues::Flat(v) => v.clone(),
            StatValues::PerChannel(v) => v.iter().map(|x| x[0][0]).collect(),
        }
    }

    /// The values as `f32` (what a normaliser uses).
    #[must_use]
    pub fn values_f32(&self) -> Vec<f32> {
        self.values().into_iter().map(|v| v as f32).collect()
    }

    /// The shape the values have in the file: `[n]`, or `[n, 1, 1]` per channel.
    #[must_use]
    pub fn shape(&self) -> Vec<usize> {
        match self {
            StatValues::Flat(v) => vec![v.len()],
            StatValues::PerChannel(v) => vec![v.len(), 1, 1],
        }
    }
}

/// Statistics of one feature. Fields are in the order they are written (alphabetical).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    /// Values counted: `[rows]` for vectors, `[pixels]` for an image.
    pub count: [u64; 1],
    pub max: StatValues,
    pub mean: StatValues,
    pub min: StatValues,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q01: Option<StatValues>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q10: Option<StatValues>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q50: Option<StatValues>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q90: Option<StatValues>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q99: Option<StatValues>,
    pub std: StatValues,
}

impl FeatureStats {
    /// The quantile of a [`QUANTILES`] key.
    #[must_use]
    pub fn quantile(&self, key: &str) -> Option<&StatValues> {
        match key {
            "q01" => self.q01.as_ref(),
            "q10" => self.q10.as_ref(),
            "q50" => self.q50.as_ref(),
            "q90" => self.q90.as_ref(),
            "q99" => self.q99.as_ref(),
            _ => None,
        }
    }

    /// Sets the quantile of a [`QUANTILES`] key (other keys are ignored).
    pub fn set_quantile(&mut self, key: &str, values: StatValues) {
        let slot = match key {
            "q01" => &mut self.q01,
            "q10" => &mut self.q10,
            "q50" => &mut self.q50,
            "q90" => &mut self.q90,
            "q99" => &mut self.q99,
            _ => return,
        };
        *slot = Some(values);
    }

    /// Every statistic but `count`, by key: min, max, mean, std, then the quantiles present.
    #[must_use]
    pub fn entries(&self) -> Vec<(&'static str, &StatValues)> {
        let mut out = vec![
            ("min", &self.min),
            ("max", &self.max),
            ("mean", &self.mean),
            ("std", &self.std),
        ];
        for (_, key) in QUANTILES {
            if let Some(v) = self.quantile(key) {
                out.push((key, v));
            }
        }
        out
    }
}

/// `meta/stats.json`: statistics by column name.
pub type StatsJson = BTreeMap<String, FeatureStats>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_and_vector_forms_round_trip() {
        let text = r#"{"action":{"count":[3],"max":[5.0,5.0],"mean":[1.0,2.0],"min":[0.0,0.0],"std":[3.0,4.0]},"observation.image":{"count":[7],"max":[[[1.0]],[[1.0]],[[1.0]]],"mean":[[[0.5]],[[0.25]],[[1.0]]],"min":[[[0.0]],[[0.0]],[[0.0]]],"q50":[[[0.5]],[[0.5]],[[0.5]]],"std":[[[0.1]],[[0.2]],[[0.3]]]}}"#;
        let s: StatsJson = serde_json::from_str(text).unwrap();
        assert_eq!(s["observation.image"].mean.values(), vec![0.5, 0.25, 1.0]);
        assert_eq!(s["observation.image"].mean.shape(), vec![3, 1, 1]);
        assert_eq!(
            s["observation.image"].quantile("q50").unwrap().values(),
            vec![0.5; 3]
        );
        assert_eq!(s["action"].std.values(), vec![3.0, 4.0]);
        assert_eq!(s["action"].count, [3]);
        assert_eq!(serde_json::to_string(&s).unwrap(), text);
    }
}
