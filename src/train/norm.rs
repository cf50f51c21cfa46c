//! train: `BatchNorm2d` followed by `LeakyReLU(0.2)`, fused, in train mode (batch statistics, running averages
//! updated as PyTorch does) and eval mode (running statistics). Reads channel-major pre-activations
//! `C × [B·H·W]`, writes the normalised values (kept for the backward pass) and the activations.

use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2, Zip};

use super::param::Param;

/// PyTorch's BatchNorm epsilon.
pub(crate) const BN_EPS: f32 = 1e-5;
/// PyTorch's BatchNorm momentum (weight of the new batch in the running averages).
pub(crate) const BN_MOMENTUM: f32 = 0.1;
/// The LeakyReLU slope for negative inputs.
pub(crate) const LEAKY_SLOPE: f32 = 0.2;

#[inline]
fn leaky(v: f32) -> f32 {
    if v > 0.0 { v } else { LEAKY_SLOPE * v }
}

/// Values summed in f32 vector lanes before a block's total is added in f64.
const SUM_BLOCK: usize = 1024;
/// Independent f32 accumulators per block (vector lanes; a fixed order, so sums do not depend on threads).
const SUM_LANES: usize = 16;

/// `(Σ (v − shift), Σ (v − shift)²)` over `xs` in one pass: [`SUM_LANES`] f32 lanes per block of
/// [`SUM_BLOCK`] values, block totals in f64. The lanes are independent, so the compiler vectorises the loop
/// (a single running sum cannot be reordered); the shift (any value of the row) keeps the squares small.
fn shifted_sums(xs: &[f32], shift: f32) -> (f64, f64) {
    let (mut s1, mut s2) = (0.0f64, 0.0f64);
    for block in xs.chunks(SUM_BLOCK) {
        let (mut a1, mut a2) = ([0.0f32; SUM_LANES], [0.0f32; SUM_LANES]);
        let mut chunks = block.chunks_exact(SUM_LANES);
        for chunk in &mut chunks {
            for l in 0..SUM_LANES {
                let d = chunk[l] - shift;
                a1[l] += d;
                a2[l] += d * d;
            }
        }
        let (mut t1, mut t2) = (0.0f32, 0.0f32);
        for &v in chunks.remainder() {
            let d = v - shift;
            t1 += d;
            t2 += d * d;
        }
        s1 += f64::from(a1.iter().sum::<f32>() + t1);
        s2 += f64::from(a2.iter().sum::<f32>() + t2);
    }
    (s1, s2)
}

/// Turns `g` (∂L/∂a) into ∂L/∂(γx̂+β) in place — the LeakyReLU's slope is read off the sign of its output
/// `a` — and returns `(Σ d, Σ d·x̂)`, summed like [`shifted_sums`].
fn leaky_backward_sums(g: &mut [f32], xhat: &[f32], a: &[f32]) -> (f64, f64) {
    let (mut sum_d, mut sum_dx) = (0.0f64, 0.0f64);
    for ((gb, xb), ab) in g
        .chunks_mut(SUM_BLOCK)
        .zip(xhat.chunks(SUM_BLOCK))
        .zip(a.chunks(SUM_BLOCK))
    {
        let (mut acc_d, mut acc_dx) = ([0.0f32; SUM_LANES], [0.0f32; SUM_LANES]);
        let mut gc = gb.chunks_exact_mut(SUM_LANES);
        let mut xc = xb.chunks_exact(SUM_LANES);
        let mut ac = ab.chunks_exact(SUM_LANES);
        for ((gl, xl), al) in (&mut gc).zip(&mut xc).zip(&mut ac) {
            for l in 0..SUM_LANES {
                let d = if al[l] > 0.0 {
                    gl[l]
                } else {
                    LEAKY_SLOPE * gl[l]
                };
                gl[l] = d;
                acc_d[l] += d;
                acc_dx[l] += d * xl[l];
            }
        }
        let (mut tail_d, mut tail_dx) = (0.0f32, 0.0f32);
        for ((gv, &xv), &av) in gc
            .into_remainder()
            .iter_mut()
            .zip(xc.remainder())
            .zip(ac.remainder())
        {
            let d = if av > 0.0 { *gv } else { LEAKY_SLOPE * *gv };
            *gv = d;
            tail_d += d;
            tail_dx += d * xv;
        }
        sum_d += f64::from(acc_d.iter().sum::<f32>() + tail_d);
        sum_dx += f64::from(acc_dx.iter().sum::<f32>() + tail_dx);
    }
    (sum_d, sum_dx)
}

