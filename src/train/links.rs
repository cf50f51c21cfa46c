//! train: the keypoint decoder's drawn links (AutoLink: He, Wandt and Rhodin 2022, "AutoLink:
//! self-supervised learning of human skeletons and object outlines by linking keypoints"). Every pair of the K
//! decoded positions (or, as a chain, every consecutive pair) is joined by a line segment of learned strength; a
//! pixel's link map is the largest `w_ij · exp(−d_ij² / σ²)` over the pairs (`d_ij` its distance from segment
//! ij, `σ` a learned width), and the decoder's logits gain `colour · map`, one learned value per colour, over
//! what the convolutions paint.
//!
//! The convolutions paint from Gaussian blobs on a grid a quarter of the image side, and what they draw of a
//! one-pixel-wide snake is a blur around it; the segments are drawn at full resolution from sub-pixel positions,
//! so a code that holds where the links are can draw them there. Reads positions `2K × B` (rows 0..K are x,
//! K..2K are y, in the [−1, 1] image units of [`super::keypoints`]) and adds into the decoder's logits
//! `3 × [B·s·s]`; its backward pass adds ∂L/∂position and writes its three parameters' gradients.

use ndarray::{ArrayView2, ArrayViewMut2};
use rayon::prelude::*;

use super::keypoints::cell_centre;
use super::param::Param;

/// A pixel no segment reaches.
const NONE: u32 = u32::MAX;
/// Segments are drawn out to this many widths (the map is below e^−16 there).
const REACH: f32 = 4.0;
/// The strengths' logits and the colour are stored divided by this: Adam moves a parameter by about its
/// learning rate per step whatever the gradient's scale, and a link has to go from ½ to on or off, and a colour
/// by a few logits, within the first epochs, not after thousands of steps (as the keypoint temperature is
/// learned in log space for the same reason).
const GAIN: f32 = 10.0;

/// The cells whose centres lie in `[lo, hi]`.
fn cells_between(lo: f32, hi: f32, side: usize) -> std::ops::Range<usize> {
    let s = side as f32;
    // Centre i is at (2i + 1)/s − 1, so it lies in [lo, hi] for (s(lo + 1) − 1)/2 ≤ i ≤ (s(hi + 1) − 1)/2.
    let first = ((s * (lo + 1.0) - 1.0) / 2.0).ceil().clamp(0.0, s);
    let last = ((s * (hi + 1.0) - 1.0) / 2.0).floor() + 1.0;
    first as usize..last.clamp(first, s) as usize
}

