//! train: 4×4 stride-2 convolution and transposed convolution as im2col + GEMM ([`super::gemm`]), parallel over fixed blocks of samples on the caller's rayon pool. Reads and writes channel-major
//! activations `C × [B·H·W]`; accumulates weight gradients.
//!
//! The batch is cut into at most [`MAX_TASKS`] blocks whose number depends only on the batch and the layer (never
//! on the thread count), and per-block weight gradients are summed in block order, so results are bit-identical
//! whatever `--jobs` is. Inside a block, samples go through the GEMM a few at a time so that the column matrix
//! stays in cache; column buffers and per-block gradients live in the layer and are reused every step.

use ndarray::{Array2, ArrayView2, ArrayViewMut2, Axis, s};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::gemm::{NtLanes, gemm_nn, gemm_nt};
use super::im2col::{TAPS, col2im, im2col};
use super::param::Param;

/// Most blocks a batch is cut into.
pub(crate) const MAX_TASKS: usize = 8;
/// Fewest small-grid columns per block worth a task of its own.
const MIN_TASK_COLS: usize = 256;
/// Floats of one column-matrix slab (1 MiB): samples are fed to the GEMM in slabs of about this size.
const SLAB_FLOATS: usize = 1 << 18;

/// Per-block scratch: the column slab and this block's share of the weight (and bias) gradient, with the
/// vector lanes it is summed in when the block takes more than one slab.
#[derive(Debug, Clone)]
struct Block {
    cols: Vec<f32>,
    dw: Array2<f32>,
    db: Vec<f32>,
    lanes: NtLanes,
}

/// `dw (+)= a · bᵀ` for slab `s0` of a block of `count` samples taken `slab` at a time: a single slab goes
/// straight to `dw`; several are summed in `lanes` and reduced into `dw` after the last one.
fn add_dw(
    dw: &mut Array2<f32>,
    lanes: &mut NtLanes,
    a: &ArrayView2<'_, f32>,
    b: &ArrayView2<'_, f32>,
    (s0, slab, count): (usize, usize, usize),
) {
    if count <= slab {
        gemm_nt(a, b, &mut dw.view_mut(), false);
        return;
    }
    if s0 == 0 {
        let (m, n) = dw.dim();
        lanes.reset(m, n);
    }
    lanes.add(a, b);
    if s0 + slab >= count {
        lanes.finish(&mut dw.view_mut(), false);
    }
}

/// How a batch of `batch` samples with `small_hw` small-grid pixels each is cut: (samples per block, blocks).
fn blocks(batch: usize, small_hw: usize) -> (usize, usize) {
    let tasks = (batch * small_hw / MIN_TASK_COLS).clamp(1, MAX_TASKS.min(batch));
    let per = batch.div_ceil(tasks);
    (per, batch.div_ceil(per))
}

/// Samples per GEMM slab for a column matrix of `rows` rows.
fn slab_samples(rows: usize, small_hw: usize) -> usize {
    (SLAB_FLOATS / (rows * small_hw)).max(1)
}

fn ensure_blocks(scratch: &mut Vec<Block>, n: usize, cols: usize, dw: (usize, usize), db: usize) {
    if scratch.len() != n
        || scratch
            .first()
            .is_some_and(|b| b.cols.len() != cols || b.dw.dim() != dw)
    {
        *scratch = vec![
            Block {
                cols: vec![0.0; cols],
                dw: Array2::zeros(dw),
                db: vec![0.0; db],
                lanes: NtLanes::default(),
            };
            n
        ];
    }
}

/// Sums the blocks' weight gradients into `grad` in block order.
fn reduce_dw(scratch: &[Block], blocks: usize, grad: &mut Array2<f32>) {
    grad.fill(0.0);
    for b in &scratch[..blocks] {
        *grad += &b.dw;
    }
}

/// `Conv2d(cin, cout, 4, stride 2, padding 1, bias = False)` from an `h × w` grid to `h/2 × w/2`.
/// The weight is `[cout, cin, 4, 4]`, multiplied as a `cout × cin·16` matrix.
#[derive(Debug, Clone)]
pub struct Conv2d {
    pub cin: usize,
    pub cout: usize,
    /// Input grid (the output is half of it each way).
    pub h: usize,
    pub w: usize,
    pub weight: Param,
    scratch: Vec<Block>,
}

