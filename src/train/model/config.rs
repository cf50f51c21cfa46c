//! train: the autoencoder's shape — input size, encoder widths, code size, and the dense or keypoint
//! bottleneck — with the presets of the PyTorch peer and its validation.

use serde::{Deserialize, Serialize};

/// Colour channels of the input.
pub const IMAGE_CHANNELS: usize = 3;

/// Keypoints of [`ModelConfig::keypoint`]: 12 positions (24 coordinates) under a code of 25.
pub const KEYPOINTS: usize = 12;
/// Feature maps of the keypoint encoder's one convolution. On the quick preset (64², 8 epochs) 64 gave a
/// head-position probe R² of 0.972 and 0.975 (two seeds, with the whole-grid softmax), against 0.79–0.93 with 16, 0.81 with 32 and 0.945
/// with 128: the keypoint maps are linear combinations of these features, and more of them give each
/// keypoint a feature that singles out one part of the robot (the head's own colour).
pub const KEYPOINT_FEATURES: usize = 64;
/// Blob width of [`ModelConfig::keypoint`]: 0.05 of the half side, 1.6 px at 64².
pub const KEYPOINT_SIGMA: f32 = 0.05;
/// Initial logit scale of [`ModelConfig::keypoint`].
pub const KEYPOINT_TEMPERATURE: f32 = 10.0;
/// The colour difference from the background above which a pixel counts as the robot's, for
/// [`KeypointConfig::foreground_softmax`]: 4 levels of 255, above PNG's none and mild JPEG noise, far below the
/// robot's contrast with the floor.
pub const KEYPOINT_FOREGROUND_THRESHOLD: f32 = 4.0 / 255.0;
/// Decoder depth of [`ModelConfig::keypoint`].
pub const KEYPOINT_DECODER_LAYERS: usize = 2;
/// Width of the keypoint decoder's hidden layers.
pub const KEYPOINT_DECODER_WIDTH: usize = 32;
/// The first length of [`DecoderPositions::Kinematic`]'s chain, end to end, in image units (the image spans
/// 2): the quick and paper presets' snake, 1.75 m under a camera spanning 6.4 m. Learned from there.
pub const KINEMATIC_BODY_LENGTH: f32 = 2.0 * 1.75 / 6.4;

