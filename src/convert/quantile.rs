//! Convert, quantiles: the train split's frames (float vector columns; the sampled images' u8 pixels) →
//! `q01 q10 q50 q90 q99` of `meta/stats.json` (LeRobot v3.0 keys, same shapes as `mean`).
//!
//! Every summary here is bounded in memory and mergeable, and its result depends only on the multiset of
//! values it saw — never on their order, on `--jobs` or on how the work was split — so `convert`, `merge` and
//! `check` reach the same numbers by different paths:
//! - u8 pixels: a 256-bin histogram per channel (exact).
//! - float columns: per element, a sparse histogram over the order-preserving bit pattern of each `f32`. It is
//!   exact (one bucket per distinct value) until it holds more than [`MAX_BUCKETS`] buckets; then low bits are
//!   dropped from every key, one bit at a time, to the finest width that fits. Dropping bits commutes with
//!   adding counts, so the width reached is the finest that fits the whole multiset, whatever the merge tree.
//!
//! The quantile of a summary is numpy's default (`linear`): rank `h = (n − 1) q`, interpolated between the
//! values at ranks `⌊h⌋` and `⌊h⌋ + 1`; a coarsened bucket stands for the midpoint of its range clamped to
//! the element's exact min and max (which ranks 0 and n − 1 give as they are). NaN values are left out (as `numpy.nanquantile` does).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use rayon::prelude::*;

pub(crate) use crate::layout::stats::QUANTILES;

/// Buckets a float summary may hold before it coarsens (≈ 128 KiB per element).
pub(crate) const MAX_BUCKETS: usize = 1 << 13;

/// The `f32`'s bits mapped so that unsigned order is numeric order (negative values flipped).
fn key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 == 0 {
        b | 0x8000_0000
    } else {
        !b
    }
}

/// The inverse of [`key`].
fn from_key(k: u32) -> f32 {
    f32::from_bits(if k & 0x8000_0000 == 0 {
        !k
    } else {
        k & 0x7fff_ffff
    })
}

/// The quantile `q` of `n` sorted values given by `at(rank)` (numpy's `linear` method).
pub(crate) fn linear_quantile(n: u64, q: f64, at: impl Fn(u64) -> f64) -> f64 {
    let h = (n - 1) as f64 * q;
    let lo = h.floor() as u64;
    let frac = h - lo as f64;
    let a = at(lo);
    if frac == 0.0 || lo + 1 >= n {
        return a;
    }
    a + (at(lo + 1) - a) * frac
}

/// A bounded, mergeable summary of the `f32` values of one element of a feature.
#[derive(Debug, Clone, Default)]
pub struct FloatSketch {
    /// Low key bits dropped from every bucket.
    level: u32,
    /// (key >> level, count), sorted by key, counts > 0.
    buckets: Vec<(u32, u64)>,
    /// Exact keys of the smallest and largest value in `buckets`.
    min_key: u32,
    max_key: u32,
    /// Keys pushed and not yet in `buckets` (exact, unsorted, no NaN), merged in once there are about
    /// [`MAX_BUCKETS`] of them: a merge costs a pass over the whole summary, so merging every small batch
    /// (a row group's thousand frames) would cost several passes per value.
    pending: Vec<u32>,
}

/// Equal when they summarise to the same buckets, whatever is still pending.
impl PartialEq for FloatSketch {
    fn eq(&self, other: &FloatSketch) -> bool {
        let (a, b) = (self.settled(), other.settled());
        (a.level, &a.buckets, a.min_key, a.max_key) == (b.level, &b.buckets, b.min_key, b.max_key)
    }
}

impl Eq for FloatSketch {}

impl FloatSketch {
    /// Values summarised (NaN excluded).
    #[must_use]
    pub fn count(&self) -> u64 {
        self.buckets.iter().map(|b| b.1).sum::<u64>() + self.pending.len() as u64
    }

    /// Adds values (NaN values are skipped).
    pub fn push(&mut self, values: impl Iterator<Item = f32>) {
        self.pending.extend(values.filter(|v| !v.is_nan()).map(key));
        if self.pending.len() >= MAX_BUCKETS {
            self.flush();
        }
    }

