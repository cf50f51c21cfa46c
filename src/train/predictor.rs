//! train (evaluation): the head-position predictor — an MLP over a window of frozen codes that predicts the head
//! position k frames ahead — and the baselines it is compared with (room centre, current position, constant
//! velocity). Reads per-frame codes and head poses of both splits, writes mean errors in cm per horizon.
//! The MLP sees only codes; the ground-truth pose is used for its training target and by the baselines.

use std::ops::Range;

use ndarray::{Array2, ArrayView2, Axis, s};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::linalg::{LinearFit, Standardise, ridge};
use super::linear::Linear;

/// How the predictor is built and trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictorConfig {
    /// Codes per input window (the current frame and the ones before it).
    pub window: usize,
    /// Ridge penalties tried for the linear part (each relative to its column's variance); the one that
    /// predicts held-out training episodes best is used.
    pub ridge: Vec<f64>,
    pub hidden: Vec<usize>,
    pub steps: usize,
    pub batch_size: usize,
    pub lr: f32,
    pub seed: u64,
}

impl Default for PredictorConfig {
    fn default() -> Self {
        PredictorConfig {
            window: 10,
            ridge: LINEAR_RIDGE.to_vec(),
            hidden: vec![256, 128],
            steps: 3000,
            batch_size: 128,
            lr: 1e-3,
            seed: 0,
        }
    }
}

/// Sample frames `t` of each episode that have a whole window behind them and a target `k` frames ahead.
#[must_use]
pub fn samples(episodes: &[Range<usize>], window: usize, k: usize) -> Vec<usize> {
    episodes
        .iter()
        .flat_map(|e| (e.start + window - 1)..e.end.saturating_sub(k).max(e.start + window - 1))
        .collect()
}

/// Ridge penalties tried for the predictor's linear part, relative to each input column's variance. Codes of
/// neighbouring frames are nearly collinear, so the best penalty depends on the representation: measured on
/// the quick preset's codes, a window of 10 with 1e-6 predicts 1–5 cm better than 1e-4, and 1e-2 is what a
/// noisy code needs.
pub(crate) const LINEAR_RIDGE: [f64; 3] = [1e-6, 1e-4, 1e-2];

/// Share of the training samples (the last ones, i.e. the last episodes) held out to choose the ridge penalty
/// and whether the MLP helps.
pub(crate) const HELD_OUT_FRACTION: f64 = 0.2;

/// Folds of the cross-validation that chooses the ridge penalty.
pub(crate) const RIDGE_FOLDS: usize = 5;

/// A window of codes to the head x, y (metres) k frames ahead: a ridge-regression map, plus an MLP fitted to
/// what the linear map leaves when that predicts held-out training episodes better than the linear map
/// alone. The linear part reads position and velocity off a code that is linear in them; the MLP can add
/// what is not linear (turns, the walls) but with a dozen training episodes it can also just overfit.
#[derive(Debug, Clone)]
pub(crate) struct Predictor {
    pub config: PredictorConfig,
    /// Standardised window → standardised target.
    linear: LinearFit,
    /// The ridge penalty of `linear` (one of `config.ridge`).
    ridge: f64,
    /// Whether the MLP is part of the prediction.
    mlp: bool,
    layers: Vec<Linear>,
    codes: Standardise,
    target: Standardise,
}

fn window_input(
    codes: &ArrayView2<'_, f32>,
    scaler: &Standardise,
    idx: &[usize],
    window: usize,
) -> Array2<f32> {
    let latent = codes.ncols();
    let mut x = Array2::zeros((window * latent, idx.len()));
    for (b, &t) in idx.iter().enumerate() {
        for w in 0..window {
            let row = codes.row(t + 1 - window + w);
            for c in 0..latent {
                x[[w * latent + c, b]] = scaler.apply(c, row[c]);
            }
        }
    }
    x
}

