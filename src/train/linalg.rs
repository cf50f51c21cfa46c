//! train (evaluation): ridge least squares in f64 and the coefficient of determination. Reads design and target
//! matrices (rows = samples), writes fitted coefficients and R² — what the linear probes and the dynamics fit use;
//! and the per-column standardisation the predictors put in front of their inputs.

use ndarray::{Array1, Array2, ArrayView2, Axis, concatenate};

/// A fitted affine map `y = x W + b`.
#[derive(Debug, Clone)]
pub(crate) struct LinearFit {
    /// `[inputs, outputs]`.
    pub weight: Array2<f64>,
    /// `[outputs]`.
    pub bias: Array1<f64>,
}

impl LinearFit {
    /// Predictions for the rows of `x`.
    #[must_use]
    pub(crate) fn predict(&self, x: &ArrayView2<'_, f64>) -> Array2<f64> {
        x.dot(&self.weight) + &self.bias
    }
}

/// Solves `a x = b` for a symmetric positive definite `a` by Cholesky; `None` when `a` is not positive definite.
#[must_use]
pub(crate) fn cholesky_solve(a: &Array2<f64>, b: &Array2<f64>) -> Option<Array2<f64>> {
    let n = a.nrows();
    let mut l = Array2::<f64>::zeros((n, n));
    for i in 0..n {
        for j in 0..=i {
            let mut sum = a[[i, j]];
            for k in 0..j {
                sum -= l[[i, k]] * l[[j, k]];
            }
            if i == j {
                if sum <= 0.0 {
                    return None;
                }
                l[[i, i]] = sum.sqrt();
            } else {
                l[[i, j]] = sum / l[[j, j]];
            }
        }
    }
    let mut x = b.clone();
    for col in 0..b.ncols() {
        for i in 0..n {
            let mut sum = x[[i, col]];
            for k in 0..i {
                sum -= l[[i, k]] * x[[k, col]];
            }
            x[[i, col]] = sum / l[[i, i]];
        }
        for i in (0..n).rev() {
            let mut sum = x[[i, col]];
            for k in i + 1..n {
                sum -= l[[k, i]] * x[[k, col]];
            }
            x[[i, col]] = sum / l[[i, i]];
        }
    }
    Some(x)
}

/// Per-column mean and scale of the training rows, so that `(x − mean) / std` has mean 0 and variance 1.
///
/// Both are taken in f64: a column that never changes (a gait parameter the preset keeps fixed) then has its
/// mean exactly, so it standardises to exactly 0. In f32 the row-by-row mean of 129,000 copies of 1.309 is off
/// by 0.002, which a column's standard deviation of 0 (clamped to a small floor) turned into inputs of about
/// −2,000 that saturated every gate of the LSTM predictor. A column whose spread is below `1e-6 × (1 + |mean|)` is
/// constant: its scale is 1.
#[derive(Debug, Clone)]
pub(crate) struct Standardise {
    pub mean: Array1<f32>,
    pub std: Array1<f32>,
}

impl Standardise {
    #[must_use]
    pub(crate) fn fit(x: &ArrayView2<'_, f32>) -> Self {
        let n = x.nrows().max(1) as f64;
        let mut mean = Array1::<f64>::zeros(x.ncols());
        for row in x.outer_iter() {
            mean.zip_mut_with(&row, |m, &v| *m += f64::from(v));
        }
        mean /= n;
        let mut var = Array1::<f64>::zeros(x.ncols());
        for row in x.outer_iter() {
            for ((s, &v), &m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (f64::from(v) - m).powi(2);
            }
        }
        let std = Array1::from_shape_fn(x.ncols(), |c| {
            let sd = (var[c] / n).sqrt();
            if sd <= 1e-6 * (1.0 + mean[c].abs()) {
                1.0
            } else {
                sd as f32
            }
        });
        Standardise {
            mean: mean.mapv(|m| m as f32),
            std,
        }
    }

    /// `(v − mean) / std` of column `c`.
    #[must_use]
    pub(crate) fn apply(&self, c: usize, v: f32) -> f32 {
        (v - self.mean[c]) / self.std[c]
    }

    /// The value of column `c` whose standardised value is `z`.
    #[must_use]
    pub(crate) fn invert(&self, c: usize, z: f32) -> f32 {
        z * self.std[c] + self.mean[c]
    }
}