    /// Merges the pending keys into the buckets.
    fn flush(&mut self) {
        let mut keys = std::mem::take(&mut self.pending);
        let (Some(&min_key), Some(&max_key)) = (keys.iter().min(), keys.iter().max()) else {
            return;
        };
        // Brought to the summary's level first: the merge then has nothing to coarsen.
        let level = self.level;
        if level > 0 {
            for k in &mut keys {
                *k = k.checked_shr(level).unwrap_or(0);
            }
        }
        keys.sort_unstable();
        let batch = FloatSketch {
            level,
            min_key,
            max_key,
            buckets: run_lengths(keys.iter().map(|&k| (k, 1))),
            pending: Vec::new(),
        };
        self.merge_buckets(&batch);
        keys.clear();
        self.pending = keys;
    }

    /// This summary with nothing pending.
    fn settled(&self) -> std::borrow::Cow<'_, FloatSketch> {
        if self.pending.is_empty() {
            std::borrow::Cow::Borrowed(self)
        } else {
            let mut settled = self.clone();
            settled.flush();
            std::borrow::Cow::Owned(settled)
        }
    }

    /// Adds another summary: the result is the summary of both multisets.
    pub fn merge(&mut self, other: &FloatSketch) {
        self.merge_buckets(other);
        self.pending.extend_from_slice(&other.pending);
        if self.pending.len() >= MAX_BUCKETS {
            self.flush();
        }
    }

    /// Merges `other`'s buckets (not its pending keys) into ours.
    fn merge_buckets(&mut self, other: &FloatSketch) {
        if other.buckets.is_empty() {
            return;
        }
        if self.buckets.is_empty() {
            self.level = other.level;
            self.buckets.clone_from(&other.buckets);
            self.min_key = other.min_key;
            self.max_key = other.max_key;
            self.fit();
            return;
        }
        if other.level > self.level {
            coarsen_in_place(&mut self.buckets, other.level - self.level);
            self.level = other.level;
        }
        // One pass and one allocation, the next bucket chosen without a branch (the two sides interleave
        // at random: a branch there mispredicts half the time).
        let coarsened;
        let theirs: &[(u32, u64)] = if self.level > other.level {
            coarsened = coarsened_copy(&other.buckets, self.level - other.level);
            &coarsened
        } else {
            &other.buckets
        };
        let ours = &self.buckets;
        let mut merged: Vec<(u32, u64)> = Vec::with_capacity(ours.len() + theirs.len());
        let (mut next_ours, mut next_theirs) = (0, 0);
        while next_ours < ours.len() && next_theirs < theirs.len() {
            let (x, y) = (ours[next_ours], theirs[next_theirs]);
            let take_ours = x.0 <= y.0;
            let (bucket, count) = if take_ours { x } else { y };
            next_ours += usize::from(take_ours);
            next_theirs += usize::from(!take_ours);
            push_bucket(&mut merged, bucket, count);
        }
        for &(bucket, count) in ours[next_ours..].iter().chain(&theirs[next_theirs..]) {
            push_bucket(&mut merged, bucket, count);
        }
        self.buckets = merged;
        self.min_key = self.min_key.min(other.min_key);
        self.max_key = self.max_key.max(other.max_key);
        self.fit();
    }

    /// Coarsens to the finest level at which the buckets fit, in one pass: two neighbouring buckets become
    /// one once the bits dropped reach the length of their keys' XOR.
    fn fit(&mut self) {
        if self.buckets.len() <= MAX_BUCKETS {
            return;
        }
        let mut joined_at = [0usize; 33];
        for pair in self.buckets.windows(2) {
            joined_at[(u32::BITS - (pair[0].0 ^ pair[1].0).leading_zeros()) as usize] += 1;
        }
        let (mut len, mut bits) = (self.buckets.len(), 0);
        while len > MAX_BUCKETS {
            bits += 1;
            len -= joined_at[bits];
        }
        coarsen_in_place(&mut self.buckets, bits as u32);
        self.level += bits as u32;
    }

    /// The value a bucket stands for: exact at level 0, else its range's midpoint clamped to [min, max].
    fn bucket_value(&self, bucket: u32) -> f64 {
        if self.level == 0 {
            return f64::from(from_key(bucket));
        }
        let lo = (u64::from(bucket) << self.level)
            .clamp(u64::from(self.min_key), u64::from(self.max_key)) as u32;
        let hi = ((u64::from(bucket) << self.level) | ((1u64 << self.level) - 1))
            .clamp(u64::from(self.min_key), u64::from(self.max_key)) as u32;
        f64::midpoint(f64::from(from_key(lo)), f64::from(from_key(hi)))
    }

    /// The value at `rank` (0-based) in sorted order of `n` values: exact at the ends (the min and max).
    fn at_rank(&self, rank: u64, n: u64) -> f64 {
        if rank == 0 {
            return f64::from(from_key(self.min_key));
        }
        if rank + 1 >= n {
            return f64::from(from_key(self.max_key));
        }
        let mut seen = 0u64;
        for &(k, c) in &self.buckets {
            seen += c;
            if rank < seen {
                return self.bucket_value(k);
            }
        }
        self.bucket_value(self.buckets.last().expect("invariant: not empty").0)
    }

    /// The quantile `q` in [0, 1]; `None` without values.
    #[must_use]
    pub(crate) fn quantile(&self, q: f64) -> Option<f64> {
        let settled = self.settled();
        let n = settled.count();
        (n > 0).then(|| linear_quantile(n, q, |r| settled.at_rank(r, n)))
    }
}