impl Predictor {
    /// Trains on `idx` (sample frames, see [`samples`]) with targets `head_xy[t + k]`. The ridge penalty is
    /// chosen by [`RIDGE_FOLDS`]-fold cross-validation over `idx`, then whether the MLP is used on the last
    /// [`HELD_OUT_FRACTION`] of `idx` (fitted on the rest), then the chosen predictor is fitted on all of
    /// `idx`.
    #[must_use]
    pub fn fit(
        config: &PredictorConfig,
        codes: &ArrayView2<'_, f32>,
        head_xy: &ArrayView2<'_, f32>,
        idx: &[usize],
        k: usize,
    ) -> Self {
        let middle_ridge = config
            .ridge
            .get(config.ridge.len() / 2)
            .copied()
            .unwrap_or(LINEAR_RIDGE[1]);
        let cut = ((1.0 - HELD_OUT_FRACTION) * idx.len() as f64) as usize;
        if cut < config.batch_size || idx.len() - cut < config.batch_size {
            return Self::fit_on(config, codes, head_xy, idx, k, middle_ridge, true);
        }
        // Fitted on `inner`, the error on `held`.
        let held_out_error = |inner: &[usize], held: &[usize], ridge: f64, with_mlp: bool| {
            let truth = head_xy.select(Axis(0), &held.iter().map(|t| t + k).collect::<Vec<_>>());
            let p = Self::fit_on(config, codes, head_xy, inner, k, ridge, with_mlp);
            mean_error_cm(&p.predict(codes, held).view(), &truth.view())
        };
        // The penalty by cross-validation over the training samples in contiguous folds (whole episodes,
        // mostly): one held-out block alone is two or three episodes, too few to choose by.
        let fold_len = idx.len() / RIDGE_FOLDS;
        let cv_error = |ridge: f64| {
            (0..RIDGE_FOLDS)
                .map(|f| {
                    let held = &idx[f * fold_len..(f + 1) * fold_len];
                    let inner: Vec<usize> = idx[..f * fold_len]
                        .iter()
                        .chain(&idx[(f + 1) * fold_len..])
                        .copied()
                        .collect();
                    held_out_error(&inner, held, ridge, false)
                })
                .sum::<f64>()
        };
        let mut ridge = middle_ridge;
        let mut best = f64::INFINITY;
        for &candidate in &config.ridge {
            let e = cv_error(candidate);
            if e < best {
                (ridge, best) = (candidate, e);
            }
        }
        let (inner, held) = idx.split_at(cut);
        let mlp =
            held_out_error(inner, held, ridge, true) < held_out_error(inner, held, ridge, false);
        Self::fit_on(config, codes, head_xy, idx, k, ridge, mlp)
    }

    /// The ridge penalty chosen for the linear part (see [`Self::fit`]).
    #[must_use]
    pub(crate) fn ridge(&self) -> f64 {
        self.ridge
    }

    /// Whether the MLP is part of the prediction (see [`Self::fit`]).
    #[must_use]
    pub(crate) fn uses_mlp(&self) -> bool {
        self.mlp
    }

