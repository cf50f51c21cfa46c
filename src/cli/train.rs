//! `snakefarm train`: fit the autoencoder and the predictor on a dataset and write the report.

use std::cell::RefCell;
use std::path::PathBuf;

use anyhow::Context as _;
use clap::builder::TypedValueParser as _;
use indicatif::ProgressBar;
use snakefarm::convert::Split;
use snakefarm::dataset::Dataset;
use snakefarm::layout::columns::camera_column;
use snakefarm::train::adam::AdamConfig;
use snakefarm::train::background::BackgroundMode;
use snakefarm::train::data::{image_feature, open_split};
use snakefarm::train::experiment::SplitInput;
use snakefarm::train::experiment::{self, TrainConfig};
use snakefarm::train::fit::{FitConfig, FitEvent};
use snakefarm::train::lstm::LstmConfig;
use snakefarm::train::model::{
    DecoderPositions, KEYPOINT_SIGMA, KEYPOINT_TEMPERATURE, KEYPOINTS, ModelConfig,
};
use snakefarm::train::predictor::PredictorConfig;

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The dataset directory written by `snakefarm convert` (train and validation splits).
    pub dataset: PathBuf,
    /// Directory for model.safetensors, checkpoint.safetensors, codes.parquet, report.json, report.md and the
    /// plots. A checkpoint already there with the same settings is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// Passes over the training split.
    #[arg(long, default_value_t = 10)]
    pub epochs: usize,
    /// Size of the code (the paper's N = 25).
    #[arg(long, default_value_t = 25, value_parser = super::values::at_least_one)]
    pub latent: usize,
    /// Input side in pixels: 128 is the paper's network (7 layers), 64 the small one (6 layers, frames
    /// area-averaged 2×2).
    #[arg(long, default_value_t = 128, value_parser = clap::builder::PossibleValuesParser::new(["64", "128"]).map(|s| s.parse::<usize>().expect("invariant: listed values are numbers")))]
    pub image_size: usize,
    /// Worker threads (one rayon pool for decoding and training). The results do not depend on it.
    #[arg(long, short = 'j', default_value_t = 2, value_parser = super::values::at_least_one)]
    pub jobs: usize,
    /// Frames per optimiser step.
    #[arg(long, default_value_t = 64, value_parser = super::values::at_least_one)]
    pub batch_size: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 1e-3, value_parser = super::values::positive_f32)]
    pub lr: f32,
    /// Seeds the initial weights, the shuffles and the predictor.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Prediction horizons in frames, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [3, 20, 40])]
    pub horizons: Vec<usize>,
    /// Frames of each split used for the per-epoch reconstruction MSE (0: all).
    #[arg(long, default_value_t = 2000)]
    pub eval_frames: usize,
    /// Extra weight of the robot's pixels in the training loss: a pixel's squared error counts
    /// 1 + W·(its largest colour difference from the empty arena, the per-pixel median of training frames).
    /// The robot covers under 1 % of the frame: with plain MSE (0, the default) the reconstructions show mostly
    /// floor; 50 makes them show where the snake is (a robot-coloured patch: on the quick preset with keypoints,
    /// seed 0, the foreground error falls to 0.485 of the mean image's, robot IoU 0.133) but lowers the linear
    /// probe (0.990 to 0.939) and the predictor, so it is not the default.
    #[arg(long, default_value_t = 0.0, value_parser = super::values::non_negative_f32)]
    pub foreground_weight: f32,
    /// Extra weight of the robot's pixels in the decoder's loss alone: the decoder (everything after the code)
    /// descends a squared error where a pixel counts 1 + W·(the larger of the input's and the reconstruction's
    /// largest colour difference from the empty arena), while the gradient that reaches the code, and so the
    /// encoder, stays the plain MSE's. The decoder learns to draw the robot; the encoder is not asked to
    /// change the code for it. 0 (the default) turns it off. Exclusive with --foreground-weight. On the quick
    /// preset (keypoints, 8 epochs, seed 0) 50 lowered the head-position probe R² from 0.990 to 0.816 (the
    /// encoder's plain gradient still flows through the decoder, which now learns something else) and drew no
    /// robot pixel past the report's threshold (robot_iou 0.000), so it is not the default.
    #[arg(long, default_value_t = 0.0, value_parser = super::values::non_negative_f32)]
    pub decoder_foreground_weight: f32,
    /// Epochs after --epochs in which only the decoder learns: the encoder's weights, and so the code and
    /// everything the report measures on it (probes, predictors), stay as --epochs left them, while the
    /// decoder is trained again on the loss --refit-foreground-weight sets, to draw the robot from that code.
    /// 0 (the default) turns it off. On the quick preset (keypoints, 8 epochs, seeds 0–2) 4 epochs lower the
    /// report's foreground error to 0.46–0.47 of the mean image's with the code unchanged, but what they draw
    /// is a robot-coloured blob where the snake is, not its shape (robot_iou 0.13).
    #[arg(long, default_value_t = 0)]
    pub refit_decoder_epochs: usize,
    /// Extra weight of the robot's pixels in the loss of the --refit-decoder-epochs (as --foreground-weight;
    /// 0 = plain MSE).
    #[arg(long, default_value_t = 50.0, value_parser = super::values::non_negative_f32)]
    pub refit_foreground_weight: f32,
    /// Give the encoder two extra input planes holding each pixel's x and y (CoordConv), meant to turn where
    /// the robot is into code values that vary linearly with its position. Off by default: the network is
    /// then exactly the PyTorch peer's (its state dict loads there), and in our 8-epoch runs the planes did
    /// not raise the linear probe.
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub coord_channels: bool,
    /// The bottleneck between encoder and decoder. `dense`: the paper's — a fully connected layer from the
    /// last grid's features to the code; the network of the PyTorch peer. `keypoints`: the frame minus the
    /// empty arena goes through one stride-2 convolution of 64 maps (no normalisation, so the floor gives zero features),
    /// a spatial softmax over the cells that see the robot turns each of `--keypoints` feature maps into the
    /// expected image position of what it responds to, a linear layer maps those positions to the code, and the decoder paints from Gaussian
    /// blobs at positions decoded from the code, over a learned image of the empty arena. Its code is linear in
    /// image positions, which is what a linear probe of the robot's pose asks for.
    #[arg(long, value_enum, default_value = "dense")]
    pub bottleneck: BottleneckArg,
    /// Encoder widths, one 4×4 stride-2 convolution each, comma-separated (the decoder mirrors them). Default:
    /// the PyTorch peer's 16,32,32,64,64,128,128 at 128² (16,32,32,64,64,128 at 64²) for `dense`, 64 for
    /// `keypoints`.
    #[arg(long, value_delimiter = ',')]
    pub widths: Option<Vec<usize>>,
    /// Keypoints of the `keypoints` bottleneck (each gives 2 coordinates; keep 2·N ≤ --latent).
    #[arg(long, default_value_t = KEYPOINTS, value_parser = super::values::at_least_one)]
    pub keypoints: usize,
    /// Standard deviation of the decoder's blobs for the `keypoints` bottleneck, in image units (the
    /// image spans −1 … 1, so 0.05 is 1.6 px at 64²).
    #[arg(long, default_value_t = KEYPOINT_SIGMA, value_parser = super::values::positive_f32)]
    pub keypoint_sigma: f32,
    /// Initial scale of the keypoint logits for the `keypoints` bottleneck (learned from there). 50 instead
    /// of 10 made the earlier whole-grid softmax worse (probe R² 0.86 against 0.97 on the quick preset), and
    /// 30 makes the softmax over the robot's cells worse (0.973 against 0.990).
    #[arg(long, default_value_t = KEYPOINT_TEMPERATURE, value_parser = super::values::positive_f32)]
    pub keypoint_temperature: f32,
    /// Run each keypoint's softmax over the cells that see the robot only (whose receptive field holds a
    /// pixel that differs from the empty arena), not over the whole grid, where the floor keeps part of
    /// every keypoint's mass and pulls it towards the image centre. `false` gives the earlier network.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub foreground_softmax: bool,
    /// The colour difference from the empty arena, in levels of 255, above which a pixel counts as the
    /// robot's for --foreground-softmax (default 4: above PNG's none and mild JPEG noise, far below the
    /// robot's contrast). Frames with sensor noise need it well above the noise (the randomised preset's is
    /// up to 4 levels: 16), or every cell counts as the robot's and the keypoints follow the noise.
    #[arg(long, value_name = "LEVELS", value_parser = super::values::positive_f32)]
    pub keypoint_foreground_threshold: Option<f32>,
    /// With the `keypoints` bottleneck, the decoder also draws line segments between its decoded positions,
    /// each with a learned strength, width and colour, at full resolution over what its convolutions paint
    /// (AutoLink, He et al. 2022): a decoder that can draw a one-pixel-wide robot from sub-pixel positions,
    /// where the convolutions from a grid of a quarter of the side paint a blur. `true`: a segment between
    /// every pair; `chain`: one open chain through the positions in their order (segment i joins positions i
    /// and i + 1), as the snake is one chain of links. Off by default: on the quick preset neither draws more
    /// of the robot (IoU 0.133 and 0.135 against 0.135) and both cost the code (probe R² 0.978 and 0.977
    /// against 0.990), because the encoder's keypoints all gather at the body's centroid; with --keypoint-tie
    /// 1e-4 the chain reaches an IoU of 0.189 at a probe of 0.571, and 0.280 at 0.464 with --coord-channels
    /// true (docs/experiments.md).
    #[arg(long, value_enum, default_value_t = LinksArg::False)]
    pub keypoint_links: LinksArg,
    /// With the `keypoints` bottleneck, pull the decoder's positions towards the encoder's keypoints with this
    /// weight (the keypoints held fixed); 0, the default, leaves the decoder free. On the quick preset (with
    /// --keypoint-links true) 1e-4 makes the decoder use all its positions and the encoder spread its
    /// keypoints along the body (robot IoU 0.135 → 0.195, 0.274 with --coord-channels true, 0.224 with
    /// --keypoint-separation 1e-5 at a probe R² of 0.907), but the keypoints no longer stand for the same part
    /// of the body in every frame, and the head-position probe falls (R² 0.990 → 0.677, 0.415;
    /// docs/experiments.md).
    #[arg(long, default_value_t = 0.0, value_parser = super::values::non_negative_f32)]
    pub keypoint_tie: f32,
    /// With the `keypoints` bottleneck, the weight of a concentration term on the encoder: the spread of each
    /// keypoint's softmax about its position, so that each map picks one place on the robot rather than the
    /// whole body (Zhang et al. 2018). 0, the default: off. On the quick preset it costs the code and draws
    /// nothing more: alone (1e-4) every keypoint lands on the same spot (head-position probe R² 0.990 → 0.365);
    /// with --keypoint-separation they spread along the body but follow no part of it (0.49; docs/experiments.md).
    #[arg(long, default_value_t = 0.0, value_parser = super::values::non_negative_f32)]
    pub keypoint_concentration: f32,
    /// With the `keypoints` bottleneck, the weight of a separation term on the encoder's keypoints,
    /// `Σ exp(−d² / 2σ²)` over every pair (σ = --keypoint-sigma), so that keypoints that coincide are pushed
    /// apart (Zhang et al. 2018). 0, the default: off. On the quick preset 1e-6 or 1e-5 spreads the keypoints
    /// from the body's centroid over four or five of its links, but each follows its link loosely, the
    /// head-position probe falls (R² 0.990 → 0.93, 0.92) and the reconstructions barely change (IoU 0.134 →
    /// 0.151, 0.133; docs/experiments.md).
    #[arg(long, default_value_t = 0.0, value_parser = super::values::non_negative_f32)]
    pub keypoint_separation: f32,
    /// With the `keypoints` bottleneck, leave the first N keypoints alone: --keypoint-concentration,
    /// --keypoint-separation and --keypoint-tie act on the others only, and --keypoint-links joins only the
    /// decoder's positions after the first N. Those N stay where the squared error alone puts them (on the
    /// body's centroid and the head, which the code's position rests on) while the others are shaped to draw
    /// the body. 0, the default: every keypoint. Must be below --keypoints. On the quick preset it does not
    /// keep the head: with --keypoint-separation 1e-5 on the other six, --free-keypoints 6 gives a probe R² of
    /// 0.887 (0.919 with separation on all twelve), because all the keypoints are drawn from the same features
    /// (docs/experiments.md).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub free_keypoints: usize,
    /// With the `keypoints` bottleneck, pull the encoder's keypoints towards the decoder's positions with this
    /// weight (the positions held fixed): --keypoint-tie the other way, so that keypoint i goes where the
    /// decoder draws position i. 0, the default: off. With --keypoint-positions kinematic on the quick preset,
    /// 1e-4 gathers the keypoints on one link (probe R² 0.866; docs/experiments.md).
    #[arg(long, default_value_t = 0.0, value_parser = super::values::non_negative_f32)]
    pub keypoint_pull: f32,
    /// With the `keypoints` bottleneck, how the decoder's positions come from the code. `linear` (the
    /// default): its linear layer gives them. `kinematic`: they are one kinematic chain, the linear layer
    /// giving a root and a direction per segment and position i lying one learned segment length from
    /// position i − 1, so that each position stands for the same place along the body in every frame (the
    /// first length is the presets' snake's, 1.75 m under the 6.4 m camera). With --keypoint-links chain the
    /// segments are drawn. `kinematic-centred`: the same chain, the linear layer's root at its centroid
    /// instead of at position 0. On the quick preset the chain does not find the body (probe R² 0.912, robot IoU
    /// 0.136, with --keypoint-links chain; docs/experiments.md).
    #[arg(long, value_enum, default_value_t = PositionsArg::Linear)]
    pub keypoint_positions: PositionsArg,
    /// The first segment length of --keypoint-positions kinematic, in image units (the image spans 2); it is
    /// learned from there. Default: the presets' snake (1.75 m of the 6.4 m view) over the K − 1 segments.
    #[arg(long, value_parser = super::values::positive_f32)]
    pub keypoint_segment_length: Option<f32>,
    /// The camera to train on: reads the image feature `observation.images.NAME` of a dataset converted from
    /// a run with several cameras (`generate --cameras overhead,head` gives `overhead` and `head`). Default:
    /// the dataset's `observation.image` when it has one, else its only image feature; a dataset with several
    /// and no `observation.image` needs this or --image-feature (the error lists them).
    #[arg(long, value_name = "NAME", conflicts_with = "image_feature")]
    pub camera: Option<String>,
    /// The image feature to train on, by its full key (`observation.image`, `observation.images.head`, …);
    /// see --camera for the default.
    #[arg(long, value_name = "KEY")]
    pub image_feature: Option<String>,
    /// The empty scene each frame is seen against. `dataset` (the default): the frames as they are, and the
    /// empty arena is the per-pixel median of training frames, right for a fixed arena and camera. `episode`:
    /// every frame, in training, evaluation and codes.parquet alike, is shown as its difference from its own
    /// episode's per-pixel median (255 evenly spaced frames of that episode; images only, so a validation
    /// episode's comes from its own frames) over a uniform grey, for datasets whose scene is drawn per
    /// episode (`generate --randomise`, `--preset randomised`). The reconstructions, and the report's
    /// reconstruction errors, are then of those frames. On the randomised preset's groups, with
    /// --keypoint-foreground-threshold 16 for its sensor noise, it keeps the keypoint code for every group
    /// but the camera (probe R² 0.944 against −2.00 for appearance alone; a camera drawn per episode still
    /// breaks it: docs/experiments.md).
    #[arg(long, value_enum, default_value = "dataset")]
    pub background: BackgroundArg,
    /// Rows held in the loader's shuffle buffer (episodes are shuffled across shards, then rows drawn at
    /// random from the buffer). More mixes better and holds more compressed frames in memory.
    #[arg(long, default_value_t = 8192, value_parser = super::values::at_least_one)]
    pub shuffle_buffer: usize,
}

