//! train: the fit loop — shuffled batches of the train split, forward/backward/Adam, per-epoch evaluation on
//! both splits, checkpoints after every epoch and resumption from them. Reads an [`ImageSource`] per split,
//! writes the trained [`Autoencoder`], the loss history and `checkpoint.safetensors`.
//!
//! Determinism: epoch e's order is a permutation drawn from `seed` and e alone, and the model is deterministic
//! for a given batch, so a run resumed from a checkpoint ends with the same weights as an uninterrupted one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndarray::{Array3, Array4, s};
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamConfig};
use super::background::{BackgroundMode, median_image, median_picks};
use super::checkpoint::{self, CheckpointError};
use super::data::{DataError, ImageSource};
use super::model::{
    Autoencoder, IMAGE_CHANNELS, LossWeighting, ModelConfig, ModelConfigError, WeightedPart,
};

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
    /// background is the per-pixel median of [`super::background::BACKGROUND_FRAMES`] training frames.
    #[serde(default)]
    pub foreground_weight: f32,
    /// Weight of the robot's pixels in the decoder's loss only (see [`WeightedPart::Decoder`]; 0 = plain MSE):
    /// the encoder's gradient stays the plain MSE's. Exclusive with [`Self::foreground_weight`].
    #[serde(default)]
    pub decoder_foreground_weight: f32,
    /// Epochs after [`Self::epochs`] in which only the decoder learns: the encoder's weights, and so what
    /// the code holds, stay as the first epochs left them (0 = none).
    #[serde(default)]
    pub refit_decoder_epochs: usize,
    /// Weight of the robot's pixels in the loss of the decoder-only epochs (as [`Self::foreground_weight`];
    /// 0 = plain MSE).
    #[serde(default)]
    pub refit_foreground_weight: f32,
    /// The dataset's image feature the autoencoder is fit on: `observation.image`, or one camera's
    /// `observation.images.<name>` (absent in older configs: `observation.image`).
    #[serde(default = "default_image_feature")]
    pub image_feature: String,
    /// The empty scene the frames are seen against (see [`BackgroundMode`]). The data source applies it
    /// ([`super::data::open_split`]); it is part of the config so that a checkpoint is resumed only on frames
    /// seen the same way. Left out of the JSON when it is the default, so configs read as before it existed.
    #[serde(default, skip_serializing_if = "BackgroundMode::is_dataset")]
    pub background: BackgroundMode,
}

fn default_image_feature() -> String {
    crate::layout::columns::IMAGE.to_owned()
}

/// Batches whose statistics replace the BatchNorm running averages after every epoch (see
/// [`Autoencoder::recalibrate_batch_norm`]).
pub(crate) const BN_RECALIBRATION_BATCHES: usize = 16;

/// The per-pixel median of up to [`super::background::BACKGROUND_FRAMES`] evenly spaced frames of `source`:
/// `[3, size, size]`. With a fixed camera and a robot that moves, that is the empty arena. Streams the source
/// once.
pub fn background(source: &dyn ImageSource, size: usize) -> Result<Array3<f32>, DataError> {
    Ok(background_and_frames(source, size)?.0)
}

/// [`background`], and the frames it is the median of (`[n, 3, size, size]`).
pub(crate) fn background_and_frames(
    source: &dyn ImageSource,
    size: usize,
) -> Result<(Array3<f32>, Array4<f32>), DataError> {
    // An empty source gives one frame of zeros, as `pick_frames` fills it.
    let picks = median_picks(source.len().max(1));
    let frames = pick_frames(source, &picks, size)?;
    Ok((median_image(frames.view()), frames))
}

/// Frames `picks` (ascending) of `source`, found by streaming it in order: `[picks.len(), 3, size, size]`.
pub(crate) fn pick_frames(
    source: &dyn ImageSource,
    picks: &[usize],
    size: usize,
) -> Result<Array4<f32>, DataError> {
    let mut out = Array4::zeros((picks.len(), IMAGE_CHANNELS, size, size));
    let limit = picks.last().map_or(0, |&p| p + 1);
    let (mut row, mut next) = (0usize, 0usize);
    for batch in source.ordered(256, limit) {
        let batch = batch?;
        let rows = batch.dim().0;
        while next < picks.len() && picks[next] < row + rows {
            out.slice_mut(s![next, .., .., ..]).assign(&batch.slice(s![
                picks[next] - row,
                ..,
                ..,
                ..
            ]));
            next += 1;
        }
        row += rows;
    }
    Ok(out)
}

impl FitConfig {
    pub fn validate(&self) -> Result<(), FitError> {
        self.model.validate()?;
        if self.foreground_weight > 0.0 && self.decoder_foreground_weight > 0.0 {
            return Err(FitError::TwoWeightings);
        }
        if self.batch_size < 2 {
            return Err(FitError::BatchTooSmall {
                batch_size: self.batch_size,
            });
        }
        Ok(())
    }
}