    fn fit_on(
        config: &PredictorConfig,
        codes: &ArrayView2<'_, f32>,
        head_xy: &ArrayView2<'_, f32>,
        idx: &[usize],
        k: usize,
        ridge_penalty: f64,
        mlp: bool,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ ((k as u64) << 32));
        let latent = codes.ncols();
        let mut dims = vec![config.window * latent];
        dims.extend(&config.hidden);
        dims.push(2);
        let layers = dims
            .windows(2)
            .map(|d| Linear::new(d[0], d[1], true, &mut rng))
            .collect();
        let target_rows = head_xy.select(Axis(0), &idx.iter().map(|t| t + k).collect::<Vec<_>>());
        let (code_scaler, target) = (
            Standardise::fit(codes),
            Standardise::fit(&target_rows.view()),
        );
        let inputs = window_input(codes, &code_scaler, idx, config.window).mapv(f64::from);
        let targets = Array2::from_shape_fn((idx.len(), 2), |(b, c)| {
            f64::from(target.apply(c, target_rows[[b, c]]))
        });
        let linear = ridge(&inputs.t(), &targets.view(), ridge_penalty);
        let mut p = Predictor {
            config: config.clone(),
            linear,
            ridge: ridge_penalty,
            mlp,
            layers,
            codes: code_scaler,
            target,
        };
        let mut adam = Adam::new(AdamConfig {
            lr: config.lr,
            ..AdamConfig::default()
        });
        let mut order: Vec<usize> = idx.to_vec();
        let mut pos = order.len();
        let steps = if mlp { config.steps } else { 0 };
        for _ in 0..steps {
            if pos + config.batch_size > order.len() {
                order.shuffle(&mut rng);
                pos = 0;
            }
            let batch = &order[pos..(pos + config.batch_size).min(order.len())];
            pos += config.batch_size;
            let x = window_input(codes, &p.codes, batch, config.window);
            let lin = p.linear_part(&x);
            let mut y = Array2::zeros((2, batch.len()));
            for (b, &t) in batch.iter().enumerate() {
                for c in 0..2 {
                    y[[c, b]] = p.target.apply(c, head_xy[[t + k, c]]) - lin[[c, b]];
                }
            }
            p.train_step(&x, &y, &mut adam);
        }
        p
    }

    /// The linear part's standardised prediction for window inputs `x` (`[inputs, B]`): `[2, B]`.
    fn linear_part(&self, x: &Array2<f32>) -> Array2<f32> {
        self.linear
            .predict(&x.t().mapv(f64::from).view())
            .t()
            .mapv(|v| v as f32)
    }

    fn forward(&self, x: &Array2<f32>) -> Vec<Array2<f32>> {
        let mut acts = vec![x.clone()];
        for (i, layer) in self.layers.iter().enumerate() {
            let mut out = Array2::zeros((layer.outputs, x.ncols()));
            layer.forward(acts[i].view(), out.view_mut());
            if i + 1 < self.layers.len() {
                out.mapv_inplace(|v| v.max(0.0));
            }
            acts.push(out);
        }
        acts
    }

    fn train_step(&mut self, x: &Array2<f32>, y: &Array2<f32>, adam: &mut Adam) {
        let acts = self.forward(x);
        let n = y.len() as f32;
        let mut grad = (acts.last().expect("invariant: layers") - y) * (2.0 / n);
        for i in (0..self.layers.len()).rev() {
            let mut dx = Array2::zeros(acts[i].dim());
            self.layers[i].backward(acts[i].view(), grad.view(), Some(dx.view_mut()));
            if i > 0 {
                ndarray::Zip::from(&mut dx).and(&acts[i]).for_each(|d, &a| {
                    if a <= 0.0 {
                        *d = 0.0;
                    }
                });
            }
            grad = dx;
        }
        let mut params: Vec<_> = self
            .layers
            .iter_mut()
            .flat_map(|l| std::iter::once(&mut l.weight).chain(l.bias.as_mut()))
            .collect();
        adam.step(&mut params);
    }

    /// Predicted head x, y (metres) k frames after each sample frame: `[idx.len(), 2]`.
    #[must_use]
    pub(crate) fn predict(&self, codes: &ArrayView2<'_, f32>, idx: &[usize]) -> Array2<f32> {
        let mut out = Array2::zeros((idx.len(), 2));
        for (chunk, mut rows) in idx
            .chunks(1024)
            .zip(out.axis_chunks_iter_mut(Axis(0), 1024))
        {
            let x = window_input(codes, &self.codes, chunk, self.config.window);
            let mut y = self.linear_part(&x);
            if self.mlp {
                y += &self.forward(&x).pop().expect("invariant: layers");
            }
            for (b, mut row) in rows.outer_iter_mut().enumerate() {
                for c in 0..2 {
                    row[c] = self.target.invert(c, y[[c, b]]);
                }
            }
        }
        out
    }
}

/// Mean Euclidean distance in cm between predicted and true positions.
#[must_use]
pub(crate) fn mean_error_cm(pred: &ArrayView2<'_, f32>, truth: &ArrayView2<'_, f32>) -> f64 {
    let n = pred.nrows();
    let sum: f64 = (0..n)
        .map(|i| {
            let (dx, dy) = (
                f64::from(pred[[i, 0]] - truth[[i, 0]]),
                f64::from(pred[[i, 1]] - truth[[i, 1]]),
            );
            dx.hypot(dy)
        })
        .sum();
    100.0 * sum / n as f64
}

/// The baselines' predictions of `head_xy[t + k]` for each sample frame t, `[n, 2]` each.
#[derive(Debug, Clone)]
pub struct Baselines {
    pub truth: Array2<f32>,
    pub room_centre: Array2<f32>,
    pub current_position: Array2<f32>,
    pub constant_velocity: Array2<f32>,
}

/// Room centre (`centre`), current position, and constant velocity estimated over the window
/// (`(p(t) − p(t − window + 1)) / (window − 1)` per frame, extrapolated k frames).
#[must_use]
pub fn baselines(
    head_xy: &ArrayView2<'_, f32>,
    idx: &[usize],
    k: usize,
    window: usize,
    centre: [f32; 2],
) -> Baselines {
    let n = idx.len();
    let mut b = Baselines {
        truth: Array2::zeros((n, 2)),
        room_centre: Array2::zeros((n, 2)),
        current_position: Array2::zeros((n, 2)),
        constant_velocity: Array2::zeros((n, 2)),
    };
    let span = (window.max(2) - 1) as f32;
    for (i, &t) in idx.iter().enumerate() {
        let back = t.saturating_sub(window.max(2) - 1);
        for c in 0..2 {
            let now = head_xy[[t, c]];
            b.truth[[i, c]] = head_xy[[t + k, c]];
            b.room_centre[[i, c]] = centre[c];
            b.current_position[[i, c]] = now;
            let velocity = (now - head_xy[[back, c]]) / span;
            b.constant_velocity[[i, c]] = now + velocity * k as f32;
        }
    }
    b
}

