//! train: the two layers of the keypoint bottleneck. [`SpatialSoftmax`] turns K feature maps into K expected
//! image positions (Levine, Finn et al. 2016, "Deep spatial autoencoders for visuomotor learning");
//! [`GaussianMaps`] draws K positions back as Gaussian blobs for a convolutional decoder (as in Jakab et al.
//! 2018, "Unsupervised learning of object landmarks through conditional image generation"). Reads and writes
//! channel-major maps `K × [B·s·s]` and feature-major positions `2K × B` (rows 0..K are x, K..2K are y).
//!
//! Positions are in [−1, 1] over the grid: x grows to the right, y downwards, cell `i` has its centre at
//! `(2i + 1)/s − 1`. Both layers are linear in the position, which is what makes a position-shaped code: a
//! head that moves by some distance moves one keypoint by a proportional amount.

use ndarray::{Array2, ArrayView2, ArrayViewMut2, Axis};
use rayon::prelude::*;

/// The centre of cell `i` of `side` in [−1, 1].
#[inline]
fn cell_centre(i: usize, side: usize) -> f32 {
    (2 * i + 1) as f32 / side as f32 - 1.0
}

/// Softmax over each `side × side` map, then the expected x and y of each map's distribution.
#[derive(Debug, Clone)]
pub struct SpatialSoftmax {
    pub keypoints: usize,
    pub side: usize,
    /// The last forward pass's probabilities, `K × [B·s·s]`, for the backward pass.
    probs: Array2<f32>,
}

impl SpatialSoftmax {
    #[must_use]
    pub fn new(keypoints: usize, side: usize) -> Self {
        SpatialSoftmax {
            keypoints,
            side,
            probs: Array2::zeros((keypoints, 0)),
        }
    }

    /// `logits` is `K × [B·s·s]`; writes the expected positions into `out` (`2K × B`).
    pub fn forward(&mut self, logits: ArrayView2<'_, f32>, mut out: ArrayViewMut2<'_, f32>) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        if self.probs.dim() != logits.dim() {
            self.probs = Array2::zeros(logits.dim());
        }
        let batch = logits.ncols() / hw;
        let mut xy = vec![(0.0f32, 0.0f32); k * batch];
        self.probs
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .zip(logits.axis_iter(Axis(0)))
            .zip(xy.par_chunks_mut(batch))
            .for_each(|((mut p, z), xy)| {
                let p = p.as_slice_mut().expect("invariant: rows are contiguous");
                let z = z.to_slice().expect("invariant: rows are contiguous");
                for ((pm, zm), xy) in p.chunks_mut(hw).zip(z.chunks(hw)).zip(xy) {
                    let max = zm.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let mut total = 0.0f32;
                    for (pv, &zv) in pm.iter_mut().zip(zm) {
                        *pv = (zv - max).exp();
                        total += *pv;
                    }
                    let inv = 1.0 / total;
                    let (mut ex, mut ey) = (0.0f32, 0.0f32);
                    for (row, prow) in pm.chunks_mut(side).enumerate() {
                        let mut row_sum = 0.0f32;
                        for (col, pv) in prow.iter_mut().enumerate() {
                            *pv *= inv;
                            row_sum += *pv;
                            ex += *pv * cell_centre(col, side);
                        }
                        ey += row_sum * cell_centre(row, side);
                    }
                    *xy = (ex, ey);
                }
            });
        for c in 0..k {
            for b in 0..batch {
                let (x, y) = xy[c * batch + b];
                out[[c, b]] = x;
                out[[k + c, b]] = y;
            }
        }
    }

    /// From `dout` (`2K × B`, ∂L/∂position) writes ∂L/∂logit into `dlogits` (`K × [B·s·s]`):
    /// `p_ij · (∂x (x_j − x̄) + ∂y (y_i − ȳ))`, the softmax Jacobian applied to the expectation's gradient.
    pub fn backward(
        &self,
        out: ArrayView2<'_, f32>,
        dout: ArrayView2<'_, f32>,
        mut dlogits: ArrayViewMut2<'_, f32>,
    ) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        dlogits
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .zip(self.probs.axis_iter(Axis(0)))
            .enumerate()
            .for_each(|(c, (mut g, p))| {
                let g = g.as_slice_mut().expect("invariant: rows are contiguous");
                let p = p.to_slice().expect("invariant: rows are contiguous");
                for (b, (gm, pm)) in g.chunks_mut(hw).zip(p.chunks(hw)).enumerate() {
                    let (mx, my) = (out[[c, b]], out[[k + c, b]]);
                    let (dx, dy) = (dout[[c, b]], dout[[k + c, b]]);
                    for (row, (grow, prow)) in gm.chunks_mut(side).zip(pm.chunks(side)).enumerate()
                    {
                        let ry = dy * (cell_centre(row, side) - my);
                        for (col, (gv, &pv)) in grow.iter_mut().zip(prow).enumerate() {
                            *gv = pv * (dx * (cell_centre(col, side) - mx) + ry);
                        }
                    }
                }
            });
    }
}

