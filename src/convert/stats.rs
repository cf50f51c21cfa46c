//! Convert, statistics: per-feature min/max/mean/std/count accumulated per episode and merged over the train
//! split only (`meta/stats.json`). Images: per channel in [0, 1], shape (3, 1, 1), from a sample of frames,
//! with an exact 256-bin histogram per channel for their quantiles (float quantiles: [`super::quantile`]).

use std::collections::BTreeMap;

use arrow_array::Array as _;
use arrow_array::cast::AsArray as _;
use serde::{Deserialize, Serialize};

use super::quantile::histogram_quantile;
use crate::layout::columns::{self as cols, float_list_values};
use crate::layout::stats::{self as stats_json, QUANTILES, StatValues};

/// Running moments of a vector feature.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VecStats {
    pub count: u64,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub sum: Vec<f64>,
    pub sum_sq: Vec<f64>,
    /// u8 features (images): 256 counts per element, of the raw values (before the scaling by 1/255).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hist: Vec<u64>,
    /// Images: how many frames were sampled (`count` is their pixels). LeRobot's `count` of an image feature
    /// is this number, and its merge weighs each dataset's image statistics by it.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub samples: u64,
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl VecStats {
    fn ensure(&mut self, dim: usize) {
        if self.min.is_empty() {
            self.min = vec![f64::INFINITY; dim];
            self.max = vec![f64::NEG_INFINITY; dim];
            self.sum = vec![0.0; dim];
            self.sum_sq = vec![0.0; dim];
        }
    }

    /// Adds rows of `dim` values each (row-major).
    pub(crate) fn push_rows(&mut self, values: &[f32], dim: usize) {
        if dim == 0 {
            return;
        }
        self.ensure(dim);
        for row in values.chunks_exact(dim) {
            for (d, &v) in row.iter().enumerate() {
                let v = f64::from(v);
                self.min[d] = self.min[d].min(v);
                self.max[d] = self.max[d].max(v);
                self.sum[d] += v;
                self.sum_sq[d] += v * v;
            }
        }
        self.count += (values.len() / dim) as u64;
    }

    /// Adds rows of `dim` `f64` values each (row-major): any numeric column, for `check`.
    pub(crate) fn push_rows_f64(&mut self, values: &[f64], dim: usize) {
        if dim == 0 {
            return;
        }
        self.ensure(dim);
        for row in values.chunks_exact(dim) {
            for (d, &v) in row.iter().enumerate() {
                self.min[d] = self.min[d].min(v);
                self.max[d] = self.max[d].max(v);
                self.sum[d] += v;
                self.sum_sq[d] += v * v;
            }
        }
        self.count += (values.len() / dim) as u64;
    }

    /// Merges another accumulator of the same dimension.
    pub fn merge(&mut self, o: &VecStats) {
        if o.count == 0 {
            return;
        }
        self.ensure(o.min.len());
        for d in 0..self.min.len() {
            self.min[d] = self.min[d].min(o.min[d]);
            self.max[d] = self.max[d].max(o.max[d]);
            self.sum[d] += o.sum[d];
            self.sum_sq[d] += o.sum_sq[d];
        }
        if self.hist.len() < o.hist.len() {
            self.hist.resize(o.hist.len(), 0);
        }
        for (a, b) in self.hist.iter_mut().zip(&o.hist) {
            *a += b;
        }
        self.count += o.count;
        self.samples += o.samples;
    }

    #[must_use]
    pub fn mean(&self) -> Vec<f64> {
        let n = self.count.max(1) as f64;
        self.sum.iter().map(|s| s / n).collect()
    }

    #[must_use]
    pub fn std(&self) -> Vec<f64> {
        let n = self.count.max(1) as f64;
        self.sum
            .iter()
            .zip(&self.sum_sq)
            .map(|(s, q)| (q / n - (s / n) * (s / n)).max(0.0).sqrt())
            .collect()
    }

    /// The quantiles of a u8 feature from its histograms, scaled to [0, 1]; `None` without histograms.
    #[must_use]
    pub(crate) fn hist_quantiles(&self) -> Option<Vec<(&'static str, Vec<f64>)>> {
        if self.hist.is_empty() {
            return None;
        }
        QUANTILES
            .iter()
            .map(|&(q, k)| {
                self.hist
                    .chunks_exact(256)
                    .map(|h| histogram_quantile(h, q, 255.0))
                    .collect::<Option<Vec<f64>>>()
                    .map(|v| (k, v))
            })
            .collect()
    }

    /// The LeRobot `stats.json` entry with `quantiles` (key, one value per element); images have their values
    /// per channel (shape (3, 1, 1)) and count the sampled frames, as LeRobot does.
    #[must_use]
    pub(crate) fn to_feature_stats(
        &self,
        image: bool,
        quantiles: Option<Vec<(&'static str, Vec<f64>)>>,
    ) -> stats_json::FeatureStats {
        let wrap = |v: Vec<f64>| StatValues::new(v, image);
        let mut out = stats_json::FeatureStats {
            count: [if image { self.samples } else { self.count }],
            max: wrap(self.max.clone()),
            mean: wrap(self.mean()),
            min: wrap(self.min.clone()),
            q01: None,
            q10: None,
            q50: None,
            q90: None,
            q99: None,
            std: wrap(self.std()),
        };
        for (k, v) in quantiles.unwrap_or_default() {
            out.set_quantile(k, wrap(v));
        }
        out
    }
}

/// Running moments of several features, by column name (what `stats.json` is computed from).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Moments(pub BTreeMap<String, VecStats>);

impl Moments {
    /// Adds every float vector column of `batch` named in `columns`.
    pub(crate) fn push_batch(&mut self, batch: &arrow_array::RecordBatch, columns: &[String]) {
        for name in columns {
            if let Some(col) = batch.column_by_name(name)
                && let Some(list) = col.as_fixed_size_list_opt()
            {
                let (values, dim) = float_list_values(list);
                self.0
                    .entry(name.clone())
                    .or_default()
                    .push_rows(values, dim);
            }
        }
    }

    /// Adds the pixels of one rgb8 image (values / 255) to `column`.
    pub(crate) fn push_rgb8(&mut self, column: &str, pixels: &[u8]) {
        self.push_rgb8_histogram(column, &rgb8_histogram(pixels));
    }

    /// Adds one rgb8 image given by its [`rgb8_histogram`] to `column`.
    pub(crate) fn push_rgb8_histogram(&mut self, column: &str, hist: &Rgb8Histogram) {
        let s = self.0.entry(column.to_owned()).or_default();
        s.ensure(3);
        if s.hist.is_empty() {
            s.hist = vec![0; 3 * 256];
        }
        let m = Rgb8Moments::of(hist);
        for c in 0..3 {
            s.min[c] = s.min[c].min(f64::from(m.min[c]) / 255.0);
            s.max[c] = s.max[c].max(f64::from(m.max[c]) / 255.0);
            s.sum[c] += m.sum[c] as f64 / 255.0;
            s.sum_sq[c] += m.sum_sq[c] as f64 / (255.0 * 255.0);
        }
        for (a, &b) in s.hist.iter_mut().zip(hist.iter()) {
            *a += u64::from(b);
        }
        s.count += hist[..256].iter().map(|&c| u64::from(c)).sum::<u64>();
        s.samples += 1;
    }

    pub fn merge(&mut self, o: &Moments) {
        for (k, v) in &o.0 {
            self.0.entry(k.clone()).or_default().merge(v);
        }
    }
}

/// Per-channel counts of each value of one rgb8 image: `[channel * 256 + value]`.
pub(crate) type Rgb8Histogram = [u32; 3 * 256];

/// The per-channel histogram of rgb8 pixels (an image has fewer than 2³² pixels). Two sets of tables for
/// alternate pixels, so that runs of equal pixels (flat backgrounds) do not serialise on one counter.
#[must_use]
pub(crate) fn rgb8_histogram(pixels: &[u8]) -> Rgb8Histogram {
    let mut a = [0u32; 3 * 256];
    let mut b = [0u32; 3 * 256];
    let pairs = pixels.chunks_exact(6);
    let tail = pairs.remainder();
    for p in pairs {
        a[usize::from(p[0])] += 1;
        a[256 + usize::from(p[1])] += 1;
        a[512 + usize::from(p[2])] += 1;
        b[usize::from(p[3])] += 1;
        b[256 + usize::from(p[4])] += 1;
        b[512 + usize::from(p[5])] += 1;
    }
    for p in tail.chunks_exact(3) {
        for (c, &v) in p.iter().enumerate() {
            a[c * 256 + usize::from(v)] += 1;
        }
    }
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
    a
}

/// Exact per-channel integer moments of rgb8 pixels.
#[derive(Debug, PartialEq, Eq)]
struct Rgb8Moments {
    min: [u8; 3],
    max: [u8; 3],
    sum: [u64; 3],
    sum_sq: [u64; 3],
}

impl Rgb8Moments {
    /// From the image's histogram (min/max 255/0 when it is empty).
    fn of(hist: &Rgb8Histogram) -> Rgb8Moments {
        let mut m = Rgb8Moments {
            min: [255; 3],
            max: [0; 3],
            sum: [0; 3],
            sum_sq: [0; 3],
        };
        for c in 0..3 {
            for (v, &n) in hist[c * 256..(c + 1) * 256].iter().enumerate() {
                if n > 0 {
                    let v8 = v as u8;
                    m.min[c] = m.min[c].min(v8);
                    m.max[c] = m.max[c].max(v8);
                    m.sum[c] += u64::from(n) * v as u64;
                    m.sum_sq[c] += u64::from(n) * (v * v) as u64;
                }
            }
        }
        m
    }
}

/// Adds frame-table rows the way the converter does: every float vector column in `float_columns`, and the
/// decoded PNG of each row whose `frame_index` is a multiple of `image_every` (`check` and `merge` recompute
/// stats from the data with this). Returns the first row whose image is not a decodable PNG.
pub(crate) fn push_frames(
    stats: &mut Moments,
    batch: &arrow_array::RecordBatch,
    float_columns: &[String],
    image_every: u64,
) -> Result<(), (usize, String)> {
    stats.push_batch(batch, float_columns);
    let frames = batch
        .column_by_name(cols::FRAME_INDEX)
        .and_then(|c| c.as_primitive_opt::<arrow_array::types::Int64Type>())
        .ok_or((0, "no int64 frame_index column".to_owned()))?;
    let rows: Vec<usize> = (0..batch.num_rows())
        .filter(|&r| (frames.value(r) as u64).is_multiple_of(image_every))
        .collect();
    // Every image column (ours: `observation.image`; a mapped dataset's `observation.images.*`).
    let image_columns: Vec<String> = batch
        .schema()
        .fields()
        .iter()
        .filter(|f| f.data_type() == &cols::image_type())
        .map(|f| f.name().clone())
        .collect();
    // None at all: a mapped dataset without cameras (a missing image column of ours is a schema problem).
    for column in &image_columns {
        push_image_column(stats, batch, column, &rows)?;
    }
    Ok(())
}

fn push_image_column(
    stats: &mut Moments,
    batch: &arrow_array::RecordBatch,
    column: &str,
    rows: &[usize],
) -> Result<(), (usize, String)> {
    use rayon::prelude::*;
    let images = batch
        .column_by_name(column)
        .and_then(|c| c.as_struct_opt())
        .and_then(|s| s.column_by_name("bytes"))
        .and_then(|b| b.as_binary_opt::<i32>())
        .ok_or((0, "no image struct with binary bytes".to_owned()))?;
    let decoded: Vec<Result<Vec<u8>, (usize, String)>> = rows
        .par_iter()
        .map(|&r| {
            if images.is_null(r) {
                return Err((r, "null image bytes".to_owned()));
            }
            image::load_from_memory_with_format(images.value(r), image::ImageFormat::Png)
                .map(|img| img.to_rgb8().into_raw())
                .map_err(|e| (r, e.to_string()))
        })
        .collect();
    for px in decoded {
        stats.push_rgb8(column, &px?);
    }
    Ok(())
}

/// The bookkeeping columns every dataset has, whose statistics LeRobot also records (in `stats.json` and per
/// episode), in its order.
pub(crate) const INDEX_COLUMNS: [&str; 5] = [
    cols::TIMESTAMP,
    cols::FRAME_INDEX,
    cols::EPISODE_INDEX,
    cols::INDEX,
    cols::TASK_INDEX,
];

/// Where an episode's rows are: the statistics of the bookkeeping columns follow from it alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeSpan {
    pub episode_index: i64,
    /// `index` of its first row.
    pub from: i64,
    pub length: u64,
    /// Its `task_index` (one per episode).
    pub task_index: i64,
}

