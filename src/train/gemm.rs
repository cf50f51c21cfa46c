//! train: the two f32 matrix products the convolutions are made of, specialised to their shapes and picked at
//! run time for the CPU (AVX-512, AVX2 + FMA, or portable code). Reads row-major ndarray views whose rows are
//! contiguous, writes (or adds to) a row-major output view.
//!
//! - [`gemm_nn`]: `C (+)= A · B` where `A` (`M × K`, any strides) is small — a weight matrix or its transpose —
//!   and `B` (`K × N`) is a slab of activations or columns that sits in L2. `A` is packed into panels of
//!   [`MR`] rows; `B` is read in place, row by row, [`NR`] columns at a time, so the large operand is never
//!   copied (matrixmultiply packs it, which cost more than the multiply itself for these shapes).
//!   The inner dimension is walked in blocks of [`KC`] so that the `KC × NR` strip of `B` stays in L1 while
//!   every panel of `A` passes over it.
//! - [`gemm_nt`]: `C (+)= A · Bᵀ` where `A` (`M × P`) and `B` (`N × P`) are both long along `P` (the pixels of a
//!   slab): a weight gradient. Each output is a dot product of two contiguous rows, accumulated in vector lanes
//!   and summed in a fixed order at the end. [`NtLanes`] keeps those lanes across calls, so a gradient summed
//!   over many slabs is reduced once instead of once per slab.
//!
//! Every output element is summed in an order fixed by the shapes alone, so results do not depend on threads.
//! The three code paths (AVX-512, AVX2, portable) run the same source; only the instruction set differs.
#![expect(
    unsafe_code,
    reason = "runtime-dispatched #[target_feature] kernels and raw-pointer access to ndarray views whose \
              extents are checked once per call instead of once per load"
)]

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView2, ArrayViewMut2};

/// Inner-dimension block of [`gemm_nn`]: `KC` rows of a `B` strip stay in L1 across the panels of `A`.
pub(crate) const KC: usize = 128;

#[derive(Clone, Copy, PartialEq, Eq)]
enum Isa {
    Avx512,
    Avx2,
    Portable,
}

fn isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Isa::Avx2;
        }
    }
    Isa::Portable
}

/// f32 lanes of one accumulator vector of the instruction set in use (1 for the portable path).
fn lane_width() -> usize {
    match isa() {
        Isa::Avx512 => 16,
        Isa::Avx2 => 8,
        Isa::Portable => 1,
    }
}

/// Raw description of a row-major matrix with unit column stride.
#[derive(Clone, Copy)]
struct Raw {
    ptr: *const f32,
    rows: usize,
    cols: usize,
    ld: usize,
}

fn raw(a: &ArrayView2<'_, f32>) -> Raw {
    let (rows, cols) = a.dim();
    let strides = a.strides();
    assert!(
        cols <= 1 || strides[1] == 1,
        "invariant: gemm operands have contiguous rows"
    );
    let ld = if rows <= 1 {
        cols
    } else {
        usize::try_from(strides[0]).expect("invariant: positive row stride")
    };
    Raw {
        ptr: a.as_ptr(),
        rows,
        cols,
        ld,
    }
}

/// The output: base pointer and row stride.
#[derive(Clone, Copy)]
struct Out {
    ptr: *mut f32,
    ld: usize,
}

fn out(c: &mut ArrayViewMut2<'_, f32>) -> Out {
    let (rows, cols) = c.dim();
    assert!(
        cols <= 1 || c.strides()[1] == 1,
        "invariant: gemm output has contiguous rows"
    );
    let ld = if rows <= 1 {
        cols
    } else {
        usize::try_from(c.strides()[0]).expect("invariant: positive row stride")
    };
    Out {
        ptr: c.as_mut_ptr(),
        ld,
    }
}

/// `c = a · b` (`accumulate` false) or `c += a · b`. `a` is `M × K` with any strides, `b` is `K × N` and `c` is
/// `M × N`, both with contiguous rows.
pub(crate) fn gemm_nn(
    a: &ArrayView2<'_, f32>,
    b: &ArrayView2<'_, f32>,
    c: &mut ArrayViewMut2<'_, f32>,
    accumulate: bool,
) {
    let (m, k) = a.dim();
    let (k2, n) = b.dim();
    assert_eq!(k, k2, "inner dimensions");
    assert_eq!(c.dim(), (m, n), "output shape");
    if m == 0 || n == 0 {
        return;
    }
    match isa() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX-512F (checked by `isa`); shapes were checked above.
        Isa::Avx512 if k > 0 => unsafe { avx512::nn(a, raw(b), out(c), accumulate) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX2 and FMA (checked by `isa`); shapes were checked above.
        Isa::Avx2 if k > 0 => unsafe { avx2::nn(a, raw(b), out(c), accumulate) },
        _ => general_mat_mul(1.0, a, b, if accumulate { 1.0 } else { 0.0 }, c),
    }
}