/// The squared distance from `p` to the segment `a`–`b`, the segment's parameter `t` of the nearest point and
/// the offset `p − q` from that point `q`.
#[inline]
fn nearest(p: (f32, f32), a: (f32, f32), b: (f32, f32)) -> (f32, f32, (f32, f32)) {
    let (ux, uy) = (b.0 - a.0, b.1 - a.1);
    let (vx, vy) = (p.0 - a.0, p.1 - a.1);
    let len2 = ux * ux + uy * uy;
    let t = if len2 > 0.0 {
        ((vx * ux + vy * uy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (ox, oy) = (vx - t * ux, vy - t * uy);
    (ox * ox + oy * oy, t, (ox, oy))
}

#[inline]
fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// The pairs that are joined, in the order of [`Links::strength`]: every pair (i, j), `first` ≤ i < j, in row
/// order, or with `chain` only the consecutive ones (i, i + 1); positions before `first` are joined to nothing.
fn pairs(k: usize, chain: bool, first: usize) -> Vec<(usize, usize)> {
    if chain {
        return (first + 1..k).map(|j| (j - 1, j)).collect();
    }
    (first..k)
        .flat_map(|i| (i + 1..k).map(move |j| (i, j)))
        .collect()
}

/// One sample's share of [`Links::backward`]: its positions' gradient and its parts of the parameters'.
struct Sample {
    dpos: Vec<f32>,
    strength: Vec<f64>,
    width: f64,
    colour: Vec<f64>,
}

/// The links between the decoded keypoints and what they paint.
#[derive(Debug, Clone)]
pub(crate) struct Links {
    pub keypoints: usize,
    /// Only consecutive positions are joined: the decoder draws one open chain through its K positions in
    /// their order, as the snake is one chain of links, instead of a segment between every pair.
    pub chain: bool,
    /// Positions before this one are joined to nothing ([`crate::train::model::KeypointConfig::free`]).
    pub first: usize,
    /// The image side the map is drawn at.
    pub side: usize,
    /// The logit of each pair's strength over [`GAIN`] (`[K(K−1)/2]`, `[K − 1]` for a chain, in [`pairs`] order):
    /// `w = σ(GAIN · strength)`.
    pub strength: Param,
    /// ln σ, the segments' width in image units (`[1]`).
    pub log_width: Param,
    /// What a fully drawn pixel adds to each colour's logit, over [`GAIN`] (`[3]`).
    pub colour: Param,
    /// The last forward pass's map `[B·s·s]`, and the pair that gave each pixel its value.
    map: Vec<f32>,
    pair: Vec<u32>,
}

impl Links {
    /// Links of `keypoints` positions drawn on a `side × side` image of `channels` colours: every pair of the
    /// positions from `first` on (or with `chain` every consecutive pair) at strength ½, a width of one pixel,
    /// and no colour yet (the map adds nothing until the colour is learned).
    #[must_use]
    pub fn new(keypoints: usize, side: usize, channels: usize, chain: bool, first: usize) -> Self {
        let n = pairs(keypoints, chain, first).len();
        Links {
            keypoints,
            chain,
            first,
            side,
            strength: Param::constant("strength", vec![n], 1, n, 0.0),
            log_width: Param::constant("log_width", vec![1], 1, 1, (2.0 / side as f32).ln()),
            colour: Param::constant("colour", vec![channels], channels, 1, 0.0),
            map: Vec::new(),
            pair: Vec::new(),
        }
    }

    /// Each pair's strength `w`.
    fn strengths(&self) -> Vec<f32> {
        self.strength
            .value
            .iter()
            .map(|&s| sigmoid(GAIN * s))
            .collect()
    }

    /// Sets what a fully drawn pixel adds to each colour's logit.
    pub fn set_colour(&mut self, logits: &[f32]) {
        for (v, &l) in self.colour.value.iter_mut().zip(logits) {
            *v = l / GAIN;
        }
    }

    /// The last forward pass's map, `[B·s·s]`.
    #[cfg(test)]
    pub fn map(&self) -> &[f32] {
        &self.map
    }

    /// Draws the links of `pos` (`2K × B`) and adds `colour · map` to `logits` (`C × [B·s·s]`).
    pub fn forward(&mut self, pos: ArrayView2<'_, f32>, mut logits: ArrayViewMut2<'_, f32>) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        let batch = pos.ncols();
        self.map.clear();
        self.map.resize(batch * hw, 0.0);
        self.pair.clear();
        self.pair.resize(batch * hw, NONE);
        let width = self.log_width.value[[0, 0]].exp();
        let (inv_var, reach) = (1.0 / (width * width), REACH * width);
        let strengths = self.strengths();
        let pairs = pairs(k, self.chain, self.first);
        self.map
            .par_chunks_mut(hw)
            .zip(self.pair.par_chunks_mut(hw))
            .enumerate()
            .for_each(|(b, (map, pair))| {
                for (n, (&(i, j), &w)) in pairs.iter().zip(&strengths).enumerate() {
                    let (a, e) = (
                        (pos[[i, b]], pos[[k + i, b]]),
                        (pos[[j, b]], pos[[k + j, b]]),
                    );
                    let cols = cells_between(a.0.min(e.0) - reach, a.0.max(e.0) + reach, side);
                    for row in cells_between(a.1.min(e.1) - reach, a.1.max(e.1) + reach, side) {
                        let py = cell_centre(row, side);
                        for col in cols.clone() {
                            let (d2, _, _) = nearest((cell_centre(col, side), py), a, e);
                            let v = w * (-d2 * inv_var).exp();
                            let p = row * side + col;
                            if v > map[p] {
                                map[p] = v;
                                pair[p] = n as u32;
                            }
                        }
                    }
                }
            });
        for (ch, mut row) in logits.outer_iter_mut().enumerate() {
            let c = GAIN * self.colour.value[[ch, 0]];
            let row = row.as_slice_mut().expect("invariant: rows are contiguous");
            row.par_chunks_mut(hw)
                .zip(self.map.par_chunks(hw))
                .for_each(|(r, m)| r.iter_mut().zip(m).for_each(|(v, &m)| *v += c * m));
        }
    }

    /// From `dlogits` (`C × [B·s·s]`, ∂L/∂logit) adds ∂L/∂position into `dpos` (`2K × B`) and writes the
    /// gradients of the strengths, the width and the colour. Each pixel's gradient goes to the pair that drew
    /// it (the map is a maximum). The nearest point `q = a + t(b − a)` minimises the distance, so
    /// `∂d²/∂a = −2(p − q)(1 − t)` and `∂d²/∂b = −2(p − q)t` with `t` held fixed.
    pub fn backward(
        &mut self,
        pos: ArrayView2<'_, f32>,
        dlogits: ArrayView2<'_, f32>,
        mut dpos: ArrayViewMut2<'_, f32>,
    ) {
        let (k, side) = (self.keypoints, self.side);
        let hw = side * side;
        let batch = pos.ncols();
        let width = self.log_width.value[[0, 0]].exp();
        let inv_var = 1.0 / (width * width);
        let strengths = self.strengths();
        let colour: Vec<f32> = self.colour.value.iter().map(|&c| GAIN * c).collect();
        let pairs = pairs(k, self.chain, self.first);
        let samples: Vec<Sample> = (0..batch)
            .into_par_iter()
            .map(|b| {
                let mut s = Sample {
                    dpos: vec![0.0; 2 * k],
                    strength: vec![0.0; pairs.len()],
                    width: 0.0,
                    colour: vec![0.0; colour.len()],
                };
                for p in 0..hw {
                    let at = b * hw + p;
                    let n = self.pair[at];
                    if n == NONE {
                        continue;
                    }
                    let v = self.map[at];
                    let mut g = 0.0f32;
                    for (ch, c) in colour.iter().enumerate() {
                        let d = dlogits[[ch, at]];
                        s.colour[ch] += f64::from(GAIN * d * v);
                        g += d * c;
                    }
                    if g == 0.0 {
                        continue;
                    }
                    let n = n as usize;
                    let (i, j) = pairs[n];
                    let (a, e) = (
                        (pos[[i, b]], pos[[k + i, b]]),
                        (pos[[j, b]], pos[[k + j, b]]),
                    );
                    let point = (cell_centre(p % side, side), cell_centre(p / side, side));
                    let (d2, t, (ox, oy)) = nearest(point, a, e);
                    let gv = g * v;
                    s.strength[n] += f64::from(GAIN * gv * (1.0 - strengths[n]));
                    s.width += f64::from(gv * 2.0 * d2 * inv_var);
                    // ∂v/∂d² = −v/σ², so ∂L/∂a = g · v/σ² · 2(p − q)(1 − t), and ∂L/∂b the same with t.
                    let f = 2.0 * gv * inv_var;
                    s.dpos[i] += f * ox * (1.0 - t);
                    s.dpos[k + i] += f * oy * (1.0 - t);
                    s.dpos[j] += f * ox * t;
                    s.dpos[k + j] += f * oy * t;
                }
                s
            })
            .collect();
        let mut strength = vec![0.0f64; pairs.len()];
        let (mut dwidth, mut dcolour) = (0.0f64, vec![0.0f64; colour.len()]);
        for (b, s) in samples.iter().enumerate() {
            for (row, &d) in s.dpos.iter().enumerate() {
                dpos[[row, b]] += d;
            }
            strength
                .iter_mut()
                .zip(&s.strength)
                .for_each(|(t, v)| *t += v);
            dwidth += s.width;
            dcolour.iter_mut().zip(&s.colour).for_each(|(t, v)| *t += v);
        }
        for (g, v) in self.strength.grad.iter_mut().zip(strength) {
            *g = v as f32;
        }
        self.log_width.grad[[0, 0]] = dwidth as f32;
        for (g, v) in self.colour.grad.iter_mut().zip(dcolour) {
            *g = v as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const IMAGE_CHANNELS: usize = 3;
    use ndarray::Array2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cells_between_finds_the_centres_inside_the_range() {
        // Side 4: centres at −0.75, −0.25, 0.25, 0.75.
        assert_eq!(cells_between(-0.3, 0.3, 4), 1..3);
        assert_eq!(cells_between(-2.0, 2.0, 4), 0..4);
        assert_eq!(cells_between(0.8, 2.0, 4), 4..4);
        assert_eq!(cells_between(-3.0, -0.8, 4), 0..0);
        assert_eq!(cells_between(0.25, 0.25, 4), 2..3);
    }

    #[test]
    fn a_link_is_drawn_along_its_segment_at_its_strength() {
        let side = 16;
        let mut links = Links::new(2, side, IMAGE_CHANNELS, false, 0);
        links.strength.value[[0, 0]] = 2.0 / GAIN;
        // From the centre of cell (row 8, col 2) to that of (row 8, col 12).
        let (x0, x1, y) = (
            cell_centre(2, side),
            cell_centre(12, side),
            cell_centre(8, side),
        );
        let pos = Array2::from_shape_vec((4, 1), vec![x0, x1, y, y]).unwrap();
        let mut logits = Array2::zeros((IMAGE_CHANNELS, side * side));
        links.colour.value[[0, 0]] = 1.0 / GAIN;
        links.forward(pos.view(), logits.view_mut());
        let w = sigmoid(2.0);
        let map = links.map();
        for col in 2..=12 {
            assert!((map[8 * side + col] - w).abs() < 1e-6, "on the segment");
            assert!(
                (logits[[0, 8 * side + col]] - w).abs() < 1e-6,
                "red gains the map"
            );
            assert!(
                logits[[1, 8 * side + col]].abs() < 1e-12,
                "green has no colour"
            );
        }
        // One pixel away (the width is one pixel): e^−1 of the peak; beyond the segment's end likewise.
        assert!((map[9 * side + 7] - w * (-1.0f32).exp()).abs() < 1e-5);
        assert!((map[8 * side + 13] - w * (-1.0f32).exp()).abs() < 1e-5);
        // Far away: nothing.
        assert!(map[2 * side + 7].abs() < 1e-12);
    }

    #[test]
    fn a_chain_joins_only_consecutive_positions() {
        assert_eq!(pairs(4, false, 0).len(), 6);
        assert_eq!(pairs(4, true, 0), vec![(0, 1), (1, 2), (2, 3)]);
        assert_eq!(pairs(4, false, 1), vec![(1, 2), (1, 3), (2, 3)]);
        assert_eq!(pairs(4, true, 2), vec![(2, 3)]);
        let side = 16;
        let mut links = Links::new(3, side, IMAGE_CHANNELS, true, 0);
        assert_eq!(
            links.strength.value.len(),
            2,
            "one strength per segment of the chain"
        );
        // A corner: (row 2, col 2) → (row 2, col 12) → (row 12, col 12). The pair (0, 2) would run along the
        // diagonal; the chain leaves it empty.
        let (c2, c12) = (cell_centre(2, side), cell_centre(12, side));
        let pos = Array2::from_shape_vec((6, 1), vec![c2, c12, c12, c2, c2, c12]).unwrap();
        let mut logits = Array2::zeros((IMAGE_CHANNELS, side * side));
        links.forward(pos.view(), logits.view_mut());
        let map = links.map();
        assert!(
            (map[2 * side + 7] - 0.5).abs() < 1e-6,
            "on the first segment"
        );
        assert!(
            (map[7 * side + 12] - 0.5).abs() < 1e-6,
            "on the second segment"
        );
        assert!(
            map[7 * side + 7] < 1e-6,
            "nothing on the diagonal from the first to the last"
        );
    }

    #[test]
    fn link_gradients_match_finite_differences() {
        // The last: position 0 is free (joined to nothing), so its gradient must come out zero.
        for (chain, first) in [(false, 0), (true, 0), (false, 1)] {
            link_gradients_match_finite_differences_with(chain, first);
        }
    }

    fn link_gradients_match_finite_differences_with(chain: bool, first: usize) {
        let (k, side, batch) = (3, 12, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pos = Array2::from_shape_fn((2 * k, batch), |_| rng.random_range(-0.7..0.7f32));
        let mut links = Links::new(k, side, IMAGE_CHANNELS, chain, first);
        links.log_width.value[[0, 0]] = 0.3f32.ln();
        links
            .strength
            .value
            .mapv_inplace(|_| rng.random_range(-0.1..0.1));
        links
            .colour
            .value
            .mapv_inplace(|_| rng.random_range(-0.1..0.1));
        let target = Array2::from_shape_fn((IMAGE_CHANNELS, batch * side * side), |_| {
            rng.random_range(-1.0..1.0f32)
        });
        // L = Σ target · logits: ∂L/∂logit is the target.
        let loss = |links: &mut Links, pos: &Array2<f32>| {
            let mut logits = Array2::zeros((IMAGE_CHANNELS, batch * side * side));
            links.forward(pos.view(), logits.view_mut());
            logits
                .iter()
                .zip(&target)
                .map(|(&l, &t)| f64::from(l * t))
                .sum::<f64>()
        };
        loss(&mut links, &pos);
        let mut dpos = Array2::zeros((2 * k, batch));
        links.backward(pos.view(), target.view(), dpos.view_mut());
        for i in 0..first {
            for b in 0..batch {
                assert!(
                    dpos[[i, b]] == 0.0 && dpos[[k + i, b]] == 0.0,
                    "free position {i} moved"
                );
            }
        }
        let eps = 1e-3f32;
        let close = |what: &str, analytic: f32, plus: f64, minus: f64| {
            let numeric = (plus - minus) / (2.0 * f64::from(eps));
            let tol = 2e-2 * numeric.abs().max(f64::from(analytic).abs()) + 1e-3;
            assert!(
                (numeric - f64::from(analytic)).abs() <= tol,
                "{what}: analytic {analytic} vs numeric {numeric}"
            );
        };
        for r in 0..2 * k {
            for b in 0..batch {
                let mut p = pos.clone();
                p[[r, b]] += eps;
                let plus = loss(&mut links, &p);
                p[[r, b]] -= 2.0 * eps;
                let minus = loss(&mut links, &p);
                close(
                    &format!("chain {chain}, first {first}, position {r},{b}"),
                    dpos[[r, b]],
                    plus,
                    minus,
                );
            }
        }
        let grads = [
            links.strength.grad.clone(),
            links.log_width.grad.clone(),
            links.colour.grad.clone(),
        ];
        for (t, grad) in grads.iter().enumerate() {
            for idx in 0..grad.len() {
                fn param(links: &mut Links, t: usize) -> &mut Param {
                    match t {
                        0 => &mut links.strength,
                        1 => &mut links.log_width,
                        _ => &mut links.colour,
                    }
                }
                let (r, c) = (idx / grad.ncols(), idx % grad.ncols());
                param(&mut links, t).value[[r, c]] += eps;
                let plus = loss(&mut links, &pos);
                param(&mut links, t).value[[r, c]] -= 2.0 * eps;
                let minus = loss(&mut links, &pos);
                param(&mut links, t).value[[r, c]] += eps;
                close(
                    &format!("chain {chain}, parameter {t}[{idx}]"),
                    grad[[r, c]],
                    plus,
                    minus,
                );
            }
        }
    }
}
