//! train (experiment): the whole `snakefarm train` job on two in-memory splits — fit (resumable), freeze,
//! encode every frame, evaluate the paper's properties and the predictor, and write the artefacts.
//! Reads the train and validation splits ([`Truth`] + an [`ImageSource`] each), writes into the output directory: `model.safetensors`,
//! `checkpoint.safetensors`, `codes.parquet`, `report.json`, `report.md` and the PNG plots.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use ndarray::{Array2, Axis};
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, CheckpointError};
use super::codes::{self, CodeRows, CodesError};
use super::data::{DataError, ImageSource, Truth};
use super::eval::{self, SplitView};
use super::fit::{self, FitConfig, FitError, FitEvent, Trainer, checkpoint_path, pick_frames};
use super::foreground::{ForegroundStats, ROBOT_THRESHOLD};
use super::lstm::{LstmConfig, LstmPredictor, Sequence};
use super::model::{Autoencoder, IMAGE_CHANNELS};
use super::plots::{self, PlotError};
use super::predictor::{self, Predictor, PredictorConfig};
use super::report::{
    EpochSummary, PAPER_CURRENT_POSITION_CM, PAPER_MODEL_CM, PAPER_ROOM_CENTRE_CM, PredictionRow,
    ReconstructionMse, Report, SplitSizes, Throughput,
};

/// Everything `snakefarm train` needs to know; written into `report.json`, the safetensors header and the
/// Parquet metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub fit: FitConfig,
    pub predictor: PredictorConfig,
    /// The paper's LSTM predictor, reported beside [`Self::predictor`] at every horizon (absent in older
    /// configs: the default).
    #[serde(default)]
    pub lstm: LstmConfig,
    /// Prediction horizons in frames (the paper's 3, plus 1 s and 2 s at 20 fps).
    pub horizons: Vec<usize>,
    /// Frames per second of the dataset (for horizons in seconds).
    pub fps: f64,
    /// Validation frames queried by the neighbourhood measure.
    pub neighbourhood_queries: usize,
    /// Threads of the rayon pool the job runs on (results do not depend on it).
    pub threads: usize,
}

/// Errors of the training job.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Fit(#[from] FitError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Codes(#[from] CodesError),
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error("cannot write {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "the {split} split has no episode long enough for a {window}-frame window and horizon {horizon}"
    )]
    NoSamples {
        split: &'static str,
        window: usize,
        horizon: usize,
    },
}

/// Codes and reconstruction MSE of every frame of `source`, in eval mode; every batch and its
/// reconstructions also go into `foreground` when given.
fn encode_all(
    model: &mut Autoencoder,
    source: &dyn ImageSource,
    batch: usize,
    mut foreground: Option<&mut ForegroundStats>,
) -> Result<(Array2<f32>, f64), DataError> {
    let n = source.len();
    let mut codes = Array2::zeros((n, model.config.latent));
    let (mut sum, mut row) = (0.0, 0usize);
    for images in source.ordered(batch, n) {
        let images = images?;
        let b = images.dim().0;
        sum += model.evaluate(&images.view()) * b as f64;
        if let Some(stats) = foreground.as_deref_mut() {
            stats.add(&images.view(), &model.reconstructions().view());
        }
        codes
            .slice_mut(ndarray::s![row..row + b, ..])
            .assign(&model.last_codes().t());
        row += b;
    }
    assert_eq!(row, n, "invariant: a source yields len() frames in order");
    Ok((codes, sum / n.max(1) as f64))
}

/// The mean of `train`'s first 2048 frames, `[3, s, s]`.
fn mean_image(train: &dyn ImageSource, s: usize) -> Result<ndarray::Array3<f64>, DataError> {
    let mut mean = ndarray::Array3::<f64>::zeros((IMAGE_CHANNELS, s, s));
    let mut taken = 0usize;
    for images in train.ordered(256, 2048) {
        let images = images?;
        for frame in images.outer_iter() {
            mean.zip_mut_with(&frame, |m, &v| *m += f64::from(v));
        }
        taken += images.dim().0;
    }
    mean /= taken.max(1) as f64;
    Ok(mean)
}

/// MSE of `mean` (see [`mean_image`]) against every frame of `validation`.
fn mean_image_mse(
    mean: &ndarray::Array3<f64>,
    validation: &dyn ImageSource,
    s: usize,
) -> Result<f64, DataError> {
    let (mut sum, mut n) = (0.0, 0usize);
    for images in validation.ordered(256, usize::MAX) {
        let images = images?;
        for frame in images.outer_iter() {
            sum += frame
                .iter()
                .zip(mean.iter())
                .map(|(&a, &b)| (f64::from(a) - b).powi(2))
                .sum::<f64>();
        }
        n += images.dim().0;
    }
    Ok(sum / (n * IMAGE_CHANNELS * s * s).max(1) as f64)
}

