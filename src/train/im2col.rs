//! train: the geometry of every convolution in the model — a 4×4 kernel, stride 2, padding 1 between a "big"
//! grid (H × W) and a "small" grid (H/2 × W/2) — as im2col (gather big → columns) and its adjoint col2im
//! (scatter-add columns → big). Reads and writes one channel-major (`C × [samples × H × W]`) block of samples.
//!
//! A convolution gathers with [`im2col`] and multiplies; a transposed convolution multiplies and scatters with
//! [`col2im`]. Column `j = (b·Hs + oy)·Ws + ox` of the column matrix belongs to small-grid pixel (oy, ox) of
//! sample b; row `c·16 + ky·4 + kx` holds big-grid pixel (2·oy − 1 + ky, 2·ox − 1 + kx) of channel c, which is
//! PyTorch's `[.., C, kh, kw]` weight layout flattened.

use ndarray::{ArrayView2, ArrayViewMut2};

/// Kernel side.
pub const KERNEL: usize = 4;
/// Kernel taps per channel (rows of the column matrix per channel).
pub const TAPS: usize = KERNEL * KERNEL;

/// The small-grid range `lo..hi` of `o` for which `2·o − 1 + k` lies inside `0..2·small`: only the first tap
/// reaches past the top/left edge and only the last one past the bottom/right edge.
fn valid_range(k: usize, small: usize) -> (usize, usize) {
    (usize::from(k == 0), small - usize::from(k == KERNEL - 1))
}

/// Gathers `nb` samples of `x` (`C × [nb·H·W]`, big grid `h × w`, rows contiguous) into `cols`
/// (`C·16 × [nb·(h/2)·(w/2)]`, contiguous).
pub fn im2col(
    x: &ArrayView2<'_, f32>,
    nb: usize,
    h: usize,
    w: usize,
    cols: &mut ArrayViewMut2<'_, f32>,
) {
    let (hs, ws) = (h / 2, w / 2);
    let channels = x.nrows();
    debug_assert_eq!(x.ncols(), nb * h * w);
    debug_assert_eq!(cols.dim(), (channels * TAPS, nb * hs * ws));
    for c in 0..channels {
        let xrow = x.row(c);
        let xs = xrow
            .as_slice()
            .expect("invariant: activation rows are contiguous");
        for ky in 0..KERNEL {
            let (ylo, yhi) = valid_range(ky, hs);
            for kx in 0..KERNEL {
                let (xlo, xhi) = valid_range(kx, ws);
                let mut crow = cols.row_mut(c * TAPS + ky * KERNEL + kx);
                let cs = crow
                    .as_slice_mut()
                    .expect("invariant: column rows are contiguous");
                for b in 0..nb {
                    let src = &xs[b * h * w..(b + 1) * h * w];
                    let dst = &mut cs[b * hs * ws..(b + 1) * hs * ws];
                    for oy in 0..hs {
                        let out = &mut dst[oy * ws..(oy + 1) * ws];
                        if oy < ylo || oy >= yhi {
                            out.fill(0.0);
                            continue;
                        }
                        let iy = 2 * oy + ky - 1;
                        let line = &src[iy * w..(iy + 1) * w];
                        out[..xlo].fill(0.0);
                        out[xhi..].fill(0.0);
                        let src = line[2 * xlo + kx - 1..].iter().step_by(2);
                        for (o, v) in out[xlo..xhi].iter_mut().zip(src) {
                            *o = *v;
                        }
                    }
                }
            }
        }
    }
}

