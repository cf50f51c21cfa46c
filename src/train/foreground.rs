//! train (evaluation): whether the reconstructions show the robot — the squared error over the robot's pixels
//! and the overlap of the robot as drawn with the robot as seen. Reads input frames, their reconstructions, the
//! empty arena and the mean training image, writes the report's `reconstruction` numbers.
//!
//! The robot covers under 1 % of a frame, so the whole-frame MSE of a network that draws only the floor is
//! barely above that of one that draws everything. A pixel is the robot's in an image when one of its colours
//! differs from the empty arena (the per-pixel median of training frames) by more than [`ROBOT_THRESHOLD`].

use ndarray::{Array3, ArrayView3, ArrayView4, Axis};
use serde::{Deserialize, Serialize};

/// Colour difference from the empty arena above which a pixel counts as the robot's: a quarter of the
/// [0, 1] range, far above compression noise and below the contrast of the snake's links with the floor, so a
/// reconstruction must draw the robot clearly (not a faint blur) for its pixels to count.
pub(crate) const ROBOT_THRESHOLD: f32 = 0.25;

/// The report's `reconstruction` section (validation split).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReconstructionQuality {
    /// Mean squared error per colour value over the pixels where the input or the reconstruction is the
    /// robot's (differs from the empty arena by more than `threshold`).
    pub foreground_mse: f64,
    /// The same for the mean training image in place of the reconstruction: what drawing no robot costs.
    pub foreground_mse_mean_image: f64,
    /// Intersection over union of the robot's pixels in the input and in the reconstruction, pooled over
    /// all frames (Σ intersection / Σ union).
    pub robot_iou: f64,
    /// The colour difference from the empty arena that makes a pixel the robot's.
    pub threshold: f64,
}

/// Running sums of [`ReconstructionQuality`] over batches.
#[derive(Debug, Clone)]
pub(crate) struct ForegroundStats {
    background: Array3<f32>,
    mean_image: Array3<f32>,
    threshold: f32,
    squared: f64,
    values: u64,
    mean_squared: f64,
    mean_values: u64,
    intersection: u64,
    union: u64,
}

/// Whether each pixel of `image` (`[3, H, W]`) is the robot's: `[H·W]` in row-major order.
fn robot_mask(image: ArrayView3<'_, f32>, background: &Array3<f32>, threshold: f32) -> Vec<bool> {
    let (_, h, w) = image.dim();
    let mut mask = vec![false; h * w];
    for (channel, bg) in image.outer_iter().zip(background.outer_iter()) {
        for ((m, &v), &b) in mask.iter_mut().zip(channel.iter()).zip(bg.iter()) {
            *m |= (v - b).abs() > threshold;
        }
    }
    mask
}

/// Σ (a − b)² over the masked pixels of `[3, H, W]` images, and the number of values summed.
fn masked_squared_error(
    a: ArrayView3<'_, f32>,
    b: ArrayView3<'_, f32>,
    mask: &[bool],
) -> (f64, u64) {
    let (mut sum, mut n) = (0.0, 0u64);
    for (ca, cb) in a.outer_iter().zip(b.outer_iter()) {
        for ((&va, &vb), &m) in ca.iter().zip(cb.iter()).zip(mask) {
            if m {
                sum += f64::from(va - vb).powi(2);
                n += 1;
            }
        }
    }
    (sum, n)
}

impl ForegroundStats {
    /// `background` and `mean_image` are `[3, H, W]` in [0, 1].
    ///
    /// # Panics
    /// When their shapes differ.
    #[must_use]
    pub fn new(background: Array3<f32>, mean_image: Array3<f32>, threshold: f32) -> Self {
        assert_eq!(background.dim(), mean_image.dim(), "image shapes");
        ForegroundStats {
            background,
            mean_image,
            threshold,
            squared: 0.0,
            values: 0,
            mean_squared: 0.0,
            mean_values: 0,
            intersection: 0,
            union: 0,
        }
    }

