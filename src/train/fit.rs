//! train: the fit loop — shuffled batches of the train split, forward/backward/Adam, per-epoch evaluation on
//! both splits, checkpoints after every epoch and resumption from them. Reads an [`ImageSource`] per split,
//! writes the trained [`Autoencoder`], the loss history and `checkpoint.safetensors`.
//!
//! Determinism: epoch e's order is a permutation drawn from `seed` and e alone, and the model is deterministic
//! for a given batch, so a run resumed from a checkpoint ends with the same weights as an uninterrupted one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndarray::{Array3, Array4, s};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::checkpoint::{self, CheckpointError};
use super::model::{Autoencoder, IMAGE_CHANNELS, LossWeighting, ModelConfig, ModelConfigError};

/// Frames a trainer can draw batches from: NCHW floats in [0, 1] at the model's input size.
pub trait ImageSource: Sync {
    /// Number of frames.
    fn len(&self) -> usize;
    /// Whether there is no frame.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Writes frames `indices` into `out` (`[indices.len(), 3, size, size]`).
    fn fill(&self, indices: &[usize], out: &mut Array4<f32>);
}

/// How to fit the autoencoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    pub model: ModelConfig,
    pub adam: AdamConfig,
    pub epochs: usize,
    pub batch_size: usize,
    /// Seeds the initial weights and every epoch's shuffle.
    pub seed: u64,
    /// Frames of each split used for the per-epoch reconstruction MSE (the first ones, in order).
    pub eval_frames: usize,
    /// Weight of the robot's pixels in the training loss (see [`LossWeighting`]; 0 = plain MSE). The
    /// background is the per-pixel median of [`BACKGROUND_FRAMES`] training frames.
    #[serde(default)]
    pub foreground_weight: f32,
}

/// Training frames (evenly spaced) whose per-pixel median is the static background.
pub const BACKGROUND_FRAMES: usize = 255;

/// The per-pixel median of up to [`BACKGROUND_FRAMES`] evenly spaced frames of `source`: `[3, size, size]`.
/// With a fixed camera and a robot that moves, that is the empty arena.
#[must_use]
pub fn background(source: &dyn ImageSource, size: usize) -> Array3<f32> {
    let n = source.len().min(BACKGROUND_FRAMES).max(1);
    let idx: Vec<usize> = (0..n).map(|i| i * source.len() / n).collect();
    let mut frames = Array4::zeros((n, IMAGE_CHANNELS, size, size));
    source.fill(&idx, &mut frames);
    let mut out = Array3::zeros((IMAGE_CHANNELS, size, size));
    let mut column = Vec::with_capacity(n);
    for ((c, y, x), v) in out.indexed_iter_mut() {
        column.clear();
        column.extend(frames.slice(s![.., c, y, x]).iter().copied());
        column.sort_unstable_by(f32::total_cmp);
        *v = column[n / 2];
    }
    out
}

impl FitConfig {
    pub fn validate(&self) -> Result<(), FitError> {
        self.model.validate()?;
        if self.batch_size < 2 {
            return Err(FitError::BatchTooSmall {
                batch_size: self.batch_size,
            });
        }
        Ok(())
    }
}

/// What happened in one epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based.
    pub epoch: usize,
    /// Mean train-mode batch MSE over the epoch.
    pub train_loss: f64,
    /// Eval-mode MSE on the first `eval_frames` training frames.
    pub train_mse: f64,
    /// Eval-mode MSE on the first `eval_frames` validation frames (NaN without a validation split).
    pub validation_mse: f64,
    pub samples: usize,
    pub train_s: f64,
    pub samples_per_s: f64,
    /// Batch MSE of every step (for the loss curve).
    pub batch_losses: Vec<f64>,
}

