//! Dataset reader, normalisation: `meta/stats.json` mean/std of a feature → `(x − mean) / std` on ndarray
//! batches (vector columns per element, images per channel), and back.

use ndarray::{Array2, Array4, Axis};

use super::error::DatasetError;
use super::meta::Stats;

/// A standard deviation below this is treated as 1 (constant features stay centred instead of exploding).
pub const MIN_STD: f32 = 1e-6;

/// Mean and standard deviation of one feature (one value per element, or per channel for images).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Normalizer {
    pub feature: String,
    pub mean: Vec<f32>,
    /// With values below [`MIN_STD`] replaced by 1.
    pub std: Vec<f32>,
}

impl Stats {
    /// The normaliser of `feature` (a column name such as `action` or `observation.image`).
    pub fn normalizer(&self, feature: &str) -> Result<Normalizer, DatasetError> {
        let s = self.0.get(feature).ok_or_else(|| DatasetError::NoStats {
            feature: feature.to_owned(),
        })?;
        let (mean, std) = (s.mean.values_f32(), s.std.values_f32());
        if mean.len() != std.len() {
            return Err(DatasetError::StatsShape {
                feature: feature.to_owned(),
                stats: mean.len(),
                data: std.len(),
            });
        }
        Ok(Normalizer {
            feature: feature.to_owned(),
            mean,
            std: std
                .iter()
                .map(|&v| if v < MIN_STD { 1.0 } else { v })
                .collect(),
        })
    }
}

impl Normalizer {
    fn check(&self, data: usize) -> Result<(), DatasetError> {
        if data == self.mean.len() {
            Ok(())
        } else {
            Err(DatasetError::StatsShape {
                feature: self.feature.clone(),
                stats: self.mean.len(),
                data,
            })
        }
    }

    /// `(x − mean) / std` per column of an N × D matrix.
    pub fn normalize(&self, m: &mut Array2<f32>) -> Result<(), DatasetError> {
        self.check(m.ncols())?;
        for (d, mut col) in m.axis_iter_mut(Axis(1)).enumerate() {
            let (mu, inv) = (self.mean[d], 1.0 / self.std[d]);
            col.mapv_inplace(|x| (x - mu) * inv);
        }
        Ok(())
    }

    /// The inverse of [`Normalizer::normalize`].
    pub fn denormalize(&self, m: &mut Array2<f32>) -> Result<(), DatasetError> {
        self.check(m.ncols())?;
        for (d, mut col) in m.axis_iter_mut(Axis(1)).enumerate() {
            let (mu, sd) = (self.mean[d], self.std[d]);
            col.mapv_inplace(|x| x * sd + mu);
        }
        Ok(())
    }

    /// `(x − mean) / std` per channel of an N × C × H × W batch.
    pub fn normalize_images(&self, images: &mut Array4<f32>) -> Result<(), DatasetError> {
        self.check(images.len_of(Axis(1)))?;
        for (c, mut plane) in images.axis_iter_mut(Axis(1)).enumerate() {
            let (mu, inv) = (self.mean[c], 1.0 / self.std[c]);
            plane.mapv_inplace(|x| (x - mu) * inv);
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(
    clippy::float_cmp,
    reason = "small integers and powers of two are exact in f32"
)]
mod tests {
    use super::*;
    use crate::layout::stats::{FeatureStats, StatValues};

    fn stats() -> Stats {
        let f = |mean: Vec<f64>, std: Vec<f64>| FeatureStats {
            min: StatValues::Flat(vec![0.0; mean.len()]),
            max: StatValues::Flat(vec![0.0; mean.len()]),
            mean: StatValues::Flat(mean),
            std: StatValues::Flat(std),
            count: [1],
            q01: None,
            q10: None,
            q50: None,
            q90: None,
            q99: None,
        };
        Stats(
            [
                ("a".to_owned(), f(vec![1.0, 10.0], vec![2.0, 0.0])),
                (
                    "img".to_owned(),
                    f(vec![0.5, 0.5, 0.0], vec![0.5, 0.25, 1.0]),
                ),
            ]
            .into(),
        )
    }

    #[test]
    fn normalize_round_trips_and_keeps_constant_features_centred() {
        let n = stats().normalizer("a").unwrap();
        let mut m = ndarray::arr2(&[[3.0, 10.0], [1.0, 12.0]]);
        n.normalize(&mut m).unwrap();
        assert_eq!(m, ndarray::arr2(&[[1.0, 0.0], [0.0, 2.0]]));
        n.denormalize(&mut m).unwrap();
        assert_eq!(m, ndarray::arr2(&[[3.0, 10.0], [1.0, 12.0]]));
        let mut wrong = Array2::zeros((1, 3));
        assert!(matches!(
            n.normalize(&mut wrong),
            Err(DatasetError::StatsShape {
                stats: 2,
                data: 3,
                ..
            })
        ));
        assert!(matches!(
            stats().normalizer("missing"),
            Err(DatasetError::NoStats { .. })
        ));
    }

    #[test]
    fn images_are_normalised_per_channel() {
        let n = stats().normalizer("img").unwrap();
        let mut img = Array4::from_elem((2, 3, 2, 2), 1.0f32);
        n.normalize_images(&mut img).unwrap();
        assert_eq!(img[[1, 0, 1, 1]], 1.0);
        assert_eq!(img[[0, 1, 0, 0]], 2.0);
        assert_eq!(img[[0, 2, 1, 0]], 1.0);
    }
}