/// Sorted (key, count) pairs with equal keys summed.
fn run_lengths(sorted: impl Iterator<Item = (u32, u64)>) -> Vec<(u32, u64)> {
    let mut out: Vec<(u32, u64)> = Vec::new();
    for (k, c) in sorted {
        push_bucket(&mut out, k, c);
    }
    out
}

/// Appends a bucket to sorted buckets, adding to the last one when the key is the same.
fn push_bucket(buckets: &mut Vec<(u32, u64)>, bucket: u32, count: u64) {
    match buckets.last_mut() {
        Some((last, n)) if *last == bucket => *n += count,
        _ => buckets.push((bucket, count)),
    }
}

/// A copy of `buckets` with `bits` low bits dropped from every key.
fn coarsened_copy(buckets: &[(u32, u64)], bits: u32) -> Vec<(u32, u64)> {
    let mut out = buckets.to_vec();
    coarsen_in_place(&mut out, bits);
    out
}

/// Drops `bits` low bits from every key, in place (order is kept, so equal neighbours merge).
fn coarsen_in_place(buckets: &mut Vec<(u32, u64)>, bits: u32) {
    let mut out = 0;
    for i in 0..buckets.len() {
        let (k, c) = buckets[i];
        let k = k.checked_shr(bits).unwrap_or(0);
        if out > 0 && buckets[out - 1].0 == k {
            buckets[out - 1].1 += c;
        } else {
            buckets[out] = (k, c);
            out += 1;
        }
    }
    buckets.truncate(out);
}

/// The quantile `q` of u8 values from their 256-bin histogram, each value divided by `divisor`; `None` when
/// empty.
#[must_use]
pub(crate) fn histogram_quantile(hist: &[u64], q: f64, divisor: f64) -> Option<f64> {
    let n: u64 = hist.iter().sum();
    (n > 0).then(|| {
        linear_quantile(n, q, |rank| {
            let mut seen = 0u64;
            for (v, &c) in hist.iter().enumerate() {
                seen += c;
                if rank < seen {
                    return v as f64 / divisor;
                }
            }
            (hist.len() - 1) as f64 / divisor
        })
    })
}

/// Float summaries of several features, by column name, one per element.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FloatSketches(pub BTreeMap<String, Vec<FloatSketch>>);

