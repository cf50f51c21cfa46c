//! train: the keypoint decoder's positions as one kinematic chain. The decoder's linear layer gives, per
//! sample, a root position and K − 1 direction vectors; position 0 is the root, and position i is position
//! i − 1 plus the i-th direction, normalised, times one learned segment length. The K positions are then a
//! chain of equal segments in a fixed order, as the snake is, so position i stands for the same place along
//! the body in every frame, and position 0 is a linear function of the code.
//!
//! Reads `2K × B` (rows 0..K x, K..2K y, in the [−1, 1] image units of [`super::keypoints`]) and writes
//! positions of the same shape; its backward pass maps ∂L/∂position back and writes the length's gradient.

use ndarray::{ArrayView2, ArrayViewMut2};

use super::param::Param;

/// Added under the square root of a direction's norm, so that a zero vector has a finite gradient.
const EPS2: f32 = 1e-6;

/// The chain of [`crate::train::model::DecoderPositions::Kinematic`].
#[derive(Debug, Clone)]
pub(crate) struct Kinematic {
    pub keypoints: usize,
    /// The linear layer's root is the chain's centroid, not its position 0: the chain is built from position
    /// 0 and then moved so that its mean lies at the root.
    pub centred: bool,
    /// ln of the segment length in image units (`[1]`).
    pub log_length: Param,
}

impl Kinematic {
    /// A chain of `keypoints` positions with segments of `length` image units, rooted at its position 0 or,
    /// `centred`, at its centroid.
    #[must_use]
    pub fn new(keypoints: usize, length: f32, centred: bool) -> Self {
        Kinematic {
            keypoints,
            centred,
            log_length: Param::constant("log_length", vec![1], 1, 1, length.ln()),
        }
    }

    /// The positions `pos` (`2K × B`) of the chain that `raw` (`2K × B`: the root in column 0 of each half,
    /// the directions after it) describes.
    pub fn forward(&self, raw: ArrayView2<'_, f32>, mut pos: ArrayViewMut2<'_, f32>) {
        let k = self.keypoints;
        let length = self.log_length.value[[0, 0]].exp();
        for b in 0..raw.ncols() {
            pos[[0, b]] = raw[[0, b]];
            pos[[k, b]] = raw[[k, b]];
            for i in 1..k {
                let (u, v) = (raw[[i, b]], raw[[k + i, b]]);
                let n = (u * u + v * v + EPS2).sqrt();
                pos[[i, b]] = pos[[i - 1, b]] + length * u / n;
                pos[[k + i, b]] = pos[[k + i - 1, b]] + length * v / n;
            }
            if self.centred {
                for half in [0, k] {
                    let shift =
                        (0..k).map(|i| pos[[half + i, b]]).sum::<f32>() / k as f32 - raw[[half, b]];
                    (0..k).for_each(|i| pos[[half + i, b]] -= shift);
                }
            }
        }
    }