/// A column's values over episodes as runs `start, start + step, …` (`length` values, `step` 0 or 1).
struct Run {
    start: i64,
    step: i64,
    length: u64,
}

impl Run {
    fn count_le(&self, v: i64) -> u64 {
        if v < self.start {
            0
        } else if self.step == 0 {
            self.length
        } else {
            ((v - self.start + 1) as u64).min(self.length)
        }
    }
}

/// The `k`-th smallest (from 0) of the values of `runs`, with `lo..=hi` bounding them.
fn kth(runs: &[Run], k: u64, mut lo: i64, mut hi: i64) -> i64 {
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if runs.iter().map(|r| r.count_le(mid)).sum::<u64>() > k {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    lo
}

/// `stats.json` entries of [`INDEX_COLUMNS`] over the rows of `spans` (the train episodes, or one episode):
/// moments from every value, quantiles exact (numpy's `linear`), `timestamp` as the data hold it
/// (`frame_index / fps` in float32). Nothing when `spans` has no rows.
#[must_use]
pub(crate) fn index_column_stats(
    spans: &[EpisodeSpan],
    fps: u32,
) -> Vec<(&'static str, stats_json::FeatureStats)> {
    let n: u64 = spans.iter().map(|s| s.length).sum();
    if n == 0 {
        return Vec::new();
    }
    let runs_of = |column: &str| -> Vec<Run> {
        spans
            .iter()
            .filter(|s| s.length > 0)
            .map(|s| match column {
                cols::EPISODE_INDEX => Run {
                    start: s.episode_index,
                    step: 0,
                    length: s.length,
                },
                cols::INDEX => Run {
                    start: s.from,
                    step: 1,
                    length: s.length,
                },
                cols::TASK_INDEX => Run {
                    start: s.task_index,
                    step: 0,
                    length: s.length,
                },
                _ => Run {
                    start: 0,
                    step: 1,
                    length: s.length,
                },
            })
            .collect()
    };
    INDEX_COLUMNS
        .iter()
        .map(|&column| {
            let runs = runs_of(column);
            let value = |v: i64| -> f64 {
                if column == cols::TIMESTAMP {
                    f64::from(cols::timestamp_s(v, fps))
                } else {
                    v as f64
                }
            };
            let mut m = VecStats::default();
            m.ensure(1);
            let (mut lo, mut hi) = (i64::MAX, i64::MIN);
            for r in &runs {
                let last = r.start + r.step * (r.length as i64 - 1);
                lo = lo.min(r.start);
                hi = hi.max(last);
                for i in 0..r.length as i64 {
                    let v = value(r.start + r.step * i);
                    m.sum[0] += v;
                    m.sum_sq[0] += v * v;
                }
            }
            m.min[0] = value(lo);
            m.max[0] = value(hi);
            m.count = n;
            let quantiles = QUANTILES
                .iter()
                .map(|&(q, key)| {
                    let v =
                        super::quantile::linear_quantile(n, q, |k| value(kth(&runs, k, lo, hi)));
                    (key, vec![v])
                })
                .collect();
            (column, m.to_feature_stats(false, Some(quantiles)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_and_merge() {
        let mut a = VecStats::default();
        a.push_rows(&[1.0, 10.0, 3.0, 30.0], 2);
        let mut b = VecStats::default();
        b.push_rows(&[5.0, 50.0], 2);
        a.merge(&b);
        assert_eq!(a.count, 3);
        assert_eq!(a.mean(), vec![3.0, 30.0]);
        assert!((a.std()[0] - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(
            (a.min.clone(), a.max.clone()),
            (vec![1.0, 10.0], vec![5.0, 50.0])
        );
    }

    proptest::proptest! {
        #[test]
        fn histogram_moments_equal_the_plain_loop(pixels in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            let pixels = &pixels[..pixels.len() / 3 * 3];
            let mut want = Rgb8Moments { min: [255; 3], max: [0; 3], sum: [0; 3], sum_sq: [0; 3] };
            let mut hist = [0u32; 768];
            for p in pixels.chunks_exact(3) {
                for (c, &v) in p.iter().enumerate() {
                    want.min[c] = want.min[c].min(v);
                    want.max[c] = want.max[c].max(v);
                    want.sum[c] += u64::from(v);
                    want.sum_sq[c] += u64::from(v) * u64::from(v);
                    hist[c * 256 + usize::from(v)] += 1;
                }
            }
            proptest::prop_assert_eq!(rgb8_histogram(pixels), hist);
            proptest::prop_assert_eq!(Rgb8Moments::of(&hist), want);
        }
    }

    #[test]
    fn index_column_stats_are_numpys() {
        // Two episodes: 0 with 4 rows (index 0..4), 2 with 3 rows (index 7..10), 10 fps.
        let spans = [
            EpisodeSpan {
                episode_index: 0,
                from: 0,
                length: 4,
                task_index: 0,
            },
            EpisodeSpan {
                episode_index: 2,
                from: 7,
                length: 3,
                task_index: 0,
            },
        ];
        let got: BTreeMap<&str, serde_json::Value> = index_column_stats(&spans, 10)
            .into_iter()
            .map(|(k, v)| (k, serde_json::to_value(v).unwrap()))
            .collect();
        // frame_index values 0 0 1 1 2 2 3: numpy.quantile(…, 0.5) = 1, 0.9 → rank 5.4 → 2 + 0.4 = 2.4.
        let f = &got[cols::FRAME_INDEX];
        assert_eq!(f["count"], serde_json::json!([7]));
        assert_eq!(f["q50"], serde_json::json!([1.0]));
        assert!((f["q90"][0].as_f64().unwrap() - 2.4).abs() < 1e-12);
        assert_eq!(
            (f["min"][0].as_f64(), f["max"][0].as_f64()),
            (Some(0.0), Some(3.0))
        );
        assert!((f["mean"][0].as_f64().unwrap() - 9.0 / 7.0).abs() < 1e-12);
        // index 0 1 2 3 7 8 9: q50 = 3, q10 → rank 0.6 → 0.6.
        let i = &got[cols::INDEX];
        assert_eq!(i["q50"], serde_json::json!([3.0]));
        assert!((i["q10"][0].as_f64().unwrap() - 0.6).abs() < 1e-12);
        // episode_index 0 0 0 0 2 2 2: q50 = 0, q90 → rank 5.4 → 2.
        assert_eq!(got[cols::EPISODE_INDEX]["q90"], serde_json::json!([2.0]));
        assert_eq!(got[cols::TASK_INDEX]["max"], serde_json::json!([0.0]));
        // timestamp = frame_index / 10 in float32.
        assert_eq!(
            got[cols::TIMESTAMP]["max"],
            serde_json::json!([f64::from(0.3f32)])
        );
        assert!(index_column_stats(&[], 10).is_empty());
    }

    #[test]
    fn image_stats_are_per_channel_in_unit_range() {
        let mut f = Moments::default();
        f.push_rgb8("img", &[0, 255, 51, 255, 255, 51]);
        let s = &f.0["img"];
        assert_eq!(s.mean(), vec![0.5, 1.0, 0.2]);
        let j = serde_json::to_value(s.to_feature_stats(true, s.hist_quantiles())).unwrap();
        assert_eq!(j["mean"][2][0][0], 0.2);
        // One frame sampled (of two pixels): LeRobot counts frames.
        assert_eq!(j["count"][0], 1);
        assert_eq!(s.count, 2);
        // Channel 0 holds [0, 255]: q50 at rank 0.5 → 0.5; q99 at rank 0.99.
        assert_eq!(j["q50"][0][0][0], 0.5);
        assert_eq!(j["q99"][0][0][0], 0.99);
        assert_eq!(j["q10"][2][0][0], 0.2);
    }
}