/// The keypoint bottleneck: a 1×1 convolution to `count` maps on the encoder's last grid, a spatial softmax
/// that turns each map into the expected position of what it responds to (Levine, Finn et al. 2016), a linear
/// layer from those `2·count` coordinates to the code, and, in the decoder, a linear layer back to `count`
/// positions drawn as Gaussian blobs that the transposed convolutions paint from, over a learned background
/// image (Jakab et al. 2018). The code is then a linear function of image positions — the property a linear
/// probe of the robot's pose measures — where the dense bottleneck has to learn position through a fully
/// connected layer from features that convolutions made translation-equivariant.
///
/// The encoder sees the frame minus the static background (the per-pixel median of training frames; the
/// camera is fixed) through bias-free convolutions without normalisation, so the empty floor gives exactly zero
/// features everywhere — the spatial softmax can only be drawn to the robot, not to the walls or to the border
/// effects of zero padding — and the softmax's logits are scaled by a learned temperature. Zero features still
/// weigh: over the whole grid the floor's cells keep a share of each keypoint's mass, so with
/// [`KeypointConfig::foreground_softmax`] (the default) the softmax runs over the robot's cells only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointConfig {
    pub count: usize,
    /// Standard deviation of the decoder's blobs in grid coordinates (the grid spans [−1, 1]).
    pub sigma: f32,
    /// Initial scale of the keypoint logits (learned).
    pub temperature: f32,
    /// Transposed convolutions of the decoder; its blobs are drawn on a grid of `image_size / 2^layers`.
    pub decoder_layers: usize,
    /// Each frame's softmax runs over the cells whose receptive field holds a pixel that differs from the
    /// background (by more than [`KEYPOINT_FOREGROUND_THRESHOLD`]), instead of over the whole grid. The floor's
    /// features are zero, so over the whole grid its hundreds of cells keep a share of every keypoint's mass
    /// that varies with how much of the robot a map responds to, and pulls every position towards the
    /// centre; over the robot's cells only, a keypoint is a weighted mean of robot positions and moves with
    /// it. Absent (older checkpoints): whole grid.
    #[serde(default)]
    pub foreground_softmax: bool,
    /// The decoder also draws a line segment of learned strength between every pair of its positions, at full
    /// resolution ([`crate::train::links`], AutoLink), over what its convolutions paint. Absent (older
    /// checkpoints): off.
    #[serde(default)]
    pub links: bool,
    /// With [`Self::links`], only consecutive positions are joined, into one open chain through the K
    /// positions in their order (the snake is one chain of links). Off (the default, left out of the JSON):
    /// every pair.
    #[serde(default, skip_serializing_if = "is_false")]
    pub chain: bool,
    /// Ties the decoder's positions to the encoder's keypoints: `tie / B · (h − f)` is added to the gradient of
    /// the decoder's positions `h` (`2K × B`), with the keypoints `f` held fixed — the gradient of
    /// `tie / 2B · ‖h − f‖²` through `h` alone. Without it the decoder is free to use a few of its positions
    /// and leave the rest idle. 0 (absent in older checkpoints): off.
    #[serde(default)]
    pub tie: f32,
    /// The colour difference from the background above which a pixel counts as the robot's for
    /// [`Self::foreground_softmax`], in [0, 1]; `None` (the default, left out of the JSON):
    /// [`KEYPOINT_FOREGROUND_THRESHOLD`]. Frames with sensor noise need it above the noise, or every cell
    /// counts as the robot's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foreground_threshold: Option<f32>,
    /// Weight of the concentration term `concentration / B · Σ Var`, the spread of each keypoint's softmax about
    /// its position, added to the encoder's gradient (not to the reported loss): each map is pushed to pick
    /// one place on the robot instead of the whole body. 0 (the default, left out of the JSON): off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub concentration: f32,
    /// Weight of the separation term `separation / B · Σ_k<l exp(−‖m_k − m_l‖² / 2σ²)` over the encoder's
    /// keypoints (σ the blobs' [`Self::sigma`]), added to the encoder's gradient (not to the reported loss):
    /// keypoints that coincide are pushed apart. 0 (the default, left out of the JSON): off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub separation: f32,
    /// The first `free` keypoints are left alone by [`Self::concentration`], [`Self::separation`] and
    /// [`Self::tie`], and [`Self::links`] join only the positions after them: they can stay where the squared
    /// error alone puts them (on the body's centroid and the head, which the code's position rests on) while
    /// the others are shaped to draw the body. 0 (the default, left out of the JSON): every keypoint.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub free: usize,
    /// The tie the other way: `pull / B · (f − h)` is added to the gradient of the encoder's keypoints `f`,
    /// with the decoder's positions `h` held fixed, so that keypoint i goes where the decoder draws position
    /// i (with [`DecoderPositions::Kinematic`], the same place along the body in every frame). 0 (the
    /// default, left out of the JSON): off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pull: f32,
    /// How the decoder's positions come from the code (the default, left out of the JSON: its linear layer's
    /// output).
    #[serde(default, skip_serializing_if = "DecoderPositions::is_linear")]
    pub positions: DecoderPositions,
    /// The first segment length of [`DecoderPositions::Kinematic`]'s chain, in image units; `None` (the
    /// default, left out of the JSON): [`KINEMATIC_BODY_LENGTH`] over the K − 1 segments.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segment_length: Option<f32>,
}

/// [`KeypointConfig::positions`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecoderPositions {
    /// The decoder's linear layer gives the K positions.
    #[default]
    Linear,
    /// One kinematic chain ([`crate::train::kinematic`]): the linear layer gives a root and K − 1
    /// directions, and position i is position i − 1 plus one learned segment length along the i-th
    /// direction, so that each position stands for the same place along the body in every frame.
    Kinematic,
    /// [`Self::Kinematic`] with the linear layer's root at the chain's centroid instead of at its position 0.
    KinematicCentred,
}

impl DecoderPositions {
    #[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
    fn is_linear(&self) -> bool {
        *self == DecoderPositions::Linear
    }
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_false(v: &bool) -> bool {
    !*v
}

impl KeypointConfig {
    /// The threshold of [`Self::foreground_softmax`] (see [`Self::foreground_threshold`]).
    #[must_use]
    pub fn support_threshold(&self) -> f32 {
        self.foreground_threshold
            .unwrap_or(KEYPOINT_FOREGROUND_THRESHOLD)
    }
}

/// The network's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Input side in pixels (square images).
    pub image_size: usize,
    /// Encoder widths, one stride-2 layer each; the decoder mirrors them.
    pub widths: Vec<usize>,
    /// Size of the code (the paper's N = 25).
    pub latent: usize,
    /// Two constant input planes with each pixel's x and y in [−1, 1] next to the colour channels
    /// ("CoordConv", Liu et al. 2018): convolutions are translation-equivariant, and these planes let the
    /// encoder turn *where* the robot is into code values that vary linearly with its position.
    #[serde(default)]
    pub coord_channels: bool,
    /// The keypoint bottleneck instead of the paper's dense one.
    #[serde(default)]
    pub keypoints: Option<KeypointConfig>,
}

