//! train: `BatchNorm2d` followed by `LeakyReLU(0.2)`, fused, in train mode (batch statistics, running averages
//! updated as PyTorch does) and eval mode (running statistics). Reads channel-major pre-activations
//! `C × [B·H·W]`, writes the normalised values (kept for the backward pass) and the activations.

use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2, Zip};

use super::param::Param;

/// PyTorch's BatchNorm epsilon.
pub const BN_EPS: f32 = 1e-5;
/// PyTorch's BatchNorm momentum (weight of the new batch in the running averages).
pub const BN_MOMENTUM: f32 = 0.1;
/// The LeakyReLU slope for negative inputs.
pub const LEAKY_SLOPE: f32 = 0.2;

#[inline]
fn leaky(v: f32) -> f32 {
    if v > 0.0 { v } else { LEAKY_SLOPE * v }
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
                let mean = zs.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64;
                let var = zs
                    .iter()
                    .map(|&v| (f64::from(v) - mean).powi(2))
                    .sum::<f64>()
                    / n as f64;
                let inv = 1.0 / (var as f32 + BN_EPS).sqrt();
                let (mean, g, b) = (mean as f32, g[0], b[0]);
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
        }
        self.batches_tracked += 1;
    }

    /// Eval mode: `a = leaky(γ (z − running mean)/√(running var + ε) + β)`; `z` is left as it is.
    pub fn forward_eval(&self, z: ArrayView2<'_, f32>, mut a: ArrayViewMut2<'_, f32>) {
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
                let (mut sum_d, mut sum_dx) = (0.0f64, 0.0f64);
                for ((gv, &xv), &av) in gs.iter_mut().zip(xs).zip(avs) {
                    let d = if av > 0.0 { *gv } else { LEAKY_SLOPE * *gv };
                    *gv = d;
                    sum_d += f64::from(d);
                    sum_dx += f64::from(d) * f64::from(xv);
                }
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

/// Allocates a `channels × n` activation buffer.
#[must_use]
pub fn buffer(channels: usize, n: usize) -> Array2<f32> {
    Array2::zeros((channels, n))
}