/// An f64 that JSON may hold as `null` (how serde_json writes NaN): NaN then.
fn nan_from_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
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
    /// Eval-mode MSE on the first `eval_frames` validation frames (NaN without a validation split, which
    /// JSON writes as `null`: read back as NaN, so that such a fit resumes from its checkpoint).
    #[serde(deserialize_with = "nan_from_null")]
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
    #[error(
        "a foreground weight for the whole network and one for the decoder alone cannot both be set: choose one"
    )]
    TwoWeightings,
    #[error("the train split has {frames} frames, fewer than one batch of {batch_size}")]
    TooFewFrames { frames: usize, batch_size: usize },
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Data(#[from] DataError),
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
}

impl Trainer {
    /// A fresh trainer: weights initialised from the seed.
    pub fn new(config: FitConfig) -> Result<Self, FitError> {
        config.validate()?;
        let model = Autoencoder::new(&config.model, config.seed)?;
        Ok(Trainer {
            adam: Adam::new(config.adam),
            model,
            history: Vec::new(),
            config,
        })
    }

    /// Resumes from `checkpoint` when it exists and was written with the same config; a fresh trainer otherwise.
    pub(crate) fn resume_or_new(config: FitConfig, checkpoint: &Path) -> Result<Self, FitError> {
        let mut trainer = Trainer::new(config)?;
        if checkpoint.exists() {
            let Trainer {
                config,
                model,
                adam,
                history,
            } = &mut trainer;
            checkpoint::load(
                checkpoint,
                config,
                checkpoint::State {
                    model,
                    adam,
                    history,
                },
            )?;
        }
        Ok(trainer)
    }

    /// One optimiser step on a batch. Returns the batch MSE.
    pub fn step(&mut self, images: &Array4<f32>) -> f64 {
        let loss = self.model.train_step(&images.view());
        let mut params = self.model.params_mut();
        self.adam.step(&mut params);
        loss
    }

    /// One optimiser step of the decoder's parameters alone ([`FitConfig::refit_decoder_epochs`]).
    fn decoder_step(&mut self, images: &Array4<f32>, decoder: &[bool]) -> f64 {
        let loss = self.model.train_step(&images.view());
        let mut params = self.model.params_mut();
        self.adam.step_where(&mut params, decoder);
        loss
    }

    /// Epochs of the whole fit: [`FitConfig::epochs`], then the decoder-only ones.
    #[must_use]
    pub fn total_epochs(&self) -> usize {
        self.config.epochs + self.config.refit_decoder_epochs
    }

