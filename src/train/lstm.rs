//! train (evaluation): the paper's predictor — an LSTM that reads a window of frozen codes and gait commands,
//! one frame per step, and maps its last hidden state to the head position k frames ahead. Reads per-frame
//! codes, commands and head poses, writes predicted head positions (metres); trained by backpropagation
//! through time with Adam.

use ndarray::linalg::general_mat_mul;
use ndarray::{Array2, ArrayView2, Axis, s};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::linalg::Standardise;
use super::linear::Linear;
use super::param::Param;

/// How the LSTM predictor is built and trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LstmConfig {
    /// Width of the hidden and cell states.
    pub hidden: usize,
    /// Optimiser steps.
    pub steps: usize,
    pub batch_size: usize,
    pub lr: f32,
    pub seed: u64,
}

impl Default for LstmConfig {
    fn default() -> Self {
        LstmConfig {
            hidden: 32,
            steps: 2000,
            batch_size: 64,
            lr: 3e-3,
            seed: 0,
        }
    }
}

/// One LSTM layer (gates in PyTorch's order i, f, g, o) and a linear read-out of its last hidden state.
#[derive(Debug, Clone)]
pub(crate) struct LstmNet {
    pub inputs: usize,
    pub hidden: usize,
    /// `[4H, I + H]`: the input and recurrent weights side by side.
    pub weight: Param,
    /// `[4H, 1]`.
    pub bias: Param,
    pub head: Linear,
}

/// What the forward pass keeps for the backward one, per step.
#[derive(Debug, Clone)]
pub(crate) struct LstmTape {
    /// `[x_t; h_{t−1}]`, `[I + H, B]`.
    xh: Vec<Array2<f32>>,
    /// Activated gates `[4H, B]`.
    gates: Vec<Array2<f32>>,
    /// Cell states `c_0 … c_T` (`c_0` = 0), `[H, B]`.
    cells: Vec<Array2<f32>>,
    /// The last hidden state.
    last: Array2<f32>,
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

impl LstmNet {
    /// PyTorch's initialisation (uniform in ±1/√H), with the forget gate's bias at 1 so that the cell
    /// carries its state from the start.
    #[must_use]
    pub fn new(inputs: usize, hidden: usize, outputs: usize, rng: &mut ChaCha8Rng) -> Self {
        let weight = Param::uniform(
            "weight",
            vec![4 * hidden, inputs + hidden],
            4 * hidden,
            inputs + hidden,
            hidden,
            rng,
        );
        let mut bias = Param::uniform("bias", vec![4 * hidden], 4 * hidden, 1, hidden, rng);
        bias.value.slice_mut(s![hidden..2 * hidden, ..]).fill(1.0);
        LstmNet {
            inputs,
            hidden,
            weight,
            bias,
            head: Linear::new(hidden, outputs, true, rng),
        }
    }

    /// Runs the sequence `xs` (each `[I, B]`); returns the read-out `[outputs, B]` and the tape.
    #[must_use]
    pub fn forward(&self, xs: &[Array2<f32>]) -> (Array2<f32>, LstmTape) {
        let (h_dim, batch) = (self.hidden, xs.first().map_or(0, Array2::ncols));
        let mut h = Array2::zeros((h_dim, batch));
        let mut tape = LstmTape {
            xh: Vec::with_capacity(xs.len()),
            gates: Vec::with_capacity(xs.len()),
            cells: vec![Array2::zeros((h_dim, batch))],
            last: Array2::zeros((h_dim, batch)),
        };
        for x in xs {
            let mut xh = Array2::zeros((self.inputs + h_dim, batch));
            xh.slice_mut(s![..self.inputs, ..]).assign(x);
            xh.slice_mut(s![self.inputs.., ..]).assign(&h);
            let mut z = Array2::zeros((4 * h_dim, batch));
            general_mat_mul(1.0, &self.weight.value, &xh, 0.0, &mut z);
            z += &self.bias.value;
            for (r, mut row) in z.outer_iter_mut().enumerate() {
                let is_g = (2 * h_dim..3 * h_dim).contains(&r);
                row.mapv_inplace(|v| if is_g { v.tanh() } else { sigmoid(v) });
            }
            let prev = tape.cells.last().expect("invariant: c_0");
            let (i, f, g, o) = (
                z.slice(s![..h_dim, ..]),
                z.slice(s![h_dim..2 * h_dim, ..]),
                z.slice(s![2 * h_dim..3 * h_dim, ..]),
                z.slice(s![3 * h_dim.., ..]),
            );
            let c = &f * prev + &i * &g;
            h = &o * &c.mapv(f32::tanh);
            tape.cells.push(c);
            tape.xh.push(xh);
            tape.gates.push(z);
        }
        let mut y = Array2::zeros((self.head.outputs, batch));
        self.head.forward(h.view(), y.view_mut());
        tape.last = h;
        (y, tape)
    }