/// Errors of the fit loop.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("invalid model: {0}")]
    Model(#[from] ModelConfigError),
    #[error("batch size {batch_size} is too small: BatchNorm needs at least 2 frames per batch")]
    BatchTooSmall { batch_size: usize },
    #[error("the train split has {frames} frames, fewer than one batch of {batch_size}")]
    TooFewFrames { frames: usize, batch_size: usize },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// Progress of a running fit, for a progress bar.
#[derive(Debug, Clone, Copy)]
pub enum FitEvent {
    /// An epoch starts; `batches` steps follow.
    EpochStart { epoch: usize, batches: usize },
    /// A step finished.
    Step { loss: f64, samples_per_s: f64 },
    /// An epoch (and its evaluation) finished.
    EpochEnd {
        epoch: usize,
        train_loss: f64,
        validation_mse: f64,
    },
}

/// A model being fitted, with its optimiser and history.
#[derive(Debug, Clone)]
pub struct Trainer {
    pub config: FitConfig,
    pub model: Autoencoder,
    pub adam: Adam,
    pub history: Vec<EpochRecord>,
    batch: Array4<f32>,
}

impl Trainer {
    /// A fresh trainer: weights initialised from the seed.
    pub fn new(config: FitConfig) -> Result<Self, FitError> {
        config.validate()?;
        let model = Autoencoder::new(&config.model, config.seed)?;
        let s = config.model.image_size;
        Ok(Trainer {
            adam: Adam::new(config.adam),
            model,
            history: Vec::new(),
            batch: Array4::zeros((config.batch_size, IMAGE_CHANNELS, s, s)),
            config,
        })
    }

    /// Resumes from `checkpoint` when it exists and was written with the same config; a fresh trainer otherwise.
    pub fn resume_or_new(config: FitConfig, checkpoint: &Path) -> Result<Self, FitError> {
        let mut trainer = Trainer::new(config)?;
        if checkpoint.exists() {
            checkpoint::load(checkpoint, &mut trainer)?;
        }
        Ok(trainer)
    }

    /// Epochs done so far.
    #[must_use]
    pub fn epochs_done(&self) -> usize {
        self.history.len()
    }

    /// One optimiser step on `indices` of `source`. Returns the batch MSE.
    pub fn step(&mut self, source: &dyn ImageSource, indices: &[usize]) -> f64 {
        if self.batch.dim().0 != indices.len() {
            let s = self.config.model.image_size;
            self.batch = Array4::zeros((indices.len(), IMAGE_CHANNELS, s, s));
        }
        source.fill(indices, &mut self.batch);
        let loss = self.model.train_step(&self.batch.view());
        let mut params = self.model.params_mut();
        self.adam.step(&mut params);
        loss
    }

    /// Runs the remaining epochs up to `config.epochs`, checkpointing into `checkpoint` after each when given.
    pub fn fit(
        &mut self,
        train: &dyn ImageSource,
        validation: Option<&dyn ImageSource>,
        checkpoint: Option<&Path>,
        on_event: &dyn Fn(FitEvent),
    ) -> Result<(), FitError> {
        let bs = self.config.batch_size;
        if train.len() < bs {
            return Err(FitError::TooFewFrames {
                frames: train.len(),
                batch_size: bs,
            });
        }
        let batches = train.len() / bs;
        if self.config.foreground_weight > 0.0 && self.history.len() < self.config.epochs {
            self.model.set_loss_weighting(Some(LossWeighting {
                background: background(train, self.config.model.image_size),
                foreground_weight: self.config.foreground_weight,
            }));
        }
        while self.history.len() < self.config.epochs {
            let epoch = self.history.len() + 1;
            on_event(FitEvent::EpochStart { epoch, batches });
            let order = epoch_order(train.len(), self.config.seed, epoch);
            let (mut losses, start) = (Vec::with_capacity(batches), Instant::now());
            for chunk in order.chunks_exact(bs) {
                let t = Instant::now();
                let loss = self.step(train, chunk);
                losses.push(loss);
                on_event(FitEvent::Step {
                    loss,
                    samples_per_s: bs as f64 / t.elapsed().as_secs_f64(),
                });
            }
            let train_s = start.elapsed().as_secs_f64();
            let train_mse = mse(&mut self.model, train, self.config.eval_frames, bs);
            let validation_mse = validation.map_or(f64::NAN, |v| {
                mse(&mut self.model, v, self.config.eval_frames, bs)
            });
            let record = EpochRecord {
                epoch,
                train_loss: losses.iter().sum::<f64>() / losses.len() as f64,
                train_mse,
                validation_mse,
                samples: batches * bs,
                train_s,
                samples_per_s: (batches * bs) as f64 / train_s,
                batch_losses: losses,
            };
            on_event(FitEvent::EpochEnd {
                epoch,
                train_loss: record.train_loss,
                validation_mse,
            });
            self.history.push(record);
            if let Some(path) = checkpoint {
                checkpoint::save(path, self)?;
            }
        }
        Ok(())
    }
}

/// Epoch `epoch`'s order of `n` frames: a permutation that depends only on the seed and the epoch.
#[must_use]
pub fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ epoch as u64);
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut rng);
    order
}

/// Eval-mode MSE over the first `limit` frames of `source` (all of them when `limit` is 0), in batches.
pub fn mse(model: &mut Autoencoder, source: &dyn ImageSource, limit: usize, batch: usize) -> f64 {
    let n = if limit == 0 {
        source.len()
    } else {
        source.len().min(limit)
    };
    let s = model.config.image_size;
    let (mut sum, mut count) = (0.0, 0usize);
    let mut buf = Array4::zeros((batch.min(n), IMAGE_CHANNELS, s, s));
    for start in (0..n).step_by(batch) {
        let idx: Vec<usize> = (start..(start + batch).min(n)).collect();
        if buf.dim().0 != idx.len() {
            buf = Array4::zeros((idx.len(), IMAGE_CHANNELS, s, s));
        }
        source.fill(&idx, &mut buf);
        sum += model.evaluate(&buf.view()) * idx.len() as f64;
        count += idx.len();
    }
    if count == 0 {
        f64::NAN
    } else {
        sum / count as f64
    }
}

/// Where a fit keeps its checkpoint inside an output directory.
#[must_use]
pub fn checkpoint_path(out_dir: &Path) -> PathBuf {
    out_dir.join("checkpoint.safetensors")
}
