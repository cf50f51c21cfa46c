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
pub(crate) const KERNEL: usize = 4;
/// Kernel taps per channel (rows of the column matrix per channel).
pub const TAPS: usize = KERNEL * KERNEL;

/// The four phase planes of `nb` big-grid images (`nb × h × w`): plane `py·2 + px` holds the pixels at even
/// (0) or odd (1) rows `py` and columns `px`, as `nb × (h/2) × (w/2)`. Tap (ky, kx) of small-grid pixel j
/// is then pixel `j + dy·(w/2) + dx` of one plane (see [`tap`]), so every column-matrix row is one shifted
/// copy of a plane, and its adjoint one shifted add.
fn split_planes(src: &[f32], nb: usize, h: usize, w: usize, planes: &mut [f32]) {
    let (hs, ws) = (h / 2, w / 2);
    let n = nb * hs * ws;
    let (top, bottom) = planes.split_at_mut(2 * n);
    let (p00, p01) = top.split_at_mut(n);
    let (p10, p11) = bottom.split_at_mut(n);
    for (l, line) in src.chunks_exact(w).enumerate() {
        let (b, iy) = (l / h, l % h);
        let at = (b * hs + iy / 2) * ws;
        let (even, odd) = if iy % 2 == 0 {
            (&mut p00[at..at + ws], &mut p01[at..at + ws])
        } else {
            (&mut p10[at..at + ws], &mut p11[at..at + ws])
        };
        for ((pair, e), o) in line.chunks_exact(2).zip(even).zip(odd) {
            *e = pair[0];
            *o = pair[1];
        }
    }
}

/// The inverse of [`split_planes`]: interleaves the four planes back into `nb` big-grid images.
fn merge_planes(planes: &[f32], nb: usize, h: usize, w: usize, dst: &mut [f32]) {
    let (hs, ws) = (h / 2, w / 2);
    let n = nb * hs * ws;
    for (l, line) in dst.chunks_exact_mut(w).enumerate() {
        let (b, iy) = (l / h, l % h);
        let at = (b * hs + iy / 2) * ws + (iy % 2) * 2 * n;
        let (even, odd) = (&planes[at..at + ws], &planes[at + n..at + n + ws]);
        for ((pair, e), o) in line.chunks_exact_mut(2).zip(even).zip(odd) {
            pair[0] = *e;
            pair[1] = *o;
        }
    }
}

/// For kernel tap `k` (0..4) along one axis: the phase (0 even, 1 odd) and the shift (−1, 0, +1) of the plane
/// pixel it reads: big-grid `2·o − 1 + k` is phase-`(k + 1) mod 2` pixel `o − 1`, `o`, `o` or `o + 1`.
fn tap(k: usize) -> (usize, isize) {
    [(1, -1), (0, 0), (1, 0), (0, 1)][k]
}

/// Zeroes the entries of one column-matrix row (`nb × hs × ws`) whose tap falls in the padding: the first or
/// last column of every line for a shift `dx` of −1 or +1, the first or last line of every sample for `dy`.
fn zero_padding(row: &mut [f32], hs: usize, ws: usize, dy: isize, dx: isize) {
    if dx != 0 {
        let col = if dx < 0 { 0 } else { ws - 1 };
        for line in row.chunks_exact_mut(ws) {
            line[col] = 0.0;
        }
    }
    if dy != 0 {
        let at = if dy < 0 { 0 } else { (hs - 1) * ws };
        for sample in row.chunks_exact_mut(hs * ws) {
            sample[at..at + ws].fill(0.0);
        }
    }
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
    assert_eq!(x.ncols(), nb * h * w);
    assert_eq!(cols.dim(), (channels * TAPS, nb * hs * ws));
    let n = nb * hs * ws;
    let mut planes = vec![0.0f32; 4 * n];
    for c in 0..channels {
        let xrow = x.row(c);
        let xs = xrow
            .as_slice()
            .expect("invariant: activation rows are contiguous");
        split_planes(xs, nb, h, w, &mut planes);
        for ky in 0..KERNEL {
            let (py, dy) = tap(ky);
            for kx in 0..KERNEL {
                let (px, dx) = tap(kx);
                let plane = &planes[(py * 2 + px) * n..(py * 2 + px + 1) * n];
                let mut crow = cols.row_mut(c * TAPS + ky * KERNEL + kx);
                let out = crow
                    .as_slice_mut()
                    .expect("invariant: column rows are contiguous");
                // out[j] = plane[j + d]; what falls outside the plane is padding, zeroed below.
                let d = dy * ws as isize + dx;
                let s = d.unsigned_abs().min(n);
                if d >= 0 {
                    out[..n - s].copy_from_slice(&plane[s..]);
                    out[n - s..].fill(0.0);
                } else {
                    out[s..].copy_from_slice(&plane[..n - s]);
                    out[..s].fill(0.0);
                }
                zero_padding(out, hs, ws, dy, dx);
            }
        }
    }
}

/// Scatter-adds `cols` (`C·16 × [nb·(h/2)·(w/2)]`) into `x` (`C × [nb·H·W]`, big grid `h × w`), which is
/// overwritten: the adjoint of [`im2col`]. `cols` is scratch: its entries that fall in the padding are
/// zeroed. Every big-grid value receives its taps in the order ky, then kx.
pub(crate) fn col2im(
    cols: &mut ArrayViewMut2<'_, f32>,
    nb: usize,
    h: usize,
    w: usize,
    x: &mut ArrayViewMut2<'_, f32>,
) {
    let (hs, ws) = (h / 2, w / 2);
    let channels = x.nrows();
    assert_eq!(x.ncols(), nb * h * w);
    assert_eq!(cols.dim(), (channels * TAPS, nb * hs * ws));
    let n = nb * hs * ws;
    let mut planes = vec![0.0f32; 4 * n];
    for c in 0..channels {
        planes.fill(0.0);
        for ky in 0..KERNEL {
            let (py, dy) = tap(ky);
            for kx in 0..KERNEL {
                let (px, dx) = tap(kx);
                let plane = &mut planes[(py * 2 + px) * n..(py * 2 + px + 1) * n];
                let mut crow = cols.row_mut(c * TAPS + ky * KERNEL + kx);
                let inp = crow
                    .as_slice_mut()
                    .expect("invariant: column rows are contiguous");
                zero_padding(inp, hs, ws, dy, dx);
                // plane[j + d] += inp[j] for every j whose target lies in the plane (the others are padding).
                let d = dy * ws as isize + dx;
                let s = d.unsigned_abs().min(n);
                let (dst, src) = if d >= 0 {
                    (&mut plane[s..], &inp[..n - s])
                } else {
                    (&mut plane[..n - s], &inp[s..])
                };
                for (p, v) in dst.iter_mut().zip(src) {
                    *p += *v;
                }
            }
        }
        let mut xrow = x.row_mut(c);
        let xs = xrow
            .as_slice_mut()
            .expect("invariant: activation rows are contiguous");
        merge_planes(&planes, nb, h, w, xs);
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
            col2im(&mut y.clone().view_mut(), nb, h, w, &mut back.view_mut());
            let lhs: f64 = cols.iter().zip(&y).map(|(a, b)| f64::from(a * b)).sum();
            let rhs: f64 = x.iter().zip(&back).map(|(a, b)| f64::from(a * b)).sum();
            assert!((lhs - rhs).abs() < 1e-4, "grid {h}x{w}: {lhs} vs {rhs}");
        }
    }
}