    /// Backpropagation through time of `dy` (∂L/∂output, `[outputs, B]`): overwrites every parameter's
    /// gradient and returns ∂L/∂x for each step.
    pub fn backward(&mut self, tape: &LstmTape, dy: ArrayView2<'_, f32>) -> Vec<Array2<f32>> {
        let (h_dim, batch) = (self.hidden, dy.ncols());
        let mut dh = Array2::zeros((h_dim, batch));
        self.head
            .backward(tape.last.view(), dy, Some(dh.view_mut()));
        self.weight.grad.fill(0.0);
        self.bias.grad.fill(0.0);
        let mut dc = Array2::<f32>::zeros((h_dim, batch));
        let mut dxs = vec![Array2::zeros((self.inputs, batch)); tape.xh.len()];
        for t in (0..tape.xh.len()).rev() {
            let z = &tape.gates[t];
            let (i, f, g, o) = (
                z.slice(s![..h_dim, ..]),
                z.slice(s![h_dim..2 * h_dim, ..]),
                z.slice(s![2 * h_dim..3 * h_dim, ..]),
                z.slice(s![3 * h_dim.., ..]),
            );
            let (c, c_prev) = (&tape.cells[t + 1], &tape.cells[t]);
            let tc = c.mapv(f32::tanh);
            // h = o·tanh(c): through o, and into the cell.
            dc += &(&dh * &o * &tc.mapv(|v| 1.0 - v * v));
            let mut dz = Array2::zeros((4 * h_dim, batch));
            ndarray::Zip::from(dz.slice_mut(s![..h_dim, ..]))
                .and(&dc)
                .and(&g)
                .and(&i)
                .for_each(|d, &dc, &g, &i| *d = dc * g * i * (1.0 - i));
            ndarray::Zip::from(dz.slice_mut(s![h_dim..2 * h_dim, ..]))
                .and(&dc)
                .and(c_prev)
                .and(&f)
                .for_each(|d, &dc, &cp, &f| *d = dc * cp * f * (1.0 - f));
            ndarray::Zip::from(dz.slice_mut(s![2 * h_dim..3 * h_dim, ..]))
                .and(&dc)
                .and(&i)
                .and(&g)
                .for_each(|d, &dc, &i, &g| *d = dc * i * (1.0 - g * g));
            ndarray::Zip::from(dz.slice_mut(s![3 * h_dim.., ..]))
                .and(&dh)
                .and(&tc)
                .and(&o)
                .for_each(|d, &dh, &tc, &o| *d = dh * tc * o * (1.0 - o));
            general_mat_mul(1.0, &dz, &tape.xh[t].t(), 1.0, &mut self.weight.grad);
            self.bias.grad += &dz.sum_axis(Axis(1)).insert_axis(Axis(1));
            let mut dxh = Array2::zeros((self.inputs + h_dim, batch));
            general_mat_mul(1.0, &self.weight.value.t(), &dz, 0.0, &mut dxh);
            dxs[t].assign(&dxh.slice(s![..self.inputs, ..]));
            dh = dxh.slice(s![self.inputs.., ..]).to_owned();
            dc = &dc * &f;
        }
        dxs
    }

    /// Every learnable tensor, for the optimiser.
    pub fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut out = vec![&mut self.weight, &mut self.bias, &mut self.head.weight];
        out.extend(self.head.bias.as_mut());
        out
    }
}

/// The LSTM over a window of (code, command) frames to the head x, y (metres) k frames after its last frame.
#[derive(Debug, Clone)]
pub(crate) struct LstmPredictor {
    window: usize,
    net: LstmNet,
    codes: Standardise,
    commands: Standardise,
    target: Standardise,
}

/// The per-frame inputs of the LSTM: codes `[N, latent]` and commands `[N, K]` of one split.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sequence<'a> {
    pub codes: ArrayView2<'a, f32>,
    pub commands: ArrayView2<'a, f32>,
}

impl LstmPredictor {
    /// The window's steps for the sample frames `idx`: `window` arrays of `[latent + K, B]`.
    fn steps(&self, seq: Sequence<'_>, idx: &[usize]) -> Vec<Array2<f32>> {
        let (latent, commands) = (seq.codes.ncols(), seq.commands.ncols());
        (0..self.window)
            .map(|w| {
                Array2::from_shape_fn((latent + commands, idx.len()), |(r, b)| {
                    let t = idx[b] + 1 + w - self.window;
                    if r < latent {
                        self.codes.apply(r, seq.codes[[t, r]])
                    } else {
                        self.commands
                            .apply(r - latent, seq.commands[[t, r - latent]])
                    }
                })
            })
            .collect()
    }