/// The backgrounds of `--background`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackgroundArg {
    Dataset,
    Episode,
}

impl From<BackgroundArg> for BackgroundMode {
    fn from(arg: BackgroundArg) -> Self {
        match arg {
            BackgroundArg::Dataset => BackgroundMode::Dataset,
            BackgroundArg::Episode => BackgroundMode::Episode,
        }
    }
}

/// What `--keypoint-links` draws: nothing, a segment between every pair of positions, or one chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LinksArg {
    False,
    True,
    Chain,
}

/// The decoder's positions of `--keypoint-positions`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PositionsArg {
    Linear,
    Kinematic,
    KinematicCentred,
}

/// The two bottlenecks of `--bottleneck`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BottleneckArg {
    Dense,
    Keypoints,
}

fn model_config(args: &TrainArgs) -> ModelConfig {
    let base = match args.bottleneck {
        BottleneckArg::Dense => ModelConfig::for_image_size(args.image_size, args.latent),
        BottleneckArg::Keypoints => {
            let mut config = ModelConfig::keypoint(args.image_size, args.latent);
            if let Some(kp) = config.keypoints.as_mut() {
                kp.count = args.keypoints;
                kp.sigma = args.keypoint_sigma;
                kp.temperature = args.keypoint_temperature;
                kp.foreground_softmax = args.foreground_softmax;
                kp.links = args.keypoint_links != LinksArg::False;
                kp.chain = args.keypoint_links == LinksArg::Chain;
                kp.tie = args.keypoint_tie;
                kp.concentration = args.keypoint_concentration;
                kp.separation = args.keypoint_separation;
                kp.free = args.free_keypoints;
                kp.pull = args.keypoint_pull;
                kp.segment_length = args.keypoint_segment_length;
                kp.positions = match args.keypoint_positions {
                    PositionsArg::Linear => DecoderPositions::Linear,
                    PositionsArg::Kinematic => DecoderPositions::Kinematic,
                    PositionsArg::KinematicCentred => DecoderPositions::KinematicCentred,
                };
                kp.foreground_threshold = args.keypoint_foreground_threshold.map(|l| l / 255.0);
            }
            config
        }
    };
    ModelConfig {
        coord_channels: args.coord_channels,
        widths: args.widths.clone().unwrap_or(base.widths.clone()),
        ..base
    }
}