impl Conv2d {
    #[must_use]
    pub fn new(cin: usize, cout: usize, h: usize, w: usize, rng: &mut ChaCha8Rng) -> Self {
        let weight = Param::uniform(
            "weight",
            vec![cout, cin, 4, 4],
            cout,
            cin * TAPS,
            cin * TAPS,
            rng,
        );
        Conv2d {
            cin,
            cout,
            h,
            w,
            weight,
            scratch: Vec::new(),
        }
    }

    fn small_hw(&self) -> usize {
        (self.h / 2) * (self.w / 2)
    }

    fn prepare(&mut self, batch: usize) -> (usize, usize, usize) {
        let (per, n) = blocks(batch, self.small_hw());
        let slab = slab_samples(self.cin * TAPS, self.small_hw()).min(per);
        let cols = self.cin * TAPS * slab * self.small_hw();
        ensure_blocks(&mut self.scratch, n, cols, self.weight.value.dim(), 0);
        (per, n, slab)
    }

    /// `y = conv(x)`: `x` is `cin × [B·h·w]`, `y` is `cout × [B·h/2·w/2]`.
    pub fn forward(&mut self, x: ArrayView2<'_, f32>, batch: usize, mut y: ArrayViewMut2<'_, f32>) {
        let (per, _, slab) = self.prepare(batch);
        let (hw, shw, rows) = (self.h * self.w, self.small_hw(), self.cin * TAPS);
        let (h, w) = (self.h, self.w);
        let weight = self.weight.value.view();
        let jobs: Vec<_> = y
            .axis_chunks_iter_mut(Axis(1), per * shw)
            .zip(self.scratch.iter_mut())
            .enumerate()
            .collect();
        jobs.into_par_iter().for_each(|(t, (mut yb, block))| {
            let (first, count) = (t * per, yb.ncols() / shw);
            for s0 in (0..count).step_by(slab) {
                let nb = slab.min(count - s0);
                let b = first + s0;
                let xs = x.slice(s![.., b * hw..(b + nb) * hw]);
                let mut cols =
                    ArrayViewMut2::from_shape((rows, nb * shw), &mut block.cols[..rows * nb * shw])
                        .expect("invariant: the slab buffer holds a whole slab");
                im2col(&xs, nb, h, w, &mut cols);
                let mut ys = yb.slice_mut(s![.., s0 * shw..(s0 + nb) * shw]);
                gemm_nn(&weight, &cols.view(), &mut ys, false);
            }
        });
    }

    /// Accumulates `weight.grad` (overwritten) from `dy` and writes `dx` when given.
    pub fn backward(
        &mut self,
        x: ArrayView2<'_, f32>,
        dy: ArrayView2<'_, f32>,
        batch: usize,
        dx: Option<ArrayViewMut2<'_, f32>>,
    ) {
        let (per, n, slab) = self.prepare(batch);
        let (hw, shw, rows) = (self.h * self.w, self.small_hw(), self.cin * TAPS);
        let (h, w) = (self.h, self.w);
        let weight = self.weight.value.view();
        let mut dx = dx;
        let dxs: Vec<Option<ArrayViewMut2<'_, f32>>> = match dx.as_mut() {
            Some(dx) => dx
                .axis_chunks_iter_mut(Axis(1), per * hw)
                .map(Some)
                .collect(),
            None => (0..n).map(|_| None).collect(),
        };
        let jobs: Vec<_> = self.scratch.iter_mut().zip(dxs).enumerate().collect();
        jobs.into_par_iter().for_each(|(t, (block, mut dxb))| {
            let first = t * per;
            let count = per.min(batch - first);
            for s0 in (0..count).step_by(slab) {
                let nb = slab.min(count - s0);
                let b = first + s0;
                let xs = x.slice(s![.., b * hw..(b + nb) * hw]);
                let dys = dy.slice(s![.., b * shw..(b + nb) * shw]);
                let mut cols =
                    ArrayViewMut2::from_shape((rows, nb * shw), &mut block.cols[..rows * nb * shw])
                        .expect("invariant: the slab buffer holds a whole slab");
                im2col(&xs, nb, h, w, &mut cols);
                add_dw(
                    &mut block.dw,
                    &mut block.lanes,
                    &dys,
                    &cols.view(),
                    (s0, slab, count),
                );
                if let Some(dxb) = dxb.as_mut() {
                    gemm_nn(&weight.t(), &dys, &mut cols, false);
                    let mut dxs = dxb.slice_mut(s![.., s0 * hw..(s0 + nb) * hw]);
                    col2im(&mut cols, nb, h, w, &mut dxs);
                }
            }
        });
        reduce_dw(&self.scratch, n, &mut self.weight.grad);
    }
}