    /// From `dpos` (∂L/∂position) writes ∂L/∂raw into `draw` and the length's gradient. Position j moves
    /// with the root and with every direction up to j, so direction i receives the sum `g_i` of ∂L/∂position
    /// over positions i..K; with `d = (u, v) / n`, `∂L/∂(u, v) = length / n · (g_i − d (d · g_i))` (with the
    /// ε under the norm, `(u, v) / n²` in place of `d / n` in the second term's `d (d · g)`), and
    /// `∂L/∂ln length = length · Σ_i d · g_i`.
    pub fn backward(
        &mut self,
        raw: ArrayView2<'_, f32>,
        dpos: ArrayView2<'_, f32>,
        mut draw: ArrayViewMut2<'_, f32>,
    ) {
        let k = self.keypoints;
        let length = self.log_length.value[[0, 0]].exp();
        let mut dlength = 0.0f64;
        for b in 0..raw.ncols() {
            // Every position moves with the root, centred or not: it receives the sum of ∂L/∂position.
            // Centred, position i is q_i − mean(q) + root, so q_i receives ∂L/∂pos_i − mean(∂L/∂pos).
            let sum = |half: usize| (0..k).map(|i| dpos[[half + i, b]]).sum::<f32>();
            let (sx, sy) = (sum(0), sum(k));
            let (mx, my) = if self.centred {
                (sx / k as f32, sy / k as f32)
            } else {
                (0.0, 0.0)
            };
            let (mut gx, mut gy) = (0.0f32, 0.0f32);
            for i in (1..k).rev() {
                gx += dpos[[i, b]] - mx;
                gy += dpos[[k + i, b]] - my;
                let (u, v) = (raw[[i, b]], raw[[k + i, b]]);
                let n2 = u * u + v * v + EPS2;
                let n = n2.sqrt();
                let along = (u * gx + v * gy) / n2;
                draw[[i, b]] = length / n * (gx - u * along);
                draw[[k + i, b]] = length / n * (gy - v * along);
                dlength += f64::from((u * gx + v * gy) / n);
            }
            draw[[0, b]] = sx;
            draw[[k, b]] = sy;
        }
        self.log_length.grad[[0, 0]] = (f64::from(length) * dlength) as f32;
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn the_chain_has_equal_segments_from_the_root() {
        let chain = Kinematic::new(3, 0.2, false);
        // Root (0.1, −0.3); directions (3, 4) and (0, −2), of any length.
        let raw = Array2::from_shape_vec((6, 1), vec![0.1, 3.0, 0.0, -0.3, 4.0, -2.0]).unwrap();
        let mut pos = Array2::zeros((6, 1));
        chain.forward(raw.view(), pos.view_mut());
        let expected = [
            0.1,
            0.1 + 0.12,
            0.1 + 0.12,
            -0.3,
            -0.3 + 0.16,
            -0.3 + 0.16 - 0.2,
        ];
        for (r, e) in expected.iter().enumerate() {
            assert!(
                (pos[[r, 0]] - e).abs() < 1e-5,
                "row {r}: {} against {e}",
                pos[[r, 0]]
            );
        }
        // Centred: the same shape, moved so that its mean is the root.
        let centred = Kinematic::new(3, 0.2, true);
        let mut moved = Array2::zeros((6, 1));
        centred.forward(raw.view(), moved.view_mut());
        for half in [0, 3] {
            let mean = (0..3).map(|i| moved[[half + i, 0]]).sum::<f32>() / 3.0;
            assert!((mean - raw[[half, 0]]).abs() < 1e-5, "{moved:?}");
            for i in 1..3 {
                let (a, b) = (
                    moved[[half + i, 0]] - moved[[half, 0]],
                    pos[[half + i, 0]] - pos[[half, 0]],
                );
                assert!((a - b).abs() < 1e-5, "{moved:?}");
            }
        }
    }

    #[test]
    fn chain_gradients_match_finite_differences() {
        for (centred, k) in [(false, 4), (true, 4), (false, 2), (true, 2)] {
            chain_gradients_match_finite_differences_with(centred, k);
        }
    }

    fn chain_gradients_match_finite_differences_with(centred: bool, k: usize) {
        let batch = 3;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let raw = Array2::from_shape_fn((2 * k, batch), |_| rng.random_range(-1.0..1.0f32));
        let weights = Array2::from_shape_fn((2 * k, batch), |_| rng.random_range(-1.0..1.0f32));
        let mut chain = Kinematic::new(k, 0.15, centred);
        // L = Σ weights · positions: ∂L/∂position is the weights.
        let loss = |chain: &Kinematic, raw: &Array2<f32>| {
            let mut pos = Array2::zeros(raw.dim());
            chain.forward(raw.view(), pos.view_mut());
            pos.iter()
                .zip(&weights)
                .map(|(&p, &w)| f64::from(p) * f64::from(w))
                .sum::<f64>()
        };
        let mut draw = Array2::zeros(raw.dim());
        chain.backward(raw.view(), weights.view(), draw.view_mut());
        let eps = 1e-3f32;
        let close = |what: &str, analytic: f32, plus: f64, minus: f64| {
            let numeric = (plus - minus) / (2.0 * f64::from(eps));
            let tol = 1e-2 * numeric.abs().max(f64::from(analytic).abs()) + 1e-4;
            assert!(
                (numeric - f64::from(analytic)).abs() <= tol,
                "{what}: analytic {analytic} vs numeric {numeric}"
            );
        };
        for r in 0..2 * k {
            for b in 0..batch {
                let mut p = raw.clone();
                p[[r, b]] += eps;
                let plus = loss(&chain, &p);
                p[[r, b]] -= 2.0 * eps;
                let minus = loss(&chain, &p);
                close(
                    &format!("centred {centred}, raw {r},{b}"),
                    draw[[r, b]],
                    plus,
                    minus,
                );
            }
        }
        let grad = chain.log_length.grad[[0, 0]];
        chain.log_length.value[[0, 0]] += eps;
        let plus = loss(&chain, &raw);
        chain.log_length.value[[0, 0]] -= 2.0 * eps;
        let minus = loss(&chain, &raw);
        close("log_length", grad, plus, minus);
    }
}
