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
pub(crate) fn cell_centre(i: usize, side: usize) -> f32 {
    (2 * i + 1) as f32 / side as f32 - 1.0
}

/// Softmax over each `side × side` map, then the expected x and y of each map's distribution.
#[derive(Debug, Clone)]
pub(crate) struct SpatialSoftmax {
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

    /// `logits` is `K × [B·s·s]`; writes the expected positions into `out` (`2K × B`). With `support`
    /// (`[B·s·s]`, see [`foreground_cells`]) each sample's softmax runs over its supported cells only (the others
    /// get probability 0), or over every cell of a sample that has none.
    pub fn forward(
        &mut self,
        logits: ArrayView2<'_, f32>,
        support: Option<&[bool]>,
        mut out: ArrayViewMut2<'_, f32>,
    ) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        if self.probs.dim() != logits.dim() {
            self.probs = Array2::zeros(logits.dim());
        }
        let batch = logits.ncols() / hw;
        if let Some(support) = support {
            assert_eq!(support.len(), batch * hw, "support shape");
        }
        // Per sample: its cells' support, or `None` for all of them.
        let masks: Vec<Option<&[bool]>> = (0..batch)
            .map(|b| {
                support
                    .map(|s| &s[b * hw..(b + 1) * hw])
                    .filter(|m| m.iter().any(|&v| v))
            })
            .collect();
        let mut xy = vec![(0.0f32, 0.0f32); k * batch];
        self.probs
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .zip(logits.axis_iter(Axis(0)))
            .zip(xy.par_chunks_mut(batch))
            .for_each(|((mut p, z), xy)| {
                let p = p.as_slice_mut().expect("invariant: rows are contiguous");
                let z = z.to_slice().expect("invariant: rows are contiguous");
                for (((pm, zm), xy), mask) in p.chunks_mut(hw).zip(z.chunks(hw)).zip(xy).zip(&masks)
                {
                    let on = |i: usize| mask.is_none_or(|m| m[i]);
                    let max = (0..hw)
                        .filter(|&i| on(i))
                        .map(|i| zm[i])
                        .fold(f32::NEG_INFINITY, f32::max);
                    let mut total = 0.0f32;
                    for (i, (pv, &zv)) in pm.iter_mut().zip(zm).enumerate() {
                        *pv = if on(i) { (zv - max).exp() } else { 0.0 };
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
        dlogits: ArrayViewMut2<'_, f32>,
    ) {
        let (k, side) = (self.keypoints, self.side);
        self.for_each_map(out, dlogits, |c, b, gm, pm, (mx, my)| {
            let (dx, dy) = (dout[[c, b]], dout[[k + c, b]]);
            for (row, (grow, prow)) in gm.chunks_mut(side).zip(pm.chunks(side)).enumerate() {
                let ry = dy * (cell_centre(row, side) - my);
                for (col, (gv, &pv)) in grow.iter_mut().zip(prow).enumerate() {
                    *gv = pv * (dx * (cell_centre(col, side) - mx) + ry);
                }
            }
        });
    }

    /// Runs `f(keypoint, sample, ∂L/∂logits, probabilities, position)` on every keypoint's map of every sample,
    /// the keypoints in parallel: `dlogits` is `K × [B·s·s]` and `out` the forward pass's positions, `2K × B`.
    fn for_each_map(
        &self,
        out: ArrayView2<'_, f32>,
        mut dlogits: ArrayViewMut2<'_, f32>,
        f: impl Fn(usize, usize, &mut [f32], &[f32], (f32, f32)) + Sync,
    ) {
        let k = self.keypoints;
        let hw = self.side * self.side;
        dlogits
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .zip(self.probs.axis_iter(Axis(0)))
            .enumerate()
            .for_each(|(c, (mut g, p))| {
                let g = g.as_slice_mut().expect("invariant: rows are contiguous");
                let p = p.to_slice().expect("invariant: rows are contiguous");
                for (b, (gm, pm)) in g.chunks_mut(hw).zip(p.chunks(hw)).enumerate() {
                    f(c, b, gm, pm, (out[[c, b]], out[[k + c, b]]));
                }
            });
    }

    /// Adds to `dlogits` (`K × [B·s·s]`, ∂L/∂logit) the gradient of the concentration term
    /// `weight / B · Σ_k,b Var_kb`, the spread of each keypoint's distribution about its position (`out`,
    /// the forward pass's `2K × B`): `weight / B · p_ij · (d_ij − Var)` with `d_ij` the squared distance of cell
    /// `ij` from the position (Zhang et al. 2018, "Unsupervised discovery of object landmarks as structural
    /// representations"). The position's own dependence on the logits drops out, since `Σ p (g − m) = 0`.
    /// The maps before `first` take no part.
    pub fn add_concentration(
        &self,
        out: ArrayView2<'_, f32>,
        weight: f32,
        first: usize,
        dlogits: ArrayViewMut2<'_, f32>,
    ) {
        let side = self.side;
        let batch = self.probs.ncols() / (side * side);
        let scale = weight / batch as f32;
        self.for_each_map(out, dlogits, |c, _, gm, pm, (mx, my)| {
            if c < first {
                return;
            }
            let d = |i: usize| {
                let (x, y) = (
                    cell_centre(i % side, side) - mx,
                    cell_centre(i / side, side) - my,
                );
                x * x + y * y
            };
            let var: f32 = pm.iter().enumerate().map(|(i, &pv)| pv * d(i)).sum();
            for (i, (gv, &pv)) in gm.iter_mut().zip(pm).enumerate() {
                *gv += scale * pv * (d(i) - var);
            }
        });
    }
}

/// The separation term of `K` positions per sample (`pos`, `2K × B`, rows 0..K x and K..2K y):
/// `weight / B · Σ_b Σ_first≤k<l exp(−‖m_k − m_l‖² / 2σ²)`, which is largest when keypoints coincide (Zhang et
/// al. 2018); the positions before `first` take no part. Adds its gradient to `dpos` and returns its value.
pub(crate) fn add_separation(
    pos: ArrayView2<'_, f32>,
    sigma: f32,
    weight: f32,
    first: usize,
    mut dpos: ArrayViewMut2<'_, f32>,
) -> f64 {
    let k = pos.nrows() / 2;
    let batch = pos.ncols();
    let scale = weight / batch as f32;
    let inv = 1.0 / (2.0 * sigma * sigma);
    let mut total = 0.0f64;
    for b in 0..batch {
        for i in first..k {
            for j in (i + 1)..k {
                let (dx, dy) = (pos[[i, b]] - pos[[j, b]], pos[[k + i, b]] - pos[[k + j, b]]);
                let e = (-(dx * dx + dy * dy) * inv).exp();
                total += f64::from(scale * e);
                // ∂/∂m_i of scale · e is −scale · e · (m_i − m_j)/σ², and the opposite for m_j.
                let g = -scale * e * 2.0 * inv;
                dpos[[i, b]] += g * dx;
                dpos[[j, b]] -= g * dx;
                dpos[[k + i, b]] += g * dy;
                dpos[[k + j, b]] -= g * dy;
            }
        }
    }
    total
}

/// The cells of the encoder's last grid that see the robot: a cell is in when any input pixel of its receptive
/// field differs from the static background by more than `threshold` in some colour channel. `diff` is the
/// channel-major input minus the background, `C × [B·size·size]` (only the first `colour` rows are read, so
/// constant coordinate planes do not count); `levels` 4×4 stride-2 padding-1 layers lie between the input and
/// the grid (cell `i` of a layer covers cells `2i − 1 ..= 2i + 2` of the one below). Returns `[B·s·s]` with
/// `s = size / 2^levels`.
#[must_use]
pub(crate) fn foreground_cells(
    diff: ArrayView2<'_, f32>,
    colour: usize,
    size: usize,
    levels: usize,
    threshold: f32,
) -> Vec<bool> {
    let hw = size * size;
    let batch = diff.ncols() / hw;
    let side = size >> levels;
    let mut out = vec![false; batch * side * side];
    out.par_chunks_mut(side * side)
        .enumerate()
        .for_each(|(b, cells)| {
            let mut mask: Vec<bool> = (0..hw)
                .map(|p| (0..colour).any(|c| diff[[c, b * hw + p]].abs() > threshold))
                .collect();
            let mut s = size;
            for _ in 0..levels {
                let half = s / 2;
                let mut next = vec![false; half * half];
                for (i, row) in next.chunks_mut(half).enumerate() {
                    let rows = (2 * i).saturating_sub(1)..(2 * i + 3).min(s);
                    for (j, v) in row.iter_mut().enumerate() {
                        let cols = (2 * j).saturating_sub(1)..(2 * j + 3).min(s);
                        *v = rows.clone().any(|r| cols.clone().any(|c| mask[r * s + c]));
                    }
                }
                mask = next;
                s = half;
            }
            cells.copy_from_slice(&mask);
        });
    out
}

/// K isotropic Gaussian blobs of standard deviation `sigma` (in the same [−1, 1] units), peak 1.
#[derive(Debug, Clone)]
pub(crate) struct GaussianMaps {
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
        sm.forward(logits.view(), None, out.view_mut());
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
        // Sample 0 restricted to five cells, sample 1 to none (so: all of them).
        let mut support = vec![false; batch * side * side];
        for cell in [1, 2, 6, 9, 15] {
            support[cell] = true;
        }
        for support in [None, Some(support.as_slice())] {
            let mut forward = |z: &Array2<f32>| {
                let mut sm = SpatialSoftmax::new(k, side);
                let mut out = Array2::zeros((2 * k, batch));
                sm.forward(z.view(), support, out.view_mut());
                out
            };
            let mut backward = |z: &Array2<f32>, w: &Array2<f32>| {
                let mut sm = SpatialSoftmax::new(k, side);
                let mut out = Array2::zeros((2 * k, batch));
                sm.forward(z.view(), support, out.view_mut());
                let mut dz = Array2::zeros(z.dim());
                sm.backward(out.view(), w.view(), dz.view_mut());
                dz
            };
            check(&mut forward, &mut backward, &logits, &weights);
        }
    }

    #[test]
    fn concentration_gradient_matches_finite_differences() {
        let (k, side, batch, weight) = (2, 4, 3, 0.7f32);
        let logits = random(k, batch * side * side, 2.0, 3);
        let hw = side * side;
        for first in [0, 1] {
            concentration_gradient_matches_finite_differences_with(
                k, side, batch, weight, first, &logits,
            );
        }
        // A peaked map has no spread left to lose: its gradient all but vanishes.
        let mut peaked = Array2::from_elem((1, hw), -30.0f32);
        peaked[[0, 5]] = 30.0;
        let mut sm = SpatialSoftmax::new(1, side);
        let mut out = Array2::zeros((2, 1));
        sm.forward(peaked.view(), None, out.view_mut());
        let mut dz = Array2::zeros(peaked.dim());
        sm.add_concentration(out.view(), 1.0, 0, dz.view_mut());
        assert!(dz.iter().all(|g| g.abs() < 1e-6), "{dz:?}");
    }

    /// The concentration term over the maps from `first` on, against finite differences; the maps before it
    /// get no gradient.
    fn concentration_gradient_matches_finite_differences_with(
        k: usize,
        side: usize,
        batch: usize,
        weight: f32,
        first: usize,
        logits: &Array2<f32>,
    ) {
        let hw = side * side;
        // The term itself: weight / B · Σ_k≥first,b Σ_ij p_ij ‖g_ij − m_kb‖².
        let mut value = |z: &Array2<f32>| {
            let mut sm = SpatialSoftmax::new(k, side);
            let mut out = Array2::zeros((2 * k, batch));
            sm.forward(z.view(), None, out.view_mut());
            let mut total = 0.0f32;
            for c in first..k {
                for b in 0..batch {
                    for i in 0..hw {
                        let dx = cell_centre(i % side, side) - out[[c, b]];
                        let dy = cell_centre(i / side, side) - out[[k + c, b]];
                        total += sm.probs[[c, b * hw + i]] * (dx * dx + dy * dy);
                    }
                }
            }
            Array2::from_elem((1, 1), weight * total / batch as f32)
        };
        let mut backward = |z: &Array2<f32>, _: &Array2<f32>| {
            let mut sm = SpatialSoftmax::new(k, side);
            let mut out = Array2::zeros((2 * k, batch));
            sm.forward(z.view(), None, out.view_mut());
            let mut dz = Array2::zeros(z.dim());
            sm.add_concentration(out.view(), weight, first, dz.view_mut());
            dz
        };
        let dz = backward(logits, logits);
        for c in 0..first {
            assert!(dz.row(c).iter().all(|&g| g == 0.0), "free map {c} moved");
        }
        check(&mut value, &mut backward, logits, &Array2::ones((1, 1)));
    }

    #[test]
    fn separation_gradient_matches_finite_differences_and_pushes_keypoints_apart() {
        let (k, batch, sigma, weight) = (3, 2, 0.3f32, 0.5f32);
        let pos = random(2 * k, batch, 0.4, 4);
        for first in [0, 1] {
            let mut value = |p: &Array2<f32>| {
                let mut sink = Array2::zeros(p.dim());
                let v = add_separation(p.view(), sigma, weight, first, sink.view_mut());
                Array2::from_elem((1, 1), v as f32)
            };
            let mut backward = |p: &Array2<f32>, _: &Array2<f32>| {
                let mut d = Array2::zeros(p.dim());
                add_separation(p.view(), sigma, weight, first, d.view_mut());
                d
            };
            check(&mut value, &mut backward, &pos, &Array2::ones((1, 1)));
        }
        // Keypoint 0 free: it coincides with keypoint 1 and is not pushed, nor is 1 pushed by it.
        let pos = Array2::from_shape_vec((6, 1), vec![0.1, 0.1, 0.9, 0.0, 0.0, 0.0]).unwrap();
        let mut d = Array2::zeros((6, 1));
        add_separation(pos.view(), sigma, 1.0, 1, d.view_mut());
        assert!(d[[0, 0]] == 0.0 && d[[3, 0]] == 0.0, "{d:?}");
        assert!(d[[1, 0]] > 0.0 && d[[2, 0]] < 0.0, "{d:?}");
        // Two keypoints a little apart along x: descending the gradient moves them further apart.
        let pos = Array2::from_shape_vec((4, 1), vec![0.1, 0.2, 0.0, 0.0]).unwrap();
        let mut d = Array2::zeros((4, 1));
        let v = add_separation(pos.view(), sigma, 1.0, 0, d.view_mut());
        assert!((v - f64::from((-0.01f32 / (2.0 * sigma * sigma)).exp())).abs() < 1e-6);
        assert!(d[[0, 0]] > 0.0 && d[[1, 0]] < 0.0, "{d:?}");
        assert!(d[[2, 0]] == 0.0 && d[[3, 0]] == 0.0);
    }

    #[test]
    fn spatial_softmax_with_support_ignores_the_other_cells() {
        let (side, hw) = (8, 64);
        // The largest logit lies outside the support; inside it, two cells of logit 1 and one of logit 0.
        let mut logits = Array2::zeros((1, hw));
        logits[[0, 0]] = 50.0;
        logits[[0, 3 * side + 4]] = 1.0;
        logits[[0, 5 * side + 6]] = 1.0;
        let mut support = vec![false; hw];
        support[3 * side + 4] = true;
        support[5 * side + 6] = true;
        support[7 * side + 7] = true;
        let mut sm = SpatialSoftmax::new(1, side);
        let mut out = Array2::zeros((2, 1));
        sm.forward(logits.view(), Some(&support), out.view_mut());
        let (e1, e2) = (1.0f32.exp(), 1.0f32);
        let total = 2.0 * e1 + e2;
        let ex =
            (e1 * cell_centre(4, side) + e1 * cell_centre(6, side) + e2 * cell_centre(7, side))
                / total;
        let ey =
            (e1 * cell_centre(3, side) + e1 * cell_centre(5, side) + e2 * cell_centre(7, side))
                / total;
        assert!((out[[0, 0]] - ex).abs() < 1e-5, "{} vs {ex}", out[[0, 0]]);
        assert!((out[[1, 0]] - ey).abs() < 1e-5, "{} vs {ey}", out[[1, 0]]);
    }

    #[test]
    fn foreground_cells_are_the_receptive_fields_of_changed_pixels() {
        let size = 16;
        let hw = size * size;
        // Two samples, three colour planes and a coordinate plane that is never read.
        let mut diff = Array2::from_elem((4, 2 * hw), 0.0f32);
        diff.row_mut(3).fill(1.0);
        // Sample 0: one changed pixel at row 5, column 9, in the green plane; sample 1: a change under the
        // threshold only.
        diff[[1, 5 * size + 9]] = -0.5;
        diff[[0, hw + 3]] = 0.01;
        let one = foreground_cells(diff.view(), 3, size, 1, 0.02);
        assert_eq!(one.len(), 2 * 64);
        // Cell i covers pixels 2i−1 ..= 2i+2: pixel 5 is in cells 2 and 3, pixel 9 in cells 4 and 5.
        let on: Vec<usize> = (0..64).filter(|&c| one[c]).collect();
        assert_eq!(on, vec![2 * 8 + 4, 2 * 8 + 5, 3 * 8 + 4, 3 * 8 + 5]);
        assert!(one[64..].iter().all(|&v| !v));
        // Two levels: rows 2, 3 of level one are in rows 0 ..= 2 of level two; columns 4, 5 in 1 ..= 3.
        let two = foreground_cells(diff.view(), 3, size, 2, 0.02);
        let on: Vec<usize> = (0..16).filter(|&c| two[c]).collect();
        let expected: Vec<usize> = (0..3)
            .flat_map(|r| (1..4).map(move |c| r * 4 + c))
            .collect();
        assert_eq!(on, expected);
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