/// K isotropic Gaussian blobs of standard deviation `sigma` (in the same [−1, 1] units), peak 1.
#[derive(Debug, Clone)]
pub struct GaussianMaps {
    pub keypoints: usize,
    pub side: usize,
    pub sigma: f32,
}

impl GaussianMaps {
    #[must_use]
    pub fn new(keypoints: usize, side: usize, sigma: f32) -> Self {
        GaussianMaps {
            keypoints,
            side,
            sigma,
        }
    }

    /// Separable factors of one blob: `exp(−(g − m)² / 2σ²)` over the cell centres `g`.
    fn profile(&self, mean: f32, out: &mut [f32]) {
        let scale = -0.5 / (self.sigma * self.sigma);
        for (i, v) in out.iter_mut().enumerate() {
            let d = cell_centre(i, self.side) - mean;
            *v = (scale * d * d).exp();
        }
    }

    /// `pos` is `2K × B`; writes the maps into `maps` (`K × [B·s·s]`).
    pub fn forward(&self, pos: ArrayView2<'_, f32>, mut maps: ArrayViewMut2<'_, f32>) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        maps.axis_iter_mut(Axis(0))
            .into_par_iter()
            .enumerate()
            .for_each(|(c, mut m)| {
                let m = m.as_slice_mut().expect("invariant: rows are contiguous");
                let (mut gx, mut gy) = (vec![0.0f32; side], vec![0.0f32; side]);
                for (b, mm) in m.chunks_mut(hw).enumerate() {
                    self.profile(pos[[c, b]], &mut gx);
                    self.profile(pos[[k + c, b]], &mut gy);
                    for (row, mrow) in mm.chunks_mut(side).enumerate() {
                        for (v, &x) in mrow.iter_mut().zip(&gx) {
                            *v = gy[row] * x;
                        }
                    }
                }
            });
    }

    /// From `dmaps` (∂L/∂map) and the maps of the forward pass writes ∂L/∂position into `dpos` (`2K × B`):
    /// `Σ dmap · map · (g − m)/σ²` along each axis.
    pub fn backward(
        &self,
        pos: ArrayView2<'_, f32>,
        maps: ArrayView2<'_, f32>,
        dmaps: ArrayView2<'_, f32>,
        mut dpos: ArrayViewMut2<'_, f32>,
    ) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        let batch = pos.ncols();
        let inv_var = 1.0 / (self.sigma * self.sigma);
        let grads: Vec<Vec<(f32, f32)>> = (0..k)
            .into_par_iter()
            .map(|c| {
                let m = maps.row(c);
                let d = dmaps.row(c);
                let (m, d) = (
                    m.to_slice().expect("invariant: rows are contiguous"),
                    d.to_slice().expect("invariant: rows are contiguous"),
                );
                (0..batch)
                    .map(|b| {
                        let (mx, my) = (pos[[c, b]], pos[[k + c, b]]);
                        let (mut gx, mut gy) = (0.0f32, 0.0f32);
                        let range = b * hw..(b + 1) * hw;
                        for (row, (mrow, drow)) in m[range.clone()]
                            .chunks(side)
                            .zip(d[range].chunks(side))
                            .enumerate()
                        {
                            let ry = cell_centre(row, side) - my;
                            for (col, (&mv, &dv)) in mrow.iter().zip(drow).enumerate() {
                                let w = mv * dv;
                                gx += w * (cell_centre(col, side) - mx);
                                gy += w * ry;
                            }
                        }
                        (gx * inv_var, gy * inv_var)
                    })
                    .collect()
            })
            .collect();
        for (c, row) in grads.iter().enumerate() {
            for (b, &(gx, gy)) in row.iter().enumerate() {
                dpos[[c, b]] = gx;
                dpos[[k + c, b]] = gy;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(rows: usize, cols: usize, scale: f32, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((rows, cols), |_| rng.random_range(-scale..scale))
    }

    #[test]
    fn spatial_softmax_finds_a_peak_at_its_cell_centre() {
        let (k, side, batch) = (2, 8, 3);
        let mut logits = Array2::from_elem((k, batch * side * side), -30.0f32);
        // Keypoint 0 of sample 1 peaks at row 2, column 5; keypoint 1 of sample 2 at row 7, column 0.
        logits[[0, side * side + 2 * side + 5]] = 30.0;
        logits[[1, 2 * side * side + 7 * side]] = 30.0;
        let mut sm = SpatialSoftmax::new(k, side);
        let mut out = Array2::zeros((2 * k, batch));
        sm.forward(logits.view(), out.view_mut());
        assert!((out[[0, 1]] - cell_centre(5, side)).abs() < 1e-5);
        assert!((out[[k, 1]] - cell_centre(2, side)).abs() < 1e-5);
        assert!((out[[1, 2]] - cell_centre(0, side)).abs() < 1e-5);
        assert!((out[[k + 1, 2]] - cell_centre(7, side)).abs() < 1e-5);
        // A flat map's expectation is the grid's centre.
        assert!(out[[1, 0]].abs() < 1e-6 && out[[k + 1, 0]].abs() < 1e-6);
    }

    #[test]
    fn gaussian_map_peaks_at_its_position_and_is_one_there() {
        let maps_of = |x: f32, y: f32| {
            let g = GaussianMaps::new(1, 8, 0.2);
            let pos = Array2::from_shape_vec((2, 1), vec![x, y]).unwrap();
            let mut maps = Array2::zeros((1, 64));
            g.forward(pos.view(), maps.view_mut());
            maps
        };
        let maps = maps_of(cell_centre(6, 8), cell_centre(1, 8));
        let argmax = maps
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(argmax, 8 + 6);
        assert!((maps[[0, argmax]] - 1.0).abs() < 1e-6);
        // One cell away along x: exp(−(2/8)² / (2·0.2²)).
        let expected = (-(0.25f32 * 0.25) / (2.0 * 0.04)).exp();
        assert!((maps[[0, 8 + 5]] - expected).abs() < 1e-6);
    }

    type Layer<'a> = &'a mut dyn FnMut(&Array2<f32>) -> Array2<f32>;
    type Backward<'a> = &'a mut dyn FnMut(&Array2<f32>, &Array2<f32>) -> Array2<f32>;

    /// ∂L/∂input by central differences for L = Σ w ⊙ f(input), against the analytic backward pass.
    fn check(f: Layer<'_>, backward: Backward<'_>, input: &Array2<f32>, weights: &Array2<f32>) {
        let analytic = backward(input, weights);
        let eps = 1e-2f32;
        let mut worst = 0.0f32;
        for idx in 0..input.len() {
            let (r, c) = (idx / input.ncols(), idx % input.ncols());
            let at = |delta: f32, f: &mut dyn FnMut(&Array2<f32>) -> Array2<f32>| {
                let mut x = input.clone();
                x[[r, c]] += delta;
                f64::from((f(&x) * weights).sum())
            };
            let numeric = ((at(eps, f) - at(-eps, f)) / (2.0 * f64::from(eps))) as f32;
            let err = (numeric - analytic[[r, c]]).abs()
                / (1e-3 + numeric.abs().max(analytic[[r, c]].abs()));
            worst = worst.max(err);
        }
        assert!(worst < 2e-2, "worst relative gradient error {worst}");
    }

    #[test]
    fn spatial_softmax_gradient_matches_finite_differences() {
        let (k, side, batch) = (2, 4, 2);
        let logits = random(k, batch * side * side, 2.0, 1);
        let weights = random(2 * k, batch, 1.0, 2);
        let mut forward = |z: &Array2<f32>| {
            let mut sm = SpatialSoftmax::new(k, side);
            let mut out = Array2::zeros((2 * k, batch));
            sm.forward(z.view(), out.view_mut());
            out
        };
        let mut backward = |z: &Array2<f32>, w: &Array2<f32>| {
            let mut sm = SpatialSoftmax::new(k, side);
            let mut out = Array2::zeros((2 * k, batch));
            sm.forward(z.view(), out.view_mut());
            let mut dz = Array2::zeros(z.dim());
            sm.backward(out.view(), w.view(), dz.view_mut());
            dz
        };
        check(&mut forward, &mut backward, &logits, &weights);
    }

    #[test]
    fn gaussian_maps_gradient_matches_finite_differences() {
        let (k, side, batch) = (3, 6, 2);
        let g = GaussianMaps::new(k, side, 0.3);
        let pos = random(2 * k, batch, 0.8, 3);
        let weights = random(k, batch * side * side, 1.0, 4);
        let mut forward = |p: &Array2<f32>| {
            let mut maps = Array2::zeros((k, batch * side * side));
            g.forward(p.view(), maps.view_mut());
            maps
        };
        let mut backward = |p: &Array2<f32>, w: &Array2<f32>| {
            let mut maps = Array2::zeros((k, batch * side * side));
            g.forward(p.view(), maps.view_mut());
            let mut dp = Array2::zeros(p.dim());
            g.backward(p.view(), maps.view(), w.view(), dp.view_mut());
            dp
        };
        check(&mut forward, &mut backward, &pos, &weights);
    }
}