/// `ConvTranspose2d(cin, cout, 4, stride 2, padding 1)` from an `h × w` grid to `2h × 2w`, with an optional
/// bias. The weight is `[cin, cout, 4, 4]`, multiplied as a `cin × cout·16` matrix.
#[derive(Debug, Clone)]
pub struct ConvTranspose2d {
    pub cin: usize,
    pub cout: usize,
    /// Input grid (the output is twice it each way).
    pub h: usize,
    pub w: usize,
    pub weight: Param,
    pub bias: Option<Param>,
    scratch: Vec<Block>,
}

impl ConvTranspose2d {
    #[must_use]
    pub fn new(
        cin: usize,
        cout: usize,
        h: usize,
        w: usize,
        bias: bool,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        // PyTorch computes fan_in from dim 1 of the [cin, cout, k, k] weight.
        let fan_in = cout * TAPS;
        let weight = Param::uniform(
            "weight",
            vec![cin, cout, 4, 4],
            cin,
            cout * TAPS,
            fan_in,
            rng,
        );
        let bias = bias.then(|| Param::uniform("bias", vec![cout], cout, 1, fan_in, rng));
        ConvTranspose2d {
            cin,
            cout,
            h,
            w,
            weight,
            bias,
            scratch: Vec::new(),
        }
    }

    fn prepare(&mut self, batch: usize) -> (usize, usize, usize) {
        let shw = self.h * self.w;
        let (per, n) = blocks(batch, shw);
        let slab = slab_samples(self.cout * TAPS, shw).min(per);
        let cols = self.cout * TAPS * slab * shw;
        ensure_blocks(
            &mut self.scratch,
            n,
            cols,
            self.weight.value.dim(),
            self.cout,
        );
        (per, n, slab)
    }

    /// `y = conv_transpose(x)`: `x` is `cin × [B·h·w]`, `y` is `cout × [B·2h·2w]`.
    pub fn forward(&mut self, x: ArrayView2<'_, f32>, batch: usize, mut y: ArrayViewMut2<'_, f32>) {
        let (per, _, slab) = self.prepare(batch);
        let (shw, rows) = (self.h * self.w, self.cout * TAPS);
        let (bh, bw) = (2 * self.h, 2 * self.w);
        let weight = self.weight.value.view();
        let bias = self.bias.as_ref().map(|b| b.value.view());
        let jobs: Vec<_> = y
            .axis_chunks_iter_mut(Axis(1), per * bh * bw)
            .zip(self.scratch.iter_mut())
            .enumerate()
            .collect();
        jobs.into_par_iter().for_each(|(t, (mut yb, block))| {
            let (first, count) = (t * per, yb.ncols() / (bh * bw));
            for s0 in (0..count).step_by(slab) {
                let nb = slab.min(count - s0);
                let b = first + s0;
                let xs = x.slice(s![.., b * shw..(b + nb) * shw]);
                let mut cols =
                    ArrayViewMut2::from_shape((rows, nb * shw), &mut block.cols[..rows * nb * shw])
                        .expect("invariant: the slab buffer holds a whole slab");
                gemm_nn(&weight.t(), &xs, &mut cols, false);
                let mut ys = yb.slice_mut(s![.., s0 * bh * bw..(s0 + nb) * bh * bw]);
                col2im(&mut cols, nb, bh, bw, &mut ys);
            }
            if let Some(bias) = &bias {
                for (mut row, b) in yb.rows_mut().into_iter().zip(bias.iter()) {
                    row += *b;
                }
            }
        });
    }