/// Least squares `y ≈ x W + b` with a ridge penalty of `lambda` times each column's variance on its coefficient
/// (ridge on standardised columns: the result does not depend on the scale of any input, and a column that
/// varies little but matters — a keypoint code moves by thousandths — is not shrunk away); the bias is not
/// penalised.
#[must_use]
pub(crate) fn ridge(x: &ArrayView2<'_, f64>, y: &ArrayView2<'_, f64>, lambda: f64) -> LinearFit {
    let n = x.nrows() as f64;
    let (xm, ym) = (
        x.mean_axis(Axis(0)).expect("invariant: rows"),
        y.mean_axis(Axis(0)).expect("invariant: rows"),
    );
    let xc = x - &xm;
    let yc = y - &ym;
    let mut gram = xc.t().dot(&xc) / n;
    let floor = 1e-12 * gram.diag().mean().unwrap_or(1.0).max(1e-300);
    for i in 0..gram.nrows() {
        gram[[i, i]] += lambda * gram[[i, i]] + floor;
    }
    let rhs = xc.t().dot(&yc) / n;
    let weight = cholesky_solve(&gram, &rhs)
        .expect("invariant: a ridge-regularised Gram matrix is positive definite");
    let bias = &ym - &xm.dot(&weight);
    LinearFit { weight, bias }
}

/// Pooled R² over all columns: `1 − Σ(y − ŷ)² / Σ(y − ȳ)²`, with ȳ per column.
#[must_use]
pub fn r2(y: &ArrayView2<'_, f64>, pred: &ArrayView2<'_, f64>) -> f64 {
    let mean = y.mean_axis(Axis(0)).expect("invariant: rows");
    let ss_res: f64 = (y - pred).mapv(|v| v * v).sum();
    let ss_tot: f64 = (y - &mean).mapv(|v| v * v).sum();
    if ss_tot == 0.0 {
        f64::NAN
    } else {
        1.0 - ss_res / ss_tot
    }
}

/// Columns `cols` of `m`, as f64.
#[must_use]
pub fn columns(m: &ArrayView2<'_, f32>, cols: &[usize]) -> Array2<f64> {
    let parts: Vec<Array2<f64>> = cols
        .iter()
        .map(|&c| m.column(c).mapv(f64::from).insert_axis(Axis(1)))
        .collect();
    let views: Vec<ArrayView2<'_, f64>> = parts.iter().map(|p| p.view()).collect();
    concatenate(Axis(1), &views).expect("invariant: equal rows")
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn a_constant_column_standardises_to_zero_and_a_varying_one_to_unit_variance() {
        // 129,000 rows, as many as the paper preset's training frames: a gait parameter that never changes
        // beside a column that does.
        let n = 129_000;
        let x = Array2::from_shape_fn((n, 2), |(r, c)| {
            if c == 0 {
                1.308_996_9
            } else {
                (r % 100) as f32 * 0.01
            }
        });
        let s = Standardise::fit(&x.view());
        assert_eq!(s.std[0].to_bits(), 1.0f32.to_bits());
        for r in [0, 1, n / 2, n - 1] {
            assert_eq!(s.apply(0, x[[r, 0]]).to_bits(), 0.0f32.to_bits());
        }
        let z: Vec<f64> = (0..n).map(|r| f64::from(s.apply(1, x[[r, 1]]))).collect();
        let mean = z.iter().sum::<f64>() / n as f64;
        let var = z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4,
            "mean {mean}, variance {var}"
        );
    }

    #[test]
    fn ridge_recovers_a_known_affine_map() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let x = Array2::from_shape_fn((500, 4), |_| rng.random_range(-1.0..1.0));
        let w = Array2::from_shape_vec((4, 2), vec![1.0, -2.0, 0.5, 0.0, 3.0, 1.0, -1.0, 0.25])
            .expect("shape");
        let b = Array1::from(vec![0.3, -0.7]);
        let y = x.dot(&w) + &b;
        let fit = ridge(&x.view(), &y.view(), 0.0);
        for (a, e) in fit.weight.iter().zip(&w) {
            assert!((a - e).abs() < 1e-6, "{a} vs {e}");
        }
        for (a, e) in fit.bias.iter().zip(&b) {
            assert!((a - e).abs() < 1e-6);
        }
        assert!((r2(&y.view(), &fit.predict(&x.view()).view()) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn r2_of_the_mean_is_zero_and_of_noise_is_negative() {
        let y = Array2::from_shape_vec((4, 1), vec![1.0, 2.0, 3.0, 4.0]).expect("shape");
        let mean = Array2::from_elem((4, 1), 2.5);
        assert!(r2(&y.view(), &mean.view()).abs() < 1e-12);
        let bad = Array2::from_shape_vec((4, 1), vec![4.0, 3.0, 2.0, 1.0]).expect("shape");
        // ss_res = 9 + 1 + 1 + 9 = 20, ss_tot = 5 → 1 − 4 = −3.
        assert!((r2(&y.view(), &bad.view()) + 3.0).abs() < 1e-12);
    }
}