    /// Precise BatchNorm statistics for the current weights, from the first
    /// [`BN_RECALIBRATION_BATCHES`] batches of a shuffle of `train` drawn from the seed and `epoch`.
    fn recalibrate(&mut self, train: &dyn ImageSource, epoch: usize) -> Result<(), FitError> {
        let batches: Vec<Array4<f32>> = train
            .shuffled(
                self.config.batch_size,
                self.config.seed ^ 0xB47C_4E0B,
                epoch,
            )
            .take(BN_RECALIBRATION_BATCHES)
            .collect::<Result<_, _>>()?;
        self.model
            .recalibrate_batch_norm(batches.iter().map(|b| b.view()));
        Ok(())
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
        let fresh = self.history.is_empty() && self.config.epochs > 0;
        let weighting = if self.config.decoder_foreground_weight > 0.0 {
            Some((self.config.decoder_foreground_weight, WeightedPart::Decoder))
        } else {
            (self.config.foreground_weight > 0.0)
                .then_some((self.config.foreground_weight, WeightedPart::Network))
        };
        let weighted = weighting.is_some() && self.history.len() < self.config.epochs;
        let refit_weighted =
            self.config.refit_foreground_weight > 0.0 && self.history.len() < self.total_epochs();
        let mut arena = None;
        if weighted || refit_weighted || (fresh && self.model.has_keypoints()) {
            let (background, frames) = background_and_frames(train, self.config.model.image_size)?;
            if fresh {
                // Before the first step only: a resumed run has the background it learned in its checkpoint.
                self.model.init_background(&background);
                self.model.init_link_colour(&frames, &background);
            }
            if let Some((foreground_weight, part)) = weighting.filter(|_| weighted) {
                self.model.set_loss_weighting(Some(LossWeighting {
                    background: background.clone(),
                    foreground_weight,
                    part,
                }));
            }
            arena = Some(background);
        }
        let decoder = self.model.decoder_mask();
        let mut refitting = false;
        while self.history.len() < self.total_epochs() {
            let epoch = self.history.len() + 1;
            let refit = epoch > self.config.epochs;
            if refit && !refitting {
                refitting = true;
                self.model
                    .set_loss_weighting(arena.take().filter(|_| refit_weighted).map(
                        |background| LossWeighting {
                            background,
                            foreground_weight: self.config.refit_foreground_weight,
                            // Weights from the input alone: with the reconstruction's too
                            // (`WeightedPart::Decoder`'s), the decoder draws nothing past the report's
                            // threshold (docs/experiments.md).
                            part: WeightedPart::Network,
                        },
                    ));
            }
            on_event(FitEvent::EpochStart { epoch, batches });
            let (mut losses, start) = (Vec::with_capacity(batches), Instant::now());
            let mut t = Instant::now();
            for images in train.shuffled(bs, self.config.seed, epoch) {
                let images = images?;
                let loss = if refit {
                    self.decoder_step(&images, &decoder)
                } else {
                    self.step(&images)
                };
                losses.push(loss);
                on_event(FitEvent::Step {
                    loss,
                    samples_per_s: bs as f64 / t.elapsed().as_secs_f64(),
                });
                t = Instant::now();
            }
            let train_s = start.elapsed().as_secs_f64();
            let samples = losses.len() * bs;
            self.recalibrate(train, epoch)?;
            let train_mse = mse(&mut self.model, train, self.config.eval_frames, bs)?;
            let validation_mse = match validation {
                Some(v) => mse(&mut self.model, v, self.config.eval_frames, bs)?,
                None => f64::NAN,
            };
            let record = EpochRecord {
                epoch,
                train_loss: losses.iter().sum::<f64>() / losses.len() as f64,
                train_mse,
                validation_mse,
                samples,
                train_s,
                samples_per_s: samples as f64 / train_s,
                batch_losses: losses,
            };
            on_event(FitEvent::EpochEnd {
                epoch,
                train_loss: record.train_loss,
                validation_mse,
            });
            self.history.push(record);
            if let Some(path) = checkpoint {
                checkpoint::save(
                    path,
                    &self.config,
                    checkpoint::State {
                        model: &mut self.model,
                        adam: &mut self.adam,
                        history: &mut self.history,
                    },
                )?;
            }
        }
        Ok(())
    }
}

/// Eval-mode MSE over the first `limit` frames of `source` (all of them when `limit` is 0), in batches.
pub fn mse(
    model: &mut Autoencoder,
    source: &dyn ImageSource,
    limit: usize,
    batch: usize,
) -> Result<f64, DataError> {
    let limit = if limit == 0 { usize::MAX } else { limit };
    let (mut sum, mut count) = (0.0, 0usize);
    for images in source.ordered(batch, limit) {
        let images = images?;
        let n = images.dim().0;
        sum += model.evaluate(&images.view()) * n as f64;
        count += n;
    }
    Ok(if count == 0 {
        f64::NAN
    } else {
        sum / count as f64
    })
}