    /// Accumulates `weight.grad` and `bias.grad` (overwritten) from `dy` and writes `dx`.
    pub fn backward(
        &mut self,
        x: ArrayView2<'_, f32>,
        dy: ArrayView2<'_, f32>,
        batch: usize,
        mut dx: ArrayViewMut2<'_, f32>,
    ) {
        let (per, n, slab) = self.prepare(batch);
        let (shw, rows) = (self.h * self.w, self.cout * TAPS);
        let (bh, bw) = (2 * self.h, 2 * self.w);
        let weight = self.weight.value.view();
        let with_bias = self.bias.is_some();
        let jobs: Vec<_> = self
            .scratch
            .iter_mut()
            .zip(dx.axis_chunks_iter_mut(Axis(1), per * shw))
            .enumerate()
            .collect();
        jobs.into_par_iter().for_each(|(t, (block, mut dxb))| {
            let first = t * per;
            let count = dxb.ncols() / shw;
            for s0 in (0..count).step_by(slab) {
                let nb = slab.min(count - s0);
                let b = first + s0;
                let xs = x.slice(s![.., b * shw..(b + nb) * shw]);
                let dys = dy.slice(s![.., b * bh * bw..(b + nb) * bh * bw]);
                let mut cols =
                    ArrayViewMut2::from_shape((rows, nb * shw), &mut block.cols[..rows * nb * shw])
                        .expect("invariant: the slab buffer holds a whole slab");
                im2col(&dys, nb, bh, bw, &mut cols);
                add_dw(
                    &mut block.dw,
                    &mut block.lanes,
                    &xs,
                    &cols.view(),
                    (s0, slab, count),
                );
                let mut dxs = dxb.slice_mut(s![.., s0 * shw..(s0 + nb) * shw]);
                gemm_nn(&weight, &cols.view(), &mut dxs, false);
            }
            if with_bias {
                let dyb = dy.slice(s![.., first * bh * bw..(first + count) * bh * bw]);
                for (db, row) in block.db.iter_mut().zip(dyb.rows()) {
                    *db = row.iter().map(|&v| f64::from(v)).sum::<f64>() as f32;
                }
            }
        });
        reduce_dw(&self.scratch, n, &mut self.weight.grad);
        if let Some(bias) = self.bias.as_mut() {
            bias.grad.fill(0.0);
            for block in &self.scratch[..n] {
                for (g, d) in bias.grad.iter_mut().zip(&block.db) {
                    *g += d;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;

    fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
        Array2::from_shape_fn((rows, cols), |_| rng.random_range(-1.0..1.0))
    }

    /// Forward output, weight gradient and input gradient of one Conv2d and one ConvTranspose2d on a pool of
    /// `threads` threads.
    fn run(threads: usize) -> Vec<Array2<f32>> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let mut rng = ChaCha8Rng::seed_from_u64(4);
            let (batch, side) = (16, 64);
            // 16 → 8 channels at 64²: one sample per slab, so blocks of 2 samples sum their gradient in lanes.
            let mut conv = Conv2d::new(16, 8, side, side, &mut rng);
            let x = random(16, batch * side * side, &mut rng);
            let mut y = Array2::zeros((8, batch * side * side / 4));
            conv.forward(x.view(), batch, y.view_mut());
            let dy = random(8, y.ncols(), &mut rng);
            let mut dx = Array2::zeros(x.dim());
            conv.backward(x.view(), dy.view(), batch, Some(dx.view_mut()));
            let mut convt = ConvTranspose2d::new(8, 16, side / 2, side / 2, true, &mut rng);
            let mut yt = Array2::zeros(x.dim());
            convt.forward(y.view(), batch, yt.view_mut());
            let mut dxt = Array2::zeros(y.dim());
            convt.backward(y.view(), x.view(), batch, dxt.view_mut());
            let bias_grad = convt.bias.as_ref().expect("bias").grad.clone();
            vec![
                y,
                conv.weight.grad.clone(),
                dx,
                yt,
                convt.weight.grad.clone(),
                bias_grad,
                dxt,
            ]
        })
    }

    #[test]
    fn results_are_bit_identical_whatever_the_thread_count() {
        let one = run(1);
        for threads in [2, 3] {
            for (k, (a, b)) in one.iter().zip(run(threads)).enumerate() {
                assert!(
                    a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                    "output {k} differs between 1 and {threads} threads"
                );
            }
        }
    }
}