/// Files `train` writes into `--out`: a directory holding one of them is an earlier run's (resumed or
/// replaced); a non-empty one holding none is someone else's.
const OUT_FILES: [&str; 4] = [
    "checkpoint.safetensors",
    "model.safetensors",
    "report.json",
    "codes.parquet",
];

/// `--out` must not be (or be inside, or hold) the dataset, nor an unrelated non-empty directory.
fn check_out(out: &std::path::Path, dataset: &std::path::Path) -> anyhow::Result<()> {
    let dataset_abs = fs_err::canonicalize(dataset)?;
    let Ok(out_abs) = fs_err::canonicalize(out) else {
        // Does not exist yet (created by the run): it must not be inside the dataset either.
        let parent = out.parent().filter(|p| !p.as_os_str().is_empty());
        let parent_abs = fs_err::canonicalize(parent.unwrap_or(std::path::Path::new(".")));
        if parent_abs.is_ok_and(|p| p.starts_with(&dataset_abs)) {
            return Err(super::usage(anyhow::anyhow!(
                "cannot write {}: it is inside the dataset {}; choose another --out",
                out.display(),
                dataset.display()
            )));
        }
        return Ok(());
    };
    if out_abs.starts_with(&dataset_abs) || dataset_abs.starts_with(&out_abs) {
        return Err(super::usage(anyhow::anyhow!(
            "cannot write {}: it is the dataset {} or overlaps it; choose another --out",
            out.display(),
            dataset.display()
        )));
    }
    if !out_abs.is_dir() {
        return Err(super::usage(anyhow::anyhow!(
            "cannot write {}: it is not a directory",
            out.display()
        )));
    }
    let mut entries = fs_err::read_dir(&out_abs)?.peekable();
    let ours = OUT_FILES.iter().any(|f| out_abs.join(f).exists());
    if entries.peek().is_some() && !ours {
        return Err(super::usage(anyhow::anyhow!(
            "cannot write {}: it is not empty and holds no earlier training run (none of {}); choose another --out",
            out.display(),
            OUT_FILES.join(", ")
        )));
    }
    Ok(())
}