    /// Trains on the sample frames `idx` (each with `window − 1` frames of its episode before it and one `k`
    /// frames after, see [`super::predictor::samples`]), targets `head_xy[t + k]`.
    #[must_use]
    pub fn fit(
        config: &LstmConfig,
        seq: Sequence<'_>,
        head_xy: &ArrayView2<'_, f32>,
        idx: &[usize],
        window: usize,
        k: usize,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ ((k as u64) << 32) ^ 0x1575);
        let inputs = seq.codes.ncols() + seq.commands.ncols();
        let targets = head_xy.select(Axis(0), &idx.iter().map(|t| t + k).collect::<Vec<_>>());
        let mut p = LstmPredictor {
            window,
            net: LstmNet::new(inputs, config.hidden, 2, &mut rng),
            codes: Standardise::fit(&seq.codes),
            commands: Standardise::fit(&seq.commands),
            target: Standardise::fit(&targets.view()),
        };
        let mut adam = Adam::new(AdamConfig {
            lr: config.lr,
            ..AdamConfig::default()
        });
        let mut order: Vec<usize> = (0..idx.len()).collect();
        let mut pos = order.len();
        for step in 0..config.steps {
            if pos + config.batch_size > order.len() {
                order.shuffle(&mut rng);
                pos = 0;
            }
            let rows = &order[pos..(pos + config.batch_size).min(order.len())];
            pos += config.batch_size;
            let batch: Vec<usize> = rows.iter().map(|&r| idx[r]).collect();
            let xs = p.steps(seq, &batch);
            let (y, tape) = p.net.forward(&xs);
            let scale = 2.0 / y.len() as f32;
            let dy = Array2::from_shape_fn(y.dim(), |(c, b)| {
                let truth = p.target.apply(c, targets[[rows[b], c]]);
                scale * (y[[c, b]] - truth)
            });
            p.net.backward(&tape, dy.view());
            // Cosine decay to a tenth: the last steps settle instead of jumping around the minimum.
            let progress = step as f32 / config.steps.max(1) as f32;
            adam.config.lr =
                config.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f32::consts::PI * progress).cos()));
            adam.step(&mut p.net.params_mut());
        }
        p
    }

    /// Predicted head x, y (metres) k frames after each sample frame: `[idx.len(), 2]`.
    #[must_use]
    pub(crate) fn predict(&self, seq: Sequence<'_>, idx: &[usize]) -> Array2<f32> {
        let mut out = Array2::zeros((idx.len(), 2));
        for (chunk, mut rows) in idx
            .chunks(1024)
            .zip(out.axis_chunks_iter_mut(Axis(0), 1024))
        {
            let (y, _) = self.net.forward(&self.steps(seq, chunk));
            for (b, mut row) in rows.outer_iter_mut().enumerate() {
                for c in 0..2 {
                    row[c] = self.target.invert(c, y[[c, b]]);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::predictor::{mean_error_cm, samples};
    use super::*;

    #[test]
    fn the_lstm_learns_where_a_moving_point_will_be() {
        // A head on a circle at constant angular speed; the code is its position, the command is constant.
        let n = 400;
        let head = Array2::from_shape_fn((n, 2), |(t, c)| {
            let a = t as f32 * 0.05;
            if c == 0 { a.cos() } else { a.sin() }
        });
        let commands = Array2::from_elem((n, 1), 0.3);
        let seq = Sequence {
            codes: head.view(),
            commands: commands.view(),
        };
        let (window, k) = (4, 10);
        let idx = samples(&[0..n], window, k);
        let config = LstmConfig {
            steps: 600,
            ..LstmConfig::default()
        };
        let p = LstmPredictor::fit(&config, seq, &head.view(), &idx, window, k);
        let pred = p.predict(seq, &idx);
        let truth = head.select(Axis(0), &idx.iter().map(|t| t + k).collect::<Vec<_>>());
        let now = head.select(Axis(0), &idx);
        let lstm = mean_error_cm(&pred.view(), &truth.view());
        let current = mean_error_cm(&now.view(), &truth.view());
        // The current position is 2·sin(0.25) ≈ 49.5 cm behind; the LSTM must read the motion off the window.
        assert!((current - 49.48).abs() < 0.1, "current position {current}");
        assert!(lstm < 10.0, "lstm {lstm} cm");
    }
}