/// A model shape that cannot be built.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ModelConfigError {
    #[error(
        "{layers} stride-2 layers do not fit a {size}×{size} input: the size must be a multiple of 2^{layers}"
    )]
    SizeNotDivisible { size: usize, layers: usize },
    #[error(
        "the model needs at least one layer, every width ≥ 1, a code of at least 1 value and, with keypoints, \
         at least one keypoint and a blob width > 0"
    )]
    Empty,
    #[error(
        "{free} free keypoints leave none of the {count} for the terms and links to shape: keep it below {count}"
    )]
    AllFree { free: usize, count: usize },
}

impl ModelConfig {
    /// The default 128² network of the PyTorch peer: widths 16-32-32-64-64-128-128, 1,042,012 parameters.
    #[must_use]
    pub fn paper(latent: usize) -> Self {
        ModelConfig {
            image_size: 128,
            widths: vec![16, 32, 32, 64, 64, 128, 128],
            latent,
            coord_channels: false,
            keypoints: None,
        }
    }

    /// The peer's `--small`: 64² input, widths 16-32-32-64-64-128 (the default net without its first layer).
    #[must_use]
    pub fn small(latent: usize) -> Self {
        ModelConfig {
            image_size: 64,
            widths: vec![16, 32, 32, 64, 64, 128],
            latent,
            coord_channels: false,
            keypoints: None,
        }
    }

    /// The keypoint network: one stride-2 layer of [`KEYPOINT_FEATURES`] feature maps (the softmax runs on a
    /// grid of half the input side), [`KEYPOINTS`] keypoints, a decoder of [`KEYPOINT_DECODER_LAYERS`]
    /// transposed convolutions.
    #[must_use]
    pub fn keypoint(image_size: usize, latent: usize) -> Self {
        ModelConfig {
            image_size,
            widths: vec![KEYPOINT_FEATURES],
            latent,
            coord_channels: false,
            keypoints: Some(KeypointConfig {
                count: KEYPOINTS,
                sigma: KEYPOINT_SIGMA,
                temperature: KEYPOINT_TEMPERATURE,
                decoder_layers: KEYPOINT_DECODER_LAYERS,
                foreground_softmax: true,
                links: false,
                chain: false,
                tie: 0.0,
                foreground_threshold: None,
                concentration: 0.0,
                separation: 0.0,
                free: 0,
                pull: 0.0,
                positions: DecoderPositions::Linear,
                segment_length: None,
            }),
        }
    }

    /// The network for `image_size` 128 (paper) or 64 (small); other sizes keep 7 layers' worth of halving.
    #[must_use]
    pub fn for_image_size(image_size: usize, latent: usize) -> Self {
        if image_size == 64 {
            Self::small(latent)
        } else {
            ModelConfig {
                image_size,
                ..Self::paper(latent)
            }
        }
    }

    /// Whether the keypoint softmax runs over the robot's cells only ([`KeypointConfig::foreground_softmax`]).
    #[must_use]
    pub fn foreground_softmax(&self) -> bool {
        self.keypoints
            .as_ref()
            .is_some_and(|k| k.foreground_softmax)
    }

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        if self.widths.is_empty()
            || self.widths.contains(&0)
            || self.latent == 0
            || self.image_size == 0
            || self.keypoints.as_ref().is_some_and(|k| {
                k.count == 0
                    || k.sigma.is_nan()
                    || k.sigma <= 0.0
                    || k.temperature.is_nan()
                    || k.temperature <= 0.0
                    || k.decoder_layers == 0
                    || k.segment_length
                        .is_some_and(|l| !(l > 0.0 && l.is_finite()))
                    || [k.tie, k.concentration, k.separation, k.pull]
                        .iter()
                        .any(|w| !(*w >= 0.0 && w.is_finite()))
            })
        {
            return Err(ModelConfigError::Empty);
        }
        if let Some(k) = self.keypoints.as_ref().filter(|k| k.free >= k.count) {
            return Err(ModelConfigError::AllFree {
                free: k.free,
                count: k.count,
            });
        }
        let layers = self
            .widths
            .len()
            .max(self.keypoints.as_ref().map_or(0, |k| k.decoder_layers));
        if layers >= usize::BITS as usize || !self.image_size.is_multiple_of(1 << layers) {
            return Err(ModelConfigError::SizeNotDivisible {
                size: self.image_size,
                layers,
            });
        }
        Ok(())
    }

    /// Channels the encoder sees: the three colours, plus the coordinate planes when asked.
    #[must_use]
    pub fn input_channels(&self) -> usize {
        IMAGE_CHANNELS + if self.coord_channels { 2 } else { 0 }
    }

    /// Side of the innermost grid of the encoder.
    #[must_use]
    pub(crate) fn bottom_size(&self) -> usize {
        self.image_size >> self.widths.len()
    }
}