/// Scatter-adds `cols` (`C·16 × [nb·(h/2)·(w/2)]`) into `x` (`C × [nb·H·W]`, big grid `h × w`), which is
/// overwritten (zeroed first): the adjoint of [`im2col`].
pub fn col2im(
    cols: &ArrayView2<'_, f32>,
    nb: usize,
    h: usize,
    w: usize,
    x: &mut ArrayViewMut2<'_, f32>,
) {
    let (hs, ws) = (h / 2, w / 2);
    let channels = x.nrows();
    debug_assert_eq!(x.ncols(), nb * h * w);
    debug_assert_eq!(cols.dim(), (channels * TAPS, nb * hs * ws));
    for c in 0..channels {
        let mut xrow = x.row_mut(c);
        let xs = xrow
            .as_slice_mut()
            .expect("invariant: activation rows are contiguous");
        xs.fill(0.0);
        for ky in 0..KERNEL {
            let (ylo, yhi) = valid_range(ky, hs);
            for kx in 0..KERNEL {
                let (xlo, xhi) = valid_range(kx, ws);
                let crow = cols.row(c * TAPS + ky * KERNEL + kx);
                let cs = crow
                    .as_slice()
                    .expect("invariant: column rows are contiguous");
                for b in 0..nb {
                    let dst = &mut xs[b * h * w..(b + 1) * h * w];
                    let src = &cs[b * hs * ws..(b + 1) * hs * ws];
                    for oy in ylo..yhi {
                        let iy = 2 * oy + ky - 1;
                        let line = &mut dst[iy * w..(iy + 1) * w];
                        let inp = &src[oy * ws..(oy + 1) * ws];
                        let dst = line[2 * xlo + kx - 1..].iter_mut().step_by(2);
                        for (l, v) in dst.zip(&inp[xlo..xhi]) {
                            *l += *v;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// The direct definition of one column-matrix entry.
    fn reference(x: &Array2<f32>, nb: usize, h: usize, w: usize) -> Array2<f32> {
        let (hs, ws) = (h / 2, w / 2);
        let mut cols = Array2::zeros((x.nrows() * TAPS, nb * hs * ws));
        for c in 0..x.nrows() {
            for ky in 0..4 {
                for kx in 0..4 {
                    for b in 0..nb {
                        for oy in 0..hs {
                            for ox in 0..ws {
                                let iy = (2 * oy + ky) as isize - 1;
                                let ix = (2 * ox + kx) as isize - 1;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    cols[[c * 16 + ky * 4 + kx, (b * hs + oy) * ws + ox]] =
                                        x[[c, b * h * w + iy as usize * w + ix as usize]];
                                }
                            }
                        }
                    }
                }
            }
        }
        cols
    }

    fn random(rows: usize, cols: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((rows, cols), |_| rng.random_range(-1.0..1.0))
    }

    #[test]
    fn im2col_matches_the_definition_on_every_grid_size() {
        for (h, w) in [(2, 2), (4, 4), (8, 6), (16, 16)] {
            let (nb, c) = (3, 2);
            let x = random(c, nb * h * w, 1);
            let mut cols = Array2::from_elem((c * 16, nb * h * w / 4), f32::NAN);
            im2col(&x.view(), nb, h, w, &mut cols.view_mut());
            assert_eq!(cols, reference(&x, nb, h, w), "grid {h}x{w}");
        }
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        // <im2col(x), y> == <x, col2im(y)> for random x, y.
        for (h, w) in [(2, 2), (8, 8), (6, 4)] {
            let (nb, c) = (2, 3);
            let x = random(c, nb * h * w, 2);
            let y = random(c * 16, nb * h * w / 4, 3);
            let mut cols = Array2::zeros(y.dim());
            im2col(&x.view(), nb, h, w, &mut cols.view_mut());
            let mut back = Array2::from_elem(x.dim(), f32::NAN);
            col2im(&y.view(), nb, h, w, &mut back.view_mut());
            let lhs: f64 = cols.iter().zip(&y).map(|(a, b)| f64::from(a * b)).sum();
            let rhs: f64 = x.iter().zip(&back).map(|(a, b)| f64::from(a * b)).sum();
            assert!((lhs - rhs).abs() < 1e-4, "grid {h}x{w}: {lhs} vs {rhs}");
        }
    }
}