    /// Adds a batch of inputs and their reconstructions (both `[B, 3, H, W]`).
    ///
    /// # Panics
    /// When a shape differs from the background's.
    pub(crate) fn add(&mut self, inputs: &ArrayView4<'_, f32>, outputs: &ArrayView4<'_, f32>) {
        assert_eq!(inputs.dim(), outputs.dim(), "batch shapes");
        let mean_mask = robot_mask(self.mean_image.view(), &self.background, self.threshold);
        for (x, y) in inputs.axis_iter(Axis(0)).zip(outputs.axis_iter(Axis(0))) {
            assert_eq!(x.dim(), self.background.dim(), "frame shape");
            let seen = robot_mask(x, &self.background, self.threshold);
            let drawn = robot_mask(y, &self.background, self.threshold);
            let either: Vec<bool> = seen.iter().zip(&drawn).map(|(&a, &b)| a || b).collect();
            let (sum, n) = masked_squared_error(x, y, &either);
            self.squared += sum;
            self.values += n;
            let either_mean: Vec<bool> =
                seen.iter().zip(&mean_mask).map(|(&a, &b)| a || b).collect();
            let (sum, n) = masked_squared_error(x, self.mean_image.view(), &either_mean);
            self.mean_squared += sum;
            self.mean_values += n;
            self.intersection += seen.iter().zip(&drawn).filter(|(a, b)| **a && **b).count() as u64;
            self.union += either.iter().filter(|e| **e).count() as u64;
        }
    }

    /// The numbers so far (NaN where nothing was the robot's).
    #[must_use]
    pub fn finish(&self) -> ReconstructionQuality {
        let ratio = |a: f64, b: u64| if b == 0 { f64::NAN } else { a / b as f64 };
        ReconstructionQuality {
            foreground_mse: ratio(self.squared, self.values),
            foreground_mse_mean_image: ratio(self.mean_squared, self.mean_values),
            robot_iou: ratio(self.intersection as f64, self.union),
            threshold: f64::from(self.threshold),
        }
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array4;

    use super::*;

    /// A grey 4×4 arena, one frame with a red robot on pixels (0, 0) and (0, 1).
    fn scene() -> (Array3<f32>, Array4<f32>) {
        let background = Array3::from_elem((3, 4, 4), 0.5);
        let mut input = Array4::from_elem((1, 3, 4, 4), 0.5);
        for x in 0..2 {
            input[[0, 0, 0, x]] = 1.0;
            input[[0, 1, 0, x]] = 0.0;
        }
        (background, input)
    }

    #[test]
    fn a_perfect_reconstruction_has_zero_error_and_full_overlap() {
        let (background, input) = scene();
        let mut stats = ForegroundStats::new(background.clone(), background, 0.25);
        stats.add(&input.view(), &input.view());
        let q = stats.finish();
        assert!(q.foreground_mse.abs() < 1e-15, "{}", q.foreground_mse);
        assert!((q.robot_iou - 1.0).abs() < 1e-15, "{}", q.robot_iou);
        // The mean image (the empty arena) misses both robot pixels by 0.5 in red and green: 4 of 6 values.
        assert!((q.foreground_mse_mean_image - 4.0 * 0.25 / 6.0).abs() < 1e-12);
        assert!((q.threshold - 0.25).abs() < 1e-15);
    }

    #[test]
    fn a_half_drawn_robot_with_a_ghost_pixel() {
        let (background, input) = scene();
        // Drawn: (0, 0) exactly, (0, 1) left as floor, and a ghost at (3, 3) with blue 0.9.
        let mut output = Array4::from_elem((1, 3, 4, 4), 0.5);
        output[[0, 0, 0, 0]] = 1.0;
        output[[0, 1, 0, 0]] = 0.0;
        output[[0, 2, 3, 3]] = 0.9;
        // A faint difference below the threshold does not make a robot pixel.
        output[[0, 2, 2, 2]] = 0.7;
        let mut stats = ForegroundStats::new(background.clone(), background, 0.25);
        stats.add(&input.view(), &output.view());
        let q = stats.finish();
        // Seen {(0,0), (0,1)}, drawn {(0,0), (3,3)}: intersection 1, union 3.
        assert!((q.robot_iou - 1.0 / 3.0).abs() < 1e-12);
        // Over the union's 9 values: (0,1) misses red and green by 0.5, (3,3) blue by 0.4.
        let expected = (0.25 + 0.25 + 0.16) / 9.0;
        assert!(
            (q.foreground_mse - expected).abs() < 1e-7,
            "{}",
            q.foreground_mse
        );
    }

    #[test]
    fn batches_pool_their_counts() {
        let (background, input) = scene();
        let empty = Array4::from_elem((1, 3, 4, 4), 0.5);
        let mut stats = ForegroundStats::new(background.clone(), background, 0.25);
        stats.add(&input.view(), &input.view());
        stats.add(&input.view(), &empty.view());
        // Intersections 2 + 0 over unions 2 + 2.
        assert!((stats.finish().robot_iou - 0.5).abs() < 1e-12);
        let none = ForegroundStats::new(Array3::zeros((3, 4, 4)), Array3::zeros((3, 4, 4)), 0.25);
        assert!(none.finish().robot_iou.is_nan());
    }
}