impl FloatSketches {
    /// Adds every `fixed_size_list<float32>` column of `batch` named in `columns`.
    pub(crate) fn push_batch(&mut self, batch: &RecordBatch, columns: &[String]) {
        for name in columns {
            if let Some(list) = batch
                .column_by_name(name)
                .and_then(|c| c.as_fixed_size_list_opt())
            {
                let (values, dim) = crate::layout::columns::float_list_values(list);
                let sketches = self.0.entry(name.clone()).or_default();
                if sketches.len() < dim {
                    sketches.resize_with(dim, FloatSketch::default);
                }
                for (d, s) in sketches.iter_mut().enumerate().take(dim) {
                    s.push(values.iter().skip(d).step_by(dim).copied());
                }
            }
        }
    }

    pub fn merge(&mut self, other: &FloatSketches) {
        for (name, theirs) in &other.0 {
            let ours = self.0.entry(name.clone()).or_default();
            if ours.len() < theirs.len() {
                ours.resize_with(theirs.len(), FloatSketch::default);
            }
            for (a, b) in ours.iter_mut().zip(theirs) {
                a.merge(b);
            }
        }
    }

    /// Merges every summary's pending keys into its buckets, the elements in parallel on the pool (the
    /// quantiles then read the buckets as they are).
    pub(crate) fn settle(&mut self) {
        self.0
            .values_mut()
            .flat_map(|sketches| sketches.iter_mut())
            .collect::<Vec<_>>()
            .into_par_iter()
            .for_each(FloatSketch::flush);
    }

    /// The quantiles of a feature, `[(key, one value per element)]`; `None` when it has no values.
    #[must_use]
    pub fn quantiles(&self, name: &str) -> Option<Vec<(&'static str, Vec<f64>)>> {
        let sketches: Vec<_> = self.0.get(name)?.iter().map(FloatSketch::settled).collect();
        QUANTILES
            .iter()
            .map(|&(q, k)| {
                sketches
                    .iter()
                    .map(|s| s.quantile(q))
                    .collect::<Option<Vec<f64>>>()
                    .map(|v| (k, v))
            })
            .collect()
    }
}

/// An episode's float quantiles, taken from its summaries when the worker has written its rows: by column,
/// one list per [`QUANTILES`] key (in that order), one value per element. What `meta/episodes` holds as
/// `stats/<feature>/q01…q99`, without reading the data files back.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct EpisodeQuantiles(BTreeMap<String, Vec<Vec<f64>>>);

impl EpisodeQuantiles {
    #[must_use]
    pub(crate) fn of(sketches: &FloatSketches) -> EpisodeQuantiles {
        EpisodeQuantiles(
            sketches
                .0
                .keys()
                .filter_map(|name| {
                    let q = sketches.quantiles(name)?;
                    Some((name.clone(), q.into_iter().map(|(_, v)| v).collect()))
                })
                .collect(),
        )
    }

    /// A column's quantiles as [`FloatSketches::quantiles`] gives them.
    #[must_use]
    pub(crate) fn get(&self, name: &str) -> Option<Vec<(&'static str, Vec<f64>)>> {
        let values = self.0.get(name)?;
        Some(
            QUANTILES
                .iter()
                .map(|&(_, k)| k)
                .zip(values.iter().cloned())
                .collect(),
        )
    }
}

/// Float summaries folded together by the workers as they finish their files: one summary per element,
/// each behind its own lock, so two workers adding at once only wait for each other on the element both are
/// merging, and the merges (with their flushes) are done by the workers, not after them. Memory is one
/// summary whatever the number of inputs, and the result (a function of the multiset of values) does not
/// depend on the order of the adds.
#[derive(Debug, Default)]
pub(crate) struct SketchPool(Mutex<BTreeMap<String, Vec<Arc<Mutex<FloatSketch>>>>>);