/// `c = a · bᵀ` (`accumulate` false) or `c += a · bᵀ`. `a` is `M × P`, `b` is `N × P` and `c` is `M × N`, all
/// with contiguous rows.
pub(crate) fn gemm_nt(
    a: &ArrayView2<'_, f32>,
    b: &ArrayView2<'_, f32>,
    c: &mut ArrayViewMut2<'_, f32>,
    accumulate: bool,
) {
    let (m, p) = a.dim();
    let (n, p2) = b.dim();
    assert_eq!(p, p2, "inner dimensions");
    assert_eq!(c.dim(), (m, n), "output shape");
    if m == 0 || n == 0 {
        return;
    }
    let short = p > 0 && p <= NT_TRANSPOSE_MAX_P && m >= NT_TRANSPOSE_MIN_M;
    match isa() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX-512F; shapes were checked above; `bt` is the p × n transpose of b.
        Isa::Avx512 if short => unsafe {
            let bt = transpose(raw(b));
            avx512::nn(
                a,
                Raw {
                    ptr: bt.as_ptr(),
                    rows: p,
                    cols: n,
                    ld: n,
                },
                out(c),
                accumulate,
            );
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, AVX2 and FMA.
        Isa::Avx2 if short => unsafe {
            let bt = transpose(raw(b));
            avx2::nn(
                a,
                Raw {
                    ptr: bt.as_ptr(),
                    rows: p,
                    cols: n,
                    ld: n,
                },
                out(c),
                accumulate,
            );
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX-512F; shapes were checked above.
        Isa::Avx512 => unsafe { avx512::nt(raw(a), raw(b), out(c), accumulate) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU supports AVX2 and FMA; shapes were checked above.
        Isa::Avx2 => unsafe { avx2::nt(raw(a), raw(b), out(c), accumulate) },
        _ => general_mat_mul(1.0, a, &b.t(), if accumulate { 1.0 } else { 0.0 }, c),
    }
}

/// Longest inner dimension for which [`gemm_nt`] transposes `B` and runs the [`gemm_nn`] kernel instead of
/// dot products: for short rows the final sum of each dot product's vector lanes costs more than its
/// multiply-adds, while the transpose costs one copy of `B`, small next to `M` passes over it.
const NT_TRANSPOSE_MAX_P: usize = 512;
/// Fewest rows of `A` for which that copy of `B` pays off.
const NT_TRANSPOSE_MIN_M: usize = 16;

/// The `cols × rows` transpose of `b`, row-major, in blocks of 16 rows of `b`.
fn transpose(b: Raw) -> Vec<f32> {
    let (n, p) = (b.rows, b.cols);
    let mut t = vec![0.0f32; n * p];
    for i0 in (0..n).step_by(16) {
        let rows = 16.min(n - i0);
        // SAFETY: rows i0..i0 + rows < n of b, p columns each.
        let src: [&[f32]; 16] = std::array::from_fn(|r| unsafe {
            std::slice::from_raw_parts(b.ptr.add((i0 + r.min(rows - 1)) * b.ld), p)
        });
        for q in 0..p {
            for (d, row) in t[q * n + i0..q * n + i0 + rows].iter_mut().zip(&src) {
                *d = row[q];
            }
        }
    }
    t
}

/// `Σ A·Bᵀ` over several calls of [`Self::add`] (`A` is `M × P`, `B` is `N × P`, `P` may differ per call),
/// kept in the kernels' vector lanes (`M × N ×` lane width floats) and reduced to `M × N` once by
/// [`Self::finish`]. The sums are made in an order fixed by the shapes of the calls alone.
#[derive(Debug, Clone, Default)]
pub(crate) struct NtLanes {
    m: usize,
    n: usize,
    lanes: Vec<f32>,
    fresh: bool,
}

impl NtLanes {
    /// Starts a new sum of `m × n` outputs (keeps the allocation).
    pub(crate) fn reset(&mut self, m: usize, n: usize) {
        self.m = m;
        self.n = n;
        self.lanes.resize(m * n * lane_width(), 0.0);
        self.fresh = true;
    }

    /// Adds `a · bᵀ`; `a` is `M × P`, `b` is `N × P`, both with contiguous rows.
    pub(crate) fn add(&mut self, a: &ArrayView2<'_, f32>, b: &ArrayView2<'_, f32>) {
        assert_eq!(a.nrows(), self.m, "rows of a");
        assert_eq!(b.nrows(), self.n, "rows of b");
        assert_eq!(a.ncols(), b.ncols(), "inner dimensions");
        if self.m == 0 || self.n == 0 {
            return;
        }
        let fresh = self.fresh;
        self.fresh = false;
        match isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU supports AVX-512F; shapes were checked above and `lanes` holds m·n·16 floats.
            Isa::Avx512 => unsafe {
                avx512::nt_lanes(raw(a), raw(b), self.lanes.as_mut_ptr(), fresh);
            },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU supports AVX2 and FMA; as above with 8 lanes.
            Isa::Avx2 => unsafe { avx2::nt_lanes(raw(a), raw(b), self.lanes.as_mut_ptr(), fresh) },
            _ => {
                let mut c = ArrayViewMut2::from_shape((self.m, self.n), &mut self.lanes[..])
                    .expect("invariant: one lane per output");
                general_mat_mul(1.0, a, &b.t(), if fresh { 0.0 } else { 1.0 }, &mut c);
            }
        }
    }

    /// `c = Σ` (`accumulate` false) or `c += Σ`: each output's lanes summed pairwise in a fixed order.
    pub fn finish(&self, c: &mut ArrayViewMut2<'_, f32>, accumulate: bool) {
        assert_eq!(c.dim(), (self.m, self.n), "output shape");
        let w = lane_width();
        for ((i, j), o) in c.indexed_iter_mut() {
            let s = if self.fresh {
                0.0
            } else {
                let mut l = [0.0f32; 16];
                let start = (i * self.n + j) * w;
                l[..w].copy_from_slice(&self.lanes[start..start + w]);
                let mut half = w / 2;
                while half > 0 {
                    for q in 0..half {
                        l[q] += l[q + half];
                    }
                    half /= 2;
                }
                l[0]
            };
            *o = if accumulate { *o + s } else { s };
        }
    }
}

/// One instruction set's kernels: `$w` lanes per vector; [`gemm_nn`] tiles are `$mr` rows × `$nv` vectors,
/// [`gemm_nt`] tiles `$tm` × `$tn` dot products.
macro_rules! kernels {
    ($name:ident, $feat:literal, $v:ty, $w:literal, $mr:literal, $nv:literal, $tm:literal, $tn:literal,
     $zero:ident, $set1:ident, $load:ident, $store:ident, $fmadd:ident, $addv:ident) => {
        #[cfg(target_arch = "x86_64")]
        mod $name {
            use std::arch::x86_64::*;

            use ndarray::ArrayView2;

            use super::{KC, Out, Raw};

            const MR: usize = $mr;
            const NR: usize = $nv * $w;

            /// # Safety
            /// The CPU has the module's features; `b` is `a.ncols() × n` and `c` is `a.nrows() × n` (n ≥ 1) with
            /// valid pointers and row strides; `a.ncols() ≥ 1`.
            #[target_feature(enable = $feat)]
            pub(super) unsafe fn nn(a: &ArrayView2<'_, f32>, b: Raw, c: Out, accumulate: bool) {
                let (m, k) = a.dim();
                let n = b.cols;
                // A in panels of MR rows, k-major, zero-padded: apack[panel][p][i] = a[panel·MR + i, p].
                let panels = m.div_ceil(MR);
                let mut apack = vec![0.0f32; panels * k * MR];
                for (panel, dst) in apack.chunks_exact_mut(k * MR).enumerate() {
                    for i in 0..MR.min(m - panel * MR) {
                        for (p, &v) in a.row(panel * MR + i).iter().enumerate() {
                            dst[p * MR + i] = v;
                        }
                    }
                }
                let mut tail = vec![0.0f32; if n % NR == 0 { 0 } else { k * NR }];
                let mut buf = [0.0f32; MR * NR];
                for n0 in (0..n).step_by(NR) {
                    let width = NR.min(n - n0);
                    // A full tile reads B in place; the last, narrower one a zero-padded copy.
                    let (bptr, bld) = if width == NR {
                        // SAFETY: n0 < n, inside row 0 of b.
                        (unsafe { b.ptr.add(n0) }, b.ld)
                    } else {
                        for p in 0..k {
                            // SAFETY: row p < k, columns n0..n0 + width ≤ n of b.
                            let src = unsafe {
                                std::slice::from_raw_parts(b.ptr.add(p * b.ld + n0), width)
                            };
                            tail[p * NR..p * NR + width].copy_from_slice(src);
                        }
                        (tail.as_ptr(), NR)
                    };
                    for k0 in (0..k).step_by(KC) {
                        let kl = KC.min(k - k0);
                        let add = accumulate || k0 > 0;
                        // SAFETY: k0 < k rows of the strip.
                        let bptr = unsafe { bptr.add(k0 * bld) };
                        for (panel, ap) in apack.chunks_exact(k * MR).enumerate() {
                            let mut acc: [[$v; $nv]; MR] = [[$zero(); $nv]; MR];
                            // SAFETY: k0·MR < k·MR = ap.len().
                            let apt = unsafe { ap.as_ptr().add(k0 * MR) };
                            for p in 0..kl {
                                // SAFETY: row p < k; the NR columns lie inside b (full tile) or `tail`.
                                let bv: [$v; $nv] = std::array::from_fn(|v| unsafe {
                                    $load(bptr.add(p * bld + v * $w))
                                });
                                for i in 0..MR {
                                    // SAFETY: p·MR + i < k·MR = ap.len().
                                    let av = $set1(unsafe { *apt.add(p * MR + i) });
                                    for v in 0..$nv {
                                        acc[i][v] = $fmadd(av, bv[v], acc[i][v]);
                                    }
                                }
                            }
                            let rows = MR.min(m - panel * MR);
                            if width == NR {
                                // A full-width tile goes straight from the registers to C.
                                for i in 0..MR {
                                    if i < rows {
                                        for v in 0..$nv {
                                            // SAFETY: row panel·MR + i < m, columns n0 + v·lanes.. inside c.
                                            unsafe {
                                                let o = c
                                                    .ptr
                                                    .add((panel * MR + i) * c.ld + n0 + v * $w);
                                                let r = if add {
                                                    $addv($load(o), acc[i][v])
                                                } else {
                                                    acc[i][v]
                                                };
                                                $store(o, r);
                                            }
                                        }
                                    }
                                }
                                continue;
                            }
                            // Spill the whole tile with constant indices, so the accumulators stay in registers.
                            for i in 0..MR {
                                for v in 0..$nv {
                                    // SAFETY: `buf` holds MR·NR floats.
                                    unsafe {
                                        $store(buf.as_mut_ptr().add(i * NR + v * $w), acc[i][v])
                                    };
                                }
                            }
                            for i in 0..rows {
                                let row = &buf[i * NR..(i + 1) * NR];
                                // SAFETY: row panel·MR + i < m, columns n0..n0 + width ≤ n of c.
                                let dst = unsafe {
                                    std::slice::from_raw_parts_mut(
                                        c.ptr.add((panel * MR + i) * c.ld + n0),
                                        width,
                                    )
                                };
                                if add {
                                    for (o, v) in dst.iter_mut().zip(row) {
                                        *o += v;
                                    }
                                } else {
                                    dst.copy_from_slice(&row[..width]);
                                }
                            }
                        }
                    }
                }
            }

            /// # Safety
            /// The CPU has the module's features; `a` is `m × p` and `b` is `n × p` (m, n ≥ 1) with valid
            /// pointers and row strides; `lanes` points to m·n·lanes floats (read unless `fresh`).
            #[target_feature(enable = $feat)]
            pub(super) unsafe fn nt_lanes(a: Raw, b: Raw, lanes: *mut f32, fresh: bool) {
                let (m, n, p) = (a.rows, b.rows, a.cols);
                let full = p - p % $w;
                for i0 in (0..m).step_by($tm) {
                    let mi = ($tm).min(m - i0);
                    for j0 in (0..n).step_by($tn) {
                        let nj = ($tn).min(n - j0);
                        // Rows past the edge repeat the last valid one; their sums are not stored.
                        // SAFETY: row indices are clamped below m and n.
                        let arows: [*const f32; $tm] = std::array::from_fn(|i| unsafe {
                            a.ptr.add((i0 + i.min(mi - 1)) * a.ld)
                        });
                        // SAFETY: as above.
                        let brows: [*const f32; $tn] = std::array::from_fn(|j| unsafe {
                            b.ptr.add((j0 + j.min(nj - 1)) * b.ld)
                        });
                        let slot = |i: usize, j: usize| {
                            ((i0 + i.min(mi - 1)) * n + j0 + j.min(nj - 1)) * $w
                        };
                        let mut acc: [[$v; $tn]; $tm] = if fresh {
                            [[$zero(); $tn]; $tm]
                        } else {
                            // SAFETY: slots are inside the m·n·lanes buffer.
                            std::array::from_fn(|i| {
                                std::array::from_fn(|j| unsafe { $load(lanes.add(slot(i, j))) })
                            })
                        };
                        for q in (0..full).step_by($w) {
                            // SAFETY: q + lanes ≤ full ≤ p, the row length.
                            let av: [$v; $tm] =
                                std::array::from_fn(|i| unsafe { $load(arows[i].add(q)) });
                            for j in 0..$tn {
                                // SAFETY: as above.
                                let bv = unsafe { $load(brows[j].add(q)) };
                                for i in 0..$tm {
                                    acc[i][j] = $fmadd(av[i], bv, acc[i][j]);
                                }
                            }
                        }
                        for i in 0..mi {
                            for j in 0..nj {
                                // SAFETY: as above.
                                unsafe { $store(lanes.add(slot(i, j)), acc[i][j]) };
                                // The last p mod lanes columns go to lanes 0.. of the same slot.
                                for q in full..p {
                                    // SAFETY: q < p, rows below m and n; q − full < lanes.
                                    unsafe {
                                        let l = lanes.add(slot(i, j) + q - full);
                                        *l = (*arows[i].add(q)).mul_add(*brows[j].add(q), *l);
                                    }
                                }
                            }
                        }
                    }
                }
            }

            /// # Safety
            /// The CPU has the module's features; `a` is `m × p`, `b` is `n × p` and `c` is `m × n` (m, n ≥ 1)
            /// with valid pointers and row strides.
            #[target_feature(enable = $feat)]
            pub(super) unsafe fn nt(a: Raw, b: Raw, c: Out, accumulate: bool) {
                let (m, n, p) = (a.rows, b.rows, a.cols);
                let full = p - p % $w;
                let mut lanes = [0.0f32; $tm * $tn * $w];
                for i0 in (0..m).step_by($tm) {
                    let mi = ($tm).min(m - i0);
                    for j0 in (0..n).step_by($tn) {
                        let nj = ($tn).min(n - j0);
                        // Rows past the edge repeat the last valid one; their sums are dropped.
                        // SAFETY: row indices are clamped below m and n.
                        let arows: [*const f32; $tm] = std::array::from_fn(|i| unsafe {
                            a.ptr.add((i0 + i.min(mi - 1)) * a.ld)
                        });
                        // SAFETY: as above.
                        let brows: [*const f32; $tn] = std::array::from_fn(|j| unsafe {
                            b.ptr.add((j0 + j.min(nj - 1)) * b.ld)
                        });
                        let mut acc: [[$v; $tn]; $tm] = [[$zero(); $tn]; $tm];
                        for q in (0..full).step_by($w) {
                            // SAFETY: q + lanes ≤ full ≤ p, the row length.
                            let av: [$v; $tm] =
                                std::array::from_fn(|i| unsafe { $load(arows[i].add(q)) });
                            for j in 0..$tn {
                                // SAFETY: as above.
                                let bv = unsafe { $load(brows[j].add(q)) };
                                for i in 0..$tm {
                                    acc[i][j] = $fmadd(av[i], bv, acc[i][j]);
                                }
                            }
                        }
                        for i in 0..$tm {
                            for j in 0..$tn {
                                // SAFETY: `lanes` holds $tm·$tn vectors.
                                unsafe {
                                    $store(lanes.as_mut_ptr().add((i * $tn + j) * $w), acc[i][j])
                                };
                            }
                        }
                        for i in 0..mi {
                            for j in 0..nj {
                                let lanes = &mut lanes[(i * $tn + j) * $w..(i * $tn + j + 1) * $w];
                                let mut half = $w / 2;
                                while half > 0 {
                                    for l in 0..half {
                                        lanes[l] += lanes[l + half];
                                    }
                                    half /= 2;
                                }
                                let mut s = lanes[0];
                                for q in full..p {
                                    // SAFETY: q < p, in rows below m and n.
                                    s = unsafe { *arows[i].add(q) }
                                        .mul_add(unsafe { *brows[j].add(q) }, s);
                                }
                                // SAFETY: (i0 + i, j0 + j) is inside c.
                                let o = unsafe { &mut *c.ptr.add((i0 + i) * c.ld + j0 + j) };
                                *o = if accumulate { *o + s } else { s };
                            }
                        }
                    }
                }
            }
        }
    };
}

kernels!(
    avx512,
    "avx512f,fma",
    __m512,
    16,
    8,
    3,
    4,
    6,
    _mm512_setzero_ps,
    _mm512_set1_ps,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_fmadd_ps,
    _mm512_add_ps
);
kernels!(
    avx2,
    "avx2,fma",
    __m256,
    8,
    4,
    3,
    3,
    4,
    _mm256_setzero_ps,
    _mm256_set1_ps,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_fmadd_ps,
    _mm256_add_ps
);

#[cfg(test)]
mod tests {
    use ndarray::{Array2, s};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn random(rows: usize, cols: usize, seed: u64) -> Array2<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Array2::from_shape_fn((rows, cols), |_| rng.random_range(-1.0..1.0))
    }

    fn close(a: &Array2<f32>, b: &Array2<f32>, what: &str) {
        assert_eq!(a.dim(), b.dim());
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
                "{what}: {x} vs {y}"
            );
        }
    }

    #[test]
    fn gemm_nn_matches_ndarray_on_ragged_shapes_and_strided_views() {
        for &(m, k, n) in &[
            (1, 1, 1),
            (8, 16, 32),
            (13, 7, 45),
            (16, 48, 100),
            (3, 130, 33),
            (17, 300, 70),
        ] {
            let a = random(m, k, 1);
            let b = random(k, n + 5, 2);
            let bv = b.slice(s![.., 2..2 + n]);
            let mut c = random(m, n + 3, 3);
            let expect_add = &c.slice(s![.., 1..1 + n]) + &a.dot(&bv);
            gemm_nn(&a.view(), &bv, &mut c.slice_mut(s![.., 1..1 + n]), true);
            close(&c.slice(s![.., 1..1 + n]).to_owned(), &expect_add, "nn +=");
            // A transposed view (column-major A) and overwrite.
            let at = random(k, m, 4);
            let mut c2 = Array2::from_elem((m, n), f32::NAN);
            gemm_nn(&at.t(), &bv, &mut c2.view_mut(), false);
            close(&c2, &at.t().dot(&bv), "nn = Aᵀ");
        }
    }

    #[test]
    fn gemm_nt_matches_ndarray_on_ragged_shapes() {
        for &(m, n, p) in &[
            (1, 1, 1),
            (4, 6, 16),
            (5, 7, 33),
            (16, 48, 256),
            (9, 3, 15),
            (20, 50, 600),
            (33, 70, 3),
        ] {
            let a = random(m, p, 5);
            let b = random(n, p + 4, 6);
            let bv = b.slice(s![.., 4..]);
            let mut c = random(m, n, 7);
            let expect = &c + &a.dot(&bv.t());
            gemm_nt(&a.view(), &bv, &mut c.view_mut(), true);
            close(&c, &expect, "nt +=");
            let mut c2 = Array2::from_elem((m, n), f32::NAN);
            gemm_nt(&a.view(), &bv, &mut c2.view_mut(), false);
            close(&c2, &a.dot(&bv.t()), "nt =");
        }
    }

    #[test]
    fn nt_lanes_sums_calls_of_different_lengths() {
        for &(m, n) in &[(1, 1), (4, 6), (5, 7), (9, 13)] {
            let (a, b) = (random(m, 90, 8), random(n, 90, 9));
            let mut lanes = NtLanes::default();
            lanes.reset(m, n);
            let mut c = Array2::from_elem((m, n), f32::NAN);
            lanes.finish(&mut c.view_mut(), false);
            assert!(c.iter().all(|&v| v == 0.0), "an empty sum is zero");
            for (lo, hi) in [(0, 33), (33, 49), (49, 49), (49, 90)] {
                lanes.add(&a.slice(s![.., lo..hi]), &b.slice(s![.., lo..hi]));
            }
            let mut c = random(m, n, 10);
            let expect = &c + &a.dot(&b.t());
            lanes.finish(&mut c.view_mut(), true);
            close(&c, &expect, "lanes +=");
        }
    }
}