/// The centre of the bounding box of `head_xy` (the room centre when the snake explores the whole room).
#[must_use]
pub(crate) fn bounding_box_centre(head_xy: &ArrayView2<'_, f32>) -> [f32; 2] {
    let mut out = [0.0; 2];
    for (c, o) in out.iter_mut().enumerate() {
        let col = head_xy.slice(s![.., c]);
        let (lo, hi) = col
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        *o = 0.5 * (lo + hi);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A head moving at 1 cm per frame along x, in one episode of 50 frames.
    fn line() -> Array2<f32> {
        Array2::from_shape_fn((50, 2), |(t, c)| if c == 0 { 0.01 * t as f32 } else { 1.0 })
    }

    #[test]
    fn samples_need_a_window_behind_and_a_target_ahead() {
        assert_eq!(samples(&[0..10], 3, 4), vec![2, 3, 4, 5]);
        assert!(samples(&[0..4], 3, 4).is_empty());
        assert_eq!(samples(&[0..5, 5..9], 2, 2), vec![1, 2, 6]);
    }

    #[test]
    fn baselines_on_a_hand_made_trajectory() {
        let head = line();
        let idx = samples(&[0..50], 5, 10);
        let b = baselines(&head.view(), &idx, 10, 5, [0.0, 0.0]);
        // Constant velocity is exact on a straight line at constant speed.
        assert!(mean_error_cm(&b.constant_velocity.view(), &b.truth.view()) < 1e-4);
        // The current position is always 10 frames × 1 cm behind.
        assert!((mean_error_cm(&b.current_position.view(), &b.truth.view()) - 10.0).abs() < 1e-3);
        // The room centre (0, 0) is √(x² + 1) away; check the first sample, t = 4 → target x = 0.14.
        let first = f64::from(0.14f32).hypot(1.0) * 100.0;
        let d = 100.0
            * f64::from(b.room_centre[[0, 0]] - b.truth[[0, 0]])
                .hypot(f64::from(b.room_centre[[0, 1]] - b.truth[[0, 1]]));
        assert!((d - first).abs() < 1e-3);
        let c = bounding_box_centre(&head.view());
        assert!(
            (c[0] - 0.245).abs() < 1e-6 && (c[1] - 1.0).abs() < 1e-6,
            "{c:?}"
        );
    }

    #[test]
    fn the_mlp_learns_a_map_from_codes_to_future_position() {
        // Codes are a noisy linear image of the position; the predictor must beat the current position at k = 10.
        let head = line();
        let codes = Array2::from_shape_fn((50, 3), |(t, c)| {
            [head[[t, 0]] * 5.0, head[[t, 1]], (t % 3) as f32][c]
        });
        let idx = samples(&[0..50], 3, 10);
        let config = PredictorConfig {
            window: 3,
            hidden: vec![16],
            steps: 1500,
            batch_size: 16,
            ..PredictorConfig::default()
        };
        let p = Predictor::fit(&config, &codes.view(), &head.view(), &idx, 10);
        let pred = p.predict(&codes.view(), &idx);
        let b = baselines(&head.view(), &idx, 10, 3, [0.0, 0.0]);
        let model = mean_error_cm(&pred.view(), &b.truth.view());
        assert!(
            model < 3.0,
            "model error {model} cm (current position: 10 cm)"
        );
    }

    #[test]
    fn cross_validation_picks_a_small_penalty_for_clean_codes_and_a_large_one_for_noise() {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // A head on a smooth closed curve, 400 frames in one episode.
        let head = Array2::from_shape_fn((400, 2), |(t, c)| {
            let a = t as f32 * 0.05;
            if c == 0 { a.cos() } else { (0.7 * a).sin() }
        });
        let config = PredictorConfig {
            window: 3,
            hidden: vec![8],
            steps: 50,
            batch_size: 16,
            ..PredictorConfig::default()
        };
        let idx = samples(&[0..400], 3, 5);
        // Clean: the code is the position itself; any penalty only biases the map.
        let clean = Array2::from_shape_fn((400, 2), |(t, c)| head[[t, c]]);
        let p = Predictor::fit(&config, &clean.view(), &head.view(), &idx, 5);
        assert_eq!(p.ridge().to_bits(), LINEAR_RIDGE[0].to_bits());
        // Noisy: 60 columns of mostly noise on 370 samples; without a penalty the map fits the noise.
        let noisy = Array2::from_shape_fn((400, 60), |(t, c)| {
            0.1 * head[[t, c % 2]] + rng.random_range(-1.0..1.0)
        });
        let p = Predictor::fit(&config, &noisy.view(), &head.view(), &idx, 5);
        assert_eq!(p.ridge().to_bits(), LINEAR_RIDGE[2].to_bits());
    }
}