#[allow(
    clippy::needless_pass_by_value,
    reason = "every verb's run takes its Args by value"
)]
pub fn run(args: TrainArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    if args.jobs == 0 {
        return Err(super::usage(anyhow::anyhow!("--jobs must be at least 1")));
    }
    super::require_input(&args.dataset)?;
    check_out(&args.out, &args.dataset)?;
    let dataset = Dataset::open(&args.dataset)
        .with_context(|| format!("cannot open the dataset {}", args.dataset.display()))?;
    let asked = args
        .camera
        .as_deref()
        .map(camera_column)
        .or_else(|| args.image_feature.clone());
    let image = image_feature(&dataset, asked.as_deref()).map_err(super::usage)?;
    tracing::info!(image_feature = %image, "training on");
    let config = TrainConfig {
        fit: FitConfig {
            model: model_config(&args),
            adam: AdamConfig {
                lr: args.lr,
                ..AdamConfig::default()
            },
            epochs: args.epochs,
            batch_size: args.batch_size,
            seed: args.seed,
            eval_frames: args.eval_frames,
            foreground_weight: args.foreground_weight,
            decoder_foreground_weight: args.decoder_foreground_weight,
            refit_decoder_epochs: args.refit_decoder_epochs,
            refit_foreground_weight: args.refit_foreground_weight,
            image_feature: image.clone(),
            background: args.background.into(),
        },
        predictor: PredictorConfig {
            seed: args.seed,
            ..PredictorConfig::default()
        },
        lstm: LstmConfig {
            seed: args.seed,
            ..LstmConfig::default()
        },
        horizons: args.horizons.clone(),
        fps: f64::from(dataset.fps().unwrap_or(20)),
        neighbourhood_queries: 1000,
        threads: args.jobs,
    };
    config.fit.validate().map_err(super::usage)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs)
        .build()
        .context("cannot start the thread pool")?;
    pool.install(|| {
        let size = config.fit.model.image_size;
        let mut train = open_split(
            &dataset,
            Split::Train,
            size,
            &image,
            args.shuffle_buffer,
            &pool,
        )
        .context("cannot read the train split")?;
        let mut validation = open_split(
            &dataset,
            Split::Validation,
            size,
            &image,
            args.shuffle_buffer,
            &pool,
        )
        .context("cannot read the validation split")?;
        if config.fit.background == BackgroundMode::Episode {
            tracing::info!("estimating each episode's background from its frames");
        }
        for split in [&mut train, &mut validation] {
            split
                .see_against(config.fit.background)
                .context("cannot estimate the episodes' backgrounds")?;
        }
        tracing::info!(
            train = train.truth.len(),
            validation = validation.truth.len(),
            "splits opened (images are streamed)"
        );
        let bar: RefCell<Option<ProgressBar>> = RefCell::new(None);
        let on_event = |event: FitEvent| match event {
            FitEvent::EpochStart { epoch, batches } => {
                let b = super::progress_bar(global, batches as u64, "batches");
                let total = args.epochs + args.refit_decoder_epochs;
                b.set_message(if epoch > args.epochs {
                    format!("epoch {epoch}/{total} (decoder only)")
                } else {
                    format!("epoch {epoch}/{total}")
                });
                *bar.borrow_mut() = Some(b);
            }
            FitEvent::Step {
                loss,
                samples_per_s,
            } => {
                if let Some(b) = bar.borrow().as_ref() {
                    b.inc(1);
                    b.set_message(format!("loss {loss:.5}, {samples_per_s:.0} samples/s"));
                }
            }
            FitEvent::EpochEnd {
                epoch,
                train_loss,
                validation_mse,
            } => {
                if let Some(b) = bar.borrow_mut().take() {
                    b.finish_and_clear();
                }
                tracing::info!(epoch, train_loss, validation_mse, "epoch done");
            }
        };
        let report = experiment::run(
            &config,
            SplitInput {
                truth: &train.truth,
                images: &train.images,
            },
            SplitInput {
                truth: &validation.truth,
                images: &validation.images,
            },
            &args.out,
            &on_event,
        )
        .with_context(|| format!("training into {}", args.out.display()))?;
        super::emit(
            global,
            &serde_json::to_string_pretty(&report).expect("invariant: report serialises"),
        );
        Ok(Outcome::Ok)
    })
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::super::{Cli, Command};
    use super::*;

    /// `snakefarm train` of the keypoint network with `extra` after its required arguments.
    fn parse(extra: &[&str]) -> Result<Cli, clap::Error> {
        let base = [
            "snakefarm",
            "train",
            "ds",
            "--out",
            "m",
            "--bottleneck",
            "keypoints",
        ];
        Cli::try_parse_from(base.iter().chain(extra))
    }

    fn links_of(extra: &[&str]) -> (bool, bool) {
        let cli = parse(extra).expect("the command line parses");
        let Command::Train(args) = cli.command else {
            panic!("a train command")
        };
        let kp = model_config(&args).keypoints.expect("the keypoint network");
        (kp.links, kp.chain)
    }

    #[test]
    fn keypoint_links_takes_true_false_and_chain() {
        assert_eq!(links_of(&[]), (false, false));
        assert_eq!(links_of(&["--keypoint-links", "false"]), (false, false));
        assert_eq!(links_of(&["--keypoint-links", "true"]), (true, false));
        assert_eq!(links_of(&["--keypoint-links", "chain"]), (true, true));
        let err = parse(&["--keypoint-links", "every"]).expect_err("an unknown value is refused");
        assert_eq!(err.kind(), clap::error::ErrorKind::InvalidValue);
    }

    #[test]
    fn free_keypoints_reach_the_model_and_must_leave_some_to_shape() {
        use snakefarm::train::model::ModelConfigError;
        let config = |extra: &[&str]| {
            let cli = parse(extra).expect("the command line parses");
            let Command::Train(args) = cli.command else {
                panic!("a train command")
            };
            model_config(&args)
        };
        let kp = |c: ModelConfig| c.keypoints.expect("the keypoint network").free;
        assert_eq!(kp(config(&[])), 0);
        assert_eq!(kp(config(&["--free-keypoints", "6"])), 6);
        assert!(config(&["--free-keypoints", "6"]).validate().is_ok());
        assert_eq!(
            config(&["--free-keypoints", "12"]).validate(),
            Err(ModelConfigError::AllFree {
                free: 12,
                count: 12
            })
        );
    }
}