/// Where a fit keeps its checkpoint inside an output directory.
#[must_use]
pub(crate) fn checkpoint_path(out_dir: &Path) -> PathBuf {
    out_dir.join("checkpoint.safetensors")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_two_weightings_are_exclusive() {
        let mut config = FitConfig {
            model: ModelConfig::keypoint(16, 3),
            adam: AdamConfig::default(),
            epochs: 1,
            batch_size: 4,
            seed: 0,
            eval_frames: 0,
            foreground_weight: 50.0,
            decoder_foreground_weight: 50.0,
            refit_decoder_epochs: 0,
            refit_foreground_weight: 0.0,
            image_feature: crate::layout::columns::IMAGE.to_owned(),
            background: BackgroundMode::Dataset,
        };
        assert!(matches!(config.validate(), Err(FitError::TwoWeightings)));
        config.foreground_weight = 0.0;
        assert!(config.validate().is_ok());
        config.decoder_foreground_weight = 0.0;
        config.foreground_weight = 50.0;
        assert!(config.validate().is_ok());
    }

    /// `frames` 16×16 frames of a bright `square` that moves with the frame index: something for the code to
    /// follow.
    fn moving_square(frames: usize, square: usize) -> super::super::data::Frames {
        let mut images = ndarray::Array4::<u8>::from_elem((frames, 16, 16, 3), 90);
        for (i, mut frame) in images.outer_iter_mut().enumerate() {
            let (x, y) = (i % 12, (i * 5) % 12);
            frame
                .slice_mut(ndarray::s![y..y + square, x..x + square, ..])
                .fill(230);
        }
        super::super::data::Frames { images, size: 16 }
    }

    /// A small keypoint fit: `epochs`, then `refit` decoder-only epochs (robot pixels weighted 50).
    fn keypoint_fit(epochs: usize, refit: usize, seed: u64) -> FitConfig {
        FitConfig {
            model: ModelConfig::keypoint(16, 3),
            adam: AdamConfig::default(),
            epochs,
            batch_size: 4,
            seed,
            eval_frames: 0,
            foreground_weight: 0.0,
            decoder_foreground_weight: 0.0,
            refit_decoder_epochs: refit,
            refit_foreground_weight: 50.0,
            image_feature: crate::layout::columns::IMAGE.to_owned(),
            background: BackgroundMode::Dataset,
        }
    }

    /// The decoder-only epochs move the decoder's parameters and leave every other parameter (the encoder,
    /// the keypoints' temperature) bit for bit as the first epochs left it.
    #[test]
    fn the_decoder_only_epochs_leave_the_encoder_as_it_was() {
        let train = moving_square(16, 3);
        let config = |refit| keypoint_fit(1, refit, 3);
        let mut fitted = Trainer::new(config(0)).unwrap();
        fitted.fit(&train, None, None, &|_| {}).unwrap();
        let mut refitted = Trainer::new(config(2)).unwrap();
        refitted.fit(&train, None, None, &|_| {}).unwrap();
        assert_eq!(refitted.history.len(), 3);
        let decoder = fitted.model.decoder_mask();
        assert!(decoder.iter().any(|d| *d) && decoder.iter().any(|d| !*d));
        let values = |t: &mut Trainer| -> Vec<_> {
            t.model
                .params_mut()
                .iter()
                .map(|p| p.value.clone())
                .collect()
        };
        let (before, after) = (values(&mut fitted), values(&mut refitted));
        let mut moved = 0;
        for ((b, a), is_decoder) in before.iter().zip(&after).zip(&decoder) {
            if *is_decoder {
                moved += usize::from(b != a);
            } else {
                assert_eq!(b, a, "an encoder parameter moved");
            }
        }
        assert_eq!(
            moved,
            decoder.iter().filter(|d| **d).count(),
            "every decoder parameter learns"
        );
    }

    /// A fit stopped after its first epoch and resumed from the checkpoint ends with the same weights, Adam
    /// moments and per-batch losses, bit for bit, as the same fit run without a stop (keypoints: the
    /// background comes from the checkpoint). Without a validation split, as the NaN it records must read back.
    /// The same for a fit with decoder-only epochs stopped after the first of them.
    #[test]
    fn a_fit_resumed_from_its_checkpoint_ends_as_an_uninterrupted_one() {
        // (epochs, decoder-only epochs, epochs done when stopped)
        for (epochs, refit, stop) in [(2, 0, 1), (1, 2, 2)] {
            resumed_as_uninterrupted(epochs, refit, stop);
        }
    }

    fn resumed_as_uninterrupted(epochs: usize, refit: usize, stop: usize) {
        let train = moving_square(24, 4);
        let config = keypoint_fit(epochs, refit, 7);
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("whole.safetensors");
        let mut straight = Trainer::new(config.clone()).unwrap();
        straight.fit(&train, None, Some(&whole), &|_| {}).unwrap();
        assert_eq!(straight.history.len(), epochs + refit);

        // The same run, stopped after `stop` epochs: its checkpoint is what an interrupted run leaves behind.
        let stopped = dir.path().join("stopped.safetensors");
        let mut first = Trainer::new(config.clone()).unwrap();
        first.config.epochs = stop.min(epochs);
        first.config.refit_decoder_epochs = stop - first.config.epochs;
        first.fit(&train, None, None, &|_| {}).unwrap();
        first.config = config.clone();
        checkpoint::save(
            &stopped,
            &first.config,
            checkpoint::State {
                model: &mut first.model,
                adam: &mut first.adam,
                history: &mut first.history,
            },
        )
        .unwrap();
        drop(first);
        let mut resumed = Trainer::resume_or_new(config, &stopped).unwrap();
        assert_eq!(resumed.history.len(), stop);
        resumed.fit(&train, None, Some(&stopped), &|_| {}).unwrap();

        assert_eq!(resumed.adam.step, straight.adam.step);
        let losses = |t: &Trainer| -> Vec<Vec<f64>> {
            t.history.iter().map(|e| e.batch_losses.clone()).collect()
        };
        assert_eq!(losses(&resumed), losses(&straight));
        let weights = |t: &mut Trainer| -> Vec<Vec<u32>> {
            t.model
                .params_mut()
                .iter()
                .map(|p| p.value.iter().map(|v| v.to_bits()).collect())
                .collect()
        };
        assert_eq!(weights(&mut resumed), weights(&mut straight));
        let moments = |t: &Trainer| -> Vec<Vec<u32>> {
            t.adam
                .m
                .iter()
                .chain(&t.adam.v)
                .map(|a| a.iter().map(|v| v.to_bits()).collect())
                .collect()
        };
        assert_eq!(moments(&resumed), moments(&straight));
        assert!(whole.exists());
    }
}