/// A lock, also when a panicking thread held it (the summaries stay consistent: a merge has no partial state
/// that a later merge or flush would misread).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl SketchPool {
    /// Merges `sketches` into the pool's summaries.
    pub(crate) fn add(&self, sketches: &FloatSketches) {
        for (name, theirs) in &sketches.0 {
            let ours: Vec<Arc<Mutex<FloatSketch>>> = {
                let mut map = lock(&self.0);
                let ours = map.entry(name.clone()).or_default();
                if ours.len() < theirs.len() {
                    ours.resize_with(theirs.len(), Arc::default);
                }
                ours.clone()
            };
            for (ours, theirs) in ours.iter().zip(theirs) {
                lock(ours).merge(theirs);
            }
        }
    }

    /// The summary of everything added, settled (its quantiles read the buckets as they are).
    #[must_use]
    pub fn finish(self) -> FloatSketches {
        let map = self
            .0
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut out = FloatSketches(
            map.into_iter()
                .map(|(name, sketches)| {
                    let sketches = sketches.iter().map(|s| std::mem::take(&mut *lock(s)));
                    (name, sketches.collect())
                })
                .collect(),
        );
        out.settle();
        out
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// numpy.quantile(values, q) (method `linear`) on f64 values, by sorting.
    fn exact(values: &[f32], q: f64) -> f64 {
        let mut v: Vec<f64> = values
            .iter()
            .filter(|x| !x.is_nan())
            .map(|&x| f64::from(x))
            .collect();
        v.sort_by(f64::total_cmp);
        linear_quantile(v.len() as u64, q, |r| v[r as usize])
    }

    #[test]
    fn keys_keep_the_order_of_floats() {
        let vals = [
            f32::NEG_INFINITY,
            -3.5,
            -1e-30,
            -0.0,
            0.0,
            1e-30,
            2.0,
            f32::MAX,
            f32::INFINITY,
        ];
        for w in vals.windows(2) {
            assert!(key(w[0]) < key(w[1]), "{} < {}", w[0], w[1]);
        }
        for v in vals {
            assert_eq!(from_key(key(v)).to_bits(), v.to_bits());
        }
    }

    #[test]
    fn few_values_give_numpy_quantiles_exactly() {
        let v = [3.0f32, -1.0, 7.5, 2.0, 2.0, 10.0, f32::NAN];
        let mut s = FloatSketch::default();
        s.push(v.iter().copied());
        assert_eq!(s.count(), 6);
        // numpy.quantile([3, -1, 7.5, 2, 2, 10], [.01, .1, .5, .9, .99]) = [-0.85, 0.5, 2.5, 8.75, 9.875]
        let got: Vec<f64> = QUANTILES.iter().map(|q| s.quantile(q.0).unwrap()).collect();
        let want = [-0.85, 0.5, 2.5, 8.75, 9.875];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        assert_eq!(FloatSketch::default().quantile(0.5), None);
    }

    #[test]
    fn many_distinct_values_coarsen_within_a_relative_bound() {
        // 100,000 distinct values in [1, 2): one binade, so the level is set by bits alone.
        let values: Vec<f32> = (0..100_000).map(|i| 1.0 + i as f32 / 100_000.0).collect();
        let mut s = FloatSketch::default();
        for chunk in values.chunks(1000) {
            s.push(chunk.iter().copied());
        }
        assert!(s.buckets.len() <= MAX_BUCKETS);
        assert!(
            s.pending.len() < MAX_BUCKETS,
            "the pending keys stay bounded"
        );
        assert!(s.level > 0);
        for (q, _) in QUANTILES {
            let (got, want) = (s.quantile(q).unwrap(), exact(&values, q));
            // A bucket spans 2^(level - 23) of the binade [1, 2).
            let width = f64::from(1u32 << s.level) / f64::from(1u32 << 23);
            assert!((got - want).abs() <= width, "q{q}: {got} vs {want}");
        }
        assert_eq!(s.quantile(0.0), Some(1.0));
        assert_eq!(s.quantile(1.0), Some(f64::from(values[99_999])));
    }

    #[test]
    fn image_histogram_quantiles() {
        let mut hist = vec![0u64; 256];
        hist[0] = 1;
        hist[255] = 3;
        // values [0, 255, 255, 255] / 255: q50 at rank 1.5 → 1.0; q01 at rank 0.03 → 0.03.
        assert_eq!(histogram_quantile(&hist, 0.5, 255.0), Some(1.0));
        let q01 = histogram_quantile(&hist, 0.01, 255.0).unwrap();
        assert!((q01 - 0.03).abs() < 1e-12);
        assert_eq!(histogram_quantile(&[0; 256], 0.5, 1.0), None);
    }

    fn sketch_of(chunks: &[Vec<f32>]) -> FloatSketch {
        let mut s = FloatSketch::default();
        for c in chunks {
            let mut part = FloatSketch::default();
            part.push(c.iter().copied());
            s.merge(&part);
        }
        s
    }

    #[test]
    fn a_pool_filled_from_several_threads_is_the_summary_of_everything() {
        // 40 "files" of 57 elements, 1,000 rows each, from 4 threads in whatever order they run.
        let files: Vec<FloatSketches> = (0..40u32)
            .map(|f| {
                let mut s = FloatSketches::default();
                let v: Vec<f32> = (0..57_000u32)
                    .map(|i| ((i * 7919 + f * 104_729) % 65_521) as f32 * 0.001 - 30.0)
                    .collect();
                let batch = RecordBatch::try_from_iter([(
                    "x",
                    Arc::new(
                        arrow_array::FixedSizeListArray::try_new(
                            Arc::new(arrow_schema::Field::new_list_field(
                                arrow_schema::DataType::Float32,
                                false,
                            )),
                            57,
                            Arc::new(arrow_array::Float32Array::from(v)),
                            None,
                        )
                        .unwrap(),
                    ) as arrow_array::ArrayRef,
                )])
                .unwrap();
                s.push_batch(&batch, &["x".to_owned()]);
                s
            })
            .collect();
        let pool = SketchPool::default();
        rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap()
            .install(|| files.par_iter().for_each(|f| pool.add(f)));
        assert_eq!(pool.0.lock().unwrap()["x"].len(), 57);
        let mut serial = FloatSketches::default();
        for f in &files {
            serial.merge(f);
        }
        let pooled = pool.finish();
        assert_eq!(pooled.0["x"].len(), 57);
        assert!(pooled.0["x"].iter().all(|s| s.pending.is_empty()));
        assert_eq!(pooled.0["x"][0].count(), 40_000);
        assert_eq!(pooled, serial);
        assert_eq!(pooled.quantiles("x"), serial.quantiles("x"));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn the_summary_depends_only_on_the_multiset(
            values in proptest::collection::vec(
                prop_oneof![
                    (-1e3f32..1e3f32),
                    (0u32..50).prop_map(|i| i as f32 * 0.25),
                    proptest::num::f32::ANY,
                ],
                0..30_000,
            ),
            cuts in proptest::collection::vec(0usize..30_000, 0..6),
            seed in 0u64..1000,
        ) {
            // One push of everything vs merges of chunks in a shuffled order.
            let mut whole = FloatSketch::default();
            whole.push(values.iter().copied());
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c.min(values.len())).collect();
            cuts.sort_unstable();
            let mut chunks: Vec<Vec<f32>> = Vec::new();
            let mut start = 0;
            for c in cuts.into_iter().chain([values.len()]) {
                chunks.push(values[start..c].to_vec());
                start = c;
            }
            let n = chunks.len();
            chunks.rotate_left(seed as usize % n);
            let merged = sketch_of(&chunks);
            prop_assert_eq!(&merged, &whole);
            // The chunks pushed one after another into one summary (as a worker folds its row groups).
            let mut pushed = FloatSketch::default();
            for c in &chunks {
                pushed.push(c.iter().copied());
            }
            prop_assert!(pushed.pending.len() < MAX_BUCKETS);
            prop_assert_eq!(&pushed, &whole);
            prop_assert!(whole.buckets.len() <= MAX_BUCKETS);
            let finite = values.iter().all(|v| v.is_finite() || v.is_nan());
            if whole.level == 0 && finite {
                for (q, _) in QUANTILES {
                    let got = whole.quantile(q);
                    let want = (whole.count() > 0).then(|| exact(&values, q));
                    prop_assert!(
                        got == want || matches!((got, want), (Some(g), Some(w)) if (g - w).abs() <= 1e-9 * w.abs().max(1.0)),
                        "q{}: {:?} vs {:?}", q, got, want
                    );
                }
            }
        }
    }
}