/// BatchNorm2d(channels) + LeakyReLU(0.2).
#[derive(Debug, Clone)]
pub struct BnLeaky {
    pub channels: usize,
    pub gamma: Param,
    pub beta: Param,
    pub running_mean: Array1<f32>,
    pub running_var: Array1<f32>,
    /// Batches seen in train mode (PyTorch's `num_batches_tracked`).
    pub batches_tracked: i64,
    /// 1/√(var + ε) of the last train-mode batch, per channel.
    inv_std: Vec<f32>,
    /// The last train-mode batch's mean and unbiased variance per channel (what the running averages took in).
    pub last_batch: Vec<(f32, f32)>,
}

impl BnLeaky {
    #[must_use]
    pub fn new(channels: usize) -> Self {
        BnLeaky {
            channels,
            gamma: Param::constant("weight", vec![channels], channels, 1, 1.0),
            beta: Param::constant("bias", vec![channels], channels, 1, 0.0),
            running_mean: Array1::zeros(channels),
            running_var: Array1::ones(channels),
            batches_tracked: 0,
            inv_std: vec![0.0; channels],
            last_batch: vec![(0.0, 1.0); channels],
        }
    }

    /// Train mode: normalises `z` in place with the batch statistics (`z` then holds x̂, needed by
    /// [`Self::backward`]), writes `a = leaky(γ x̂ + β)` and updates the running statistics.
    pub fn forward_train(&mut self, mut z: ArrayViewMut2<'_, f32>, mut a: ArrayViewMut2<'_, f32>) {
        let n = z.ncols();
        let mut stats = vec![(0.0f32, 0.0f32); self.channels];
        Zip::from(z.rows_mut())
            .and(a.rows_mut())
            .and(self.gamma.value.rows())
            .and(self.beta.value.rows())
            .and(&mut stats[..])
            .par_for_each(|mut zr, mut ar, g, b, st| {
                let zs = zr
                    .as_slice_mut()
                    .expect("invariant: activation rows are contiguous");
                let shift = zs.first().copied().unwrap_or(0.0);
                let (s1, s2) = shifted_sums(zs, shift);
                let mean_shifted = s1 / n as f64;
                let mean = (f64::from(shift) + mean_shifted) as f32;
                let var = (s2 / n as f64 - mean_shifted * mean_shifted).max(0.0);
                let inv = 1.0 / (var as f32 + BN_EPS).sqrt();
                let (g, b) = (g[0], b[0]);
                for (zv, av) in zs.iter_mut().zip(ar.iter_mut()) {
                    let xhat = (*zv - mean) * inv;
                    *zv = xhat;
                    *av = leaky(g * xhat + b);
                }
                *st = (mean, var as f32);
            });
        let unbiased = if n > 1 {
            n as f32 / (n - 1) as f32
        } else {
            1.0
        };
        for (c, &(mean, var)) in stats.iter().enumerate() {
            self.inv_std[c] = 1.0 / (var + BN_EPS).sqrt();
            self.running_mean[c] = (1.0 - BN_MOMENTUM) * self.running_mean[c] + BN_MOMENTUM * mean;
            self.running_var[c] =
                (1.0 - BN_MOMENTUM) * self.running_var[c] + BN_MOMENTUM * var * unbiased;
            self.last_batch[c] = (mean, var * unbiased);
        }
        self.batches_tracked += 1;
    }

    /// Eval mode: `a = leaky(γ (z − running mean)/√(running var + ε) + β)`; `z` is left as it is.
    pub(crate) fn forward_eval(&self, z: ArrayView2<'_, f32>, mut a: ArrayViewMut2<'_, f32>) {
        Zip::from(z.rows())
            .and(a.rows_mut())
            .and(self.gamma.value.rows())
            .and(self.beta.value.rows())
            .and(&self.running_mean)
            .and(&self.running_var)
            .par_for_each(|zr, mut ar, g, b, &m, &v| {
                let scale = g[0] / (v + BN_EPS).sqrt();
                let shift = b[0] - m * scale;
                Zip::from(&mut ar)
                    .and(&zr)
                    .for_each(|av, &zv| *av = leaky(zv * scale + shift));
            });
    }