fn write_text(path: &Path, text: &str) -> Result<(), TrainError> {
    fs_err::write(path, text).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// One split as the job reads it.
#[derive(Clone, Copy)]
pub struct SplitInput<'a> {
    pub truth: &'a Truth,
    pub images: &'a dyn ImageSource,
}

/// Runs the job; `on_event` sees the fit's progress.
pub fn run(
    config: &TrainConfig,
    train_split: SplitInput<'_>,
    validation_split: SplitInput<'_>,
    out_dir: &Path,
    on_event: &dyn Fn(FitEvent),
) -> Result<Report, TrainError> {
    fs_err::create_dir_all(out_dir).map_err(|source| TrainError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let size = config.fit.model.image_size;
    let (train, validation) = (train_split.truth, validation_split.truth);
    let (train_src, val_src) = (train_split.images, validation_split.images);
    let ckpt = checkpoint_path(out_dir);
    let mut trainer = Trainer::resume_or_new(config.fit.clone(), &ckpt)?;
    let started = Instant::now();
    trainer.fit(train_src, Some(val_src), Some(ckpt.as_path()), on_event)?;
    tracing::debug!(seconds = started.elapsed().as_secs_f64(), "fit done");
    let config_json = serde_json::to_string(config).expect("invariant: config serialises");
    checkpoint::save_weights(
        &out_dir.join("model.safetensors"),
        &trainer.model,
        &HashMap::from([("snakefarm".to_string(), config_json.clone())]),
    )?;

    let bs = config.fit.batch_size;
    let mean = mean_image(train_src, size)?;
    let mut foreground = ForegroundStats::new(
        fit::background(train_src, size)?,
        mean.mapv(|v| v as f32),
        ROBOT_THRESHOLD,
    );
    let (train_codes, train_mse) = encode_all(&mut trainer.model, train_src, bs, None)?;
    let (val_codes, val_mse) = encode_all(&mut trainer.model, val_src, bs, Some(&mut foreground))?;
    codes::write(
        &out_dir.join("codes.parquet"),
        &[
            CodeRows {
                split: "train",
                episode_index: &train.episode_index,
                frame_index: &train.frame_index,
                codes: train_codes.view(),
                head_pose: train.head_pose.view(),
            },
            CodeRows {
                split: "validation",
                episode_index: &validation.episode_index,
                frame_index: &validation.frame_index,
                codes: val_codes.view(),
                head_pose: validation.head_pose.view(),
            },
        ],
        &config_json,
    )?;

    let (train_eps, val_eps) = (train.episodes(), validation.episodes());
    let tv = SplitView {
        codes: train_codes.view(),
        head_pose: train.head_pose.view(),
        link_poses: train.link_poses.view(),
        action: train.action.view(),
        episodes: &train_eps,
    };
    let vv = SplitView {
        codes: val_codes.view(),
        head_pose: validation.head_pose.view(),
        link_poses: validation.link_poses.view(),
        action: validation.action.view(),
        episodes: &val_eps,
    };
    let probe = eval::probe(&tv, &vv);
    let dynamics = eval::dynamics(&tv, &vv);
    let neighbourhood =
        eval::neighbourhood(&tv, &vv, config.neighbourhood_queries, config.fit.seed);

    let head_t = train.head_pose.slice(ndarray::s![.., ..2]);
    let head_v = validation.head_pose.slice(ndarray::s![.., ..2]);
    let centre = predictor::bounding_box_centre(&head_t);
    let window = config.predictor.window;
    let mut prediction = Vec::new();
    let mut trajectory_plot = None;
    for &k in &config.horizons {
        let it = predictor::samples(&train_eps, window, k);
        let iv = predictor::samples(&val_eps, window, k);
        if it.is_empty() || iv.is_empty() {
            let split = if it.is_empty() { "train" } else { "validation" };
            return Err(TrainError::NoSamples {
                split,
                window,
                horizon: k,
            });
        }
        let model = Predictor::fit(&config.predictor, &train_codes.view(), &head_t, &it, k);
        let pred = model.predict(&val_codes.view(), &iv);
        let lstm_started = Instant::now();
        let lstm = LstmPredictor::fit(
            &config.lstm,
            Sequence {
                codes: train_codes.view(),
                commands: train.action.view(),
            },
            &head_t,
            &it,
            window,
            k,
        );
        let lstm_pred = lstm.predict(
            Sequence {
                codes: val_codes.view(),
                commands: validation.action.view(),
            },
            &iv,
        );
        tracing::debug!(
            horizon = k,
            seconds = lstm_started.elapsed().as_secs_f64(),
            "lstm fitted"
        );
        let b = predictor::baselines(&head_v, &iv, k, window, centre);
        let err = |p: &Array2<f32>| predictor::mean_error_cm(&p.view(), &b.truth.view());
        let paper = k == 3;
        prediction.push(PredictionRow {
            horizon_frames: k,
            horizon_s: k as f64 / config.fps,
            samples: iv.len(),
            model_cm: err(&pred),
            lstm_cm: err(&lstm_pred),
            predictor: if model.uses_mlp() {
                "linear + mlp"
            } else {
                "linear"
            }
            .to_string(),
            ridge: model.ridge(),
            room_centre_cm: err(&b.room_centre),
            current_position_cm: err(&b.current_position),
            constant_velocity_cm: err(&b.constant_velocity),
            paper_model_cm: paper.then_some(PAPER_MODEL_CM),
            paper_room_centre_cm: paper.then_some(PAPER_ROOM_CENTRE_CM),
            paper_current_position_cm: paper.then_some(PAPER_CURRENT_POSITION_CM),
        });
        if trajectory_plot.is_none() || k == 20 {
            // The samples of the first validation episode that has any.
            let first = val_eps
                .iter()
                .find(|e| e.contains(&iv[0]))
                .expect("invariant: samples lie in episodes")
                .clone();
            let rows: Vec<usize> = iv
                .iter()
                .enumerate()
                .filter(|(_, t)| first.contains(t))
                .map(|(i, _)| i)
                .collect();
            trajectory_plot = Some((
                k,
                b.truth.select(Axis(0), &rows),
                pred.select(Axis(0), &rows),
            ));
        }
    }

    let text = plots::font_available();
    let mut plot_names = Vec::new();
    let mut plot = |name: &str, result: Result<(), PlotError>| -> Result<(), TrainError> {
        result?;
        plot_names.push(name.to_string());
        Ok(())
    };
    let all_losses: Vec<f64> = trainer
        .history
        .iter()
        .flat_map(|e| e.batch_losses.iter().copied())
        .collect();
    let steps = trainer.history.first().map_or(1, |e| e.batch_losses.len());
    let val_curve: Vec<f64> = trainer.history.iter().map(|e| e.validation_mse).collect();
    plot(
        "loss.png",
        plots::loss_curves(&out_dir.join("loss.png"), &all_losses, steps, &val_curve),
    )?;
    let picks: Vec<usize> = (0..8).map(|i| i * validation.len() / 8).collect();
    let inputs = pick_frames(val_src, &picks, size)?;
    trainer.model.evaluate(&inputs.view());
    let outputs = trainer.model.reconstructions();
    plot(
        "reconstructions.png",
        plots::reconstructions(
            &out_dir.join("reconstructions.png"),
            &inputs.view(),
            &outputs.view(),
        ),
    )?;
    if let Some((k, truth, pred)) = &trajectory_plot {
        plot(
            "trajectory.png",
            plots::trajectory(
                &out_dir.join("trajectory.png"),
                &truth.view(),
                &pred.view(),
                *k,
            ),
        )?;
    }
    plot(
        "embedding.png",
        plots::embedding(&out_dir.join("embedding.png"), &val_codes.view(), &head_v),
    )?;
    plot(
        "distances.png",
        plots::distances(
            &out_dir.join("distances.png"),
            &val_codes.view(),
            &head_v,
            3000,
            config.fit.seed,
        ),
    )?;

    let total_samples: usize = trainer.history.iter().map(|e| e.samples).sum();
    let total_s: f64 = trainer.history.iter().map(|e| e.train_s).sum();
    let report = Report {
        prediction,
        probe,
        dynamics,
        neighbourhood,
        reconstruction_mse: ReconstructionMse {
            train: train_mse,
            validation: val_mse,
            mean_image_validation: mean_image_mse(&mean, val_src, size)?,
        },
        reconstruction: foreground.finish(),
        throughput: Throughput {
            train_samples_per_s: total_samples as f64 / total_s.max(1e-9),
            threads: config.threads,
            params: trainer.model.param_count(),
            macs_per_sample: trainer.model.macs_per_sample(),
        },
        frames: SplitSizes {
            train: train.len(),
            validation: validation.len(),
            train_episodes: train_eps.len(),
            validation_episodes: val_eps.len(),
            fps: config.fps,
        },
        fit: config.fit.clone(),
        predictor: config.predictor.clone(),
        epochs: trainer
            .history
            .iter()
            .map(|e| EpochSummary {
                epoch: e.epoch,
                train_loss: e.train_loss,
                train_mse: e.train_mse,
                validation_mse: e.validation_mse,
                samples_per_s: e.samples_per_s,
            })
            .collect(),
        plots: plot_names,
        plot_text: text,
    };
    write_text(
        &out_dir.join("report.json"),
        &(serde_json::to_string_pretty(&report).expect("invariant: report serialises") + "\n"),
    )?;
    write_text(&out_dir.join("report.md"), &report.markdown())?;
    Ok(report)
}
