//! train (evaluation): ridge least squares in f64 and the coefficient of determination. Reads design and target
//! matrices (rows = samples), writes fitted coefficients and R² — what the linear probes and the dynamics fit use.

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