    /// Backward of [`Self::forward_train`]: `g` holds ∂L/∂a on entry and ∂L/∂z on return; `xhat` and `a` are
    /// what the forward pass left. Writes `gamma.grad` and `beta.grad`.
    pub fn backward(
        &mut self,
        xhat: ArrayView2<'_, f32>,
        a: ArrayView2<'_, f32>,
        mut g: ArrayViewMut2<'_, f32>,
    ) {
        let n = g.ncols() as f64;
        let mut sums = vec![(0.0f32, 0.0f32); self.channels];
        Zip::from(g.rows_mut())
            .and(xhat.rows())
            .and(a.rows())
            .and(self.gamma.value.rows())
            .and(&self.inv_std[..])
            .and(&mut sums[..])
            .par_for_each(|mut gr, xr, ar, gamma, &inv, out| {
                let gs = gr
                    .as_slice_mut()
                    .expect("invariant: gradient rows are contiguous");
                let xs = xr
                    .as_slice()
                    .expect("invariant: activation rows are contiguous");
                let avs = ar
                    .as_slice()
                    .expect("invariant: activation rows are contiguous");
                // ∂L/∂(γx̂+β): the LeakyReLU's slope is read off the sign of its output.
                let (sum_d, sum_dx) = leaky_backward_sums(gs, xs, avs);
                let (mean_d, mean_dx) = ((sum_d / n) as f32, (sum_dx / n) as f32);
                let k = gamma[0] * inv;
                for (gv, &xv) in gs.iter_mut().zip(xs) {
                    *gv = k * (*gv - mean_d - xv * mean_dx);
                }
                *out = (sum_dx as f32, sum_d as f32);
            });
        for (c, &(dgamma, dbeta)) in sums.iter().enumerate() {
            self.gamma.grad[[c, 0]] = dgamma;
            self.beta.grad[[c, 0]] = dbeta;
        }
    }
}

/// `LeakyReLU(0.2)` alone (layers without normalisation): `a = leaky(z)`.
pub(crate) fn leaky_forward(z: ArrayView2<'_, f32>, mut a: ArrayViewMut2<'_, f32>) {
    Zip::from(&mut a)
        .and(&z)
        .par_for_each(|av, &zv| *av = leaky(zv));
}

/// Backward of [`leaky_forward`]: `g` holds ∂L/∂a on entry and ∂L/∂z on return (the slope is read off the
/// sign of the output `a`).
pub(crate) fn leaky_backward(a: ArrayView2<'_, f32>, mut g: ArrayViewMut2<'_, f32>) {
    Zip::from(&mut g).and(&a).par_for_each(|gv, &av| {
        if av <= 0.0 {
            *gv *= LEAKY_SLOPE;
        }
    });
}

/// Allocates a `channels × n` activation buffer.
#[must_use]
pub fn buffer(channels: usize, n: usize) -> Array2<f32> {
    Array2::zeros((channels, n))
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn lane_sums_match_f64_sums_on_ragged_lengths() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in [1usize, 15, 16, 1000, 1024, 2500] {
            let xs: Vec<f32> = (0..n).map(|_| rng.random_range(2.0..3.0)).collect();
            let mean = xs.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64;
            let var = xs
                .iter()
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / n as f64;
            let (s1, s2) = shifted_sums(&xs, xs[0]);
            let m = s1 / n as f64;
            assert!((f64::from(xs[0]) + m - mean).abs() < 1e-5, "mean, n = {n}");
            assert!(
                (s2 / n as f64 - m * m - var).abs() < 1e-5,
                "variance, n = {n}"
            );

            let a: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let g0: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut g = g0.clone();
            let (sd, sdx) = leaky_backward_sums(&mut g, &xs, &a);
            let d: Vec<f64> = g0
                .iter()
                .zip(&a)
                .map(|(&gv, &av)| f64::from(if av > 0.0 { gv } else { LEAKY_SLOPE * gv }))
                .collect();
            assert!((sd - d.iter().sum::<f64>()).abs() < 1e-4, "Σ d, n = {n}");
            let dx: f64 = d.iter().zip(&xs).map(|(dv, &x)| dv * f64::from(x)).sum();
            assert!((sdx - dx).abs() < 1e-4, "Σ d·x, n = {n}");
            assert!(
                g.iter()
                    .zip(&d)
                    .all(|(&gv, &dv)| gv.to_bits() == (dv as f32).to_bits()),
                "d in place"
            );
        }
    }
}
