//! train: the paper's convolutional autoencoder — L × (4×4 stride-2 conv + BatchNorm + LeakyReLU 0.2) down to
//! a small grid, a linear bottleneck to the code, and the mirrored decoder (linear + BN + LeakyReLU, L transposed
//! convolutions, sigmoid) — with its forward and backward passes; or the same convolutions around a keypoint
//! bottleneck ([`KeypointConfig`]). Reads image batches (NCHW in [0, 1]), writes reconstructions, codes, the
//! MSE loss and parameter gradients.
//!
//! With the dense bottleneck it is the network of `../shared/peers/torch_ae.py` layer for layer, with the same
//! state-dict names and tensor layouts, so `model.safetensors` loads into that PyTorch model. Activations are stored channel-major
//! (`C × [B·H·W]`), which makes every convolution one GEMM per slab of samples and every BatchNorm channel one
//! contiguous row. All buffers are kept between steps and only re-made when the batch size changes.

use ndarray::{Array2, ArrayView2, ArrayView4, ArrayViewMut2, s};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::conv::{Conv2d, ConvTranspose2d};
use super::keypoints::{GaussianMaps, SpatialSoftmax, foreground_cells};
use super::kinematic::Kinematic;
use super::linear::Linear;
use super::links::Links;
use super::norm::BnLeaky;
use super::param::Param;

mod config;
mod pass;
mod state;

pub use config::{
    DecoderPositions, IMAGE_CHANNELS, KEYPOINT_DECODER_LAYERS, KEYPOINT_DECODER_WIDTH,
    KEYPOINT_FEATURES, KEYPOINT_FOREGROUND_THRESHOLD, KEYPOINT_SIGMA, KEYPOINT_TEMPERATURE,
    KEYPOINTS, KINEMATIC_BODY_LENGTH, KeypointConfig, ModelConfig, ModelConfigError,
};

/// One resolution level's activations: `z` (pre-activation, then x̂ after BatchNorm), `a` (activation) and `g`
/// (the gradient with respect to `a`, then `z`).
#[derive(Debug, Clone)]
struct Level {
    z: Array2<f32>,
    a: Array2<f32>,
    g: Array2<f32>,
}

impl Level {
    fn new(channels: usize, n: usize) -> Self {
        Level {
            z: Array2::zeros((channels, n)),
            a: Array2::zeros((channels, n)),
            g: Array2::zeros((channels, n)),
        }
    }
}

/// Every activation and gradient buffer of one batch size.
#[derive(Debug, Clone)]
struct Buffers {
    batch: usize,
    x: Array2<f32>,
    /// Keypoints only: the encoder's input, `x` minus the static background.
    xin: Array2<f32>,
    /// Keypoints with [`KeypointConfig::foreground_softmax`] only: the softmax grid's cells that see the robot,
    /// `[B·s·s]`.
    support: Vec<bool>,
    enc: Vec<Level>,
    feat: Array2<f32>,
    dfeat: Array2<f32>,
    code: Array2<f32>,
    dcode: Array2<f32>,
    h: Array2<f32>,
    dh: Array2<f32>,
    /// With [`KeypointConfig::positions`] `Kinematic`: the decoder's linear layer's output (the chain's root and
    /// directions, from which `h` is drawn) and its gradient; empty otherwise.
    raw: Array2<f32>,
    draw: Array2<f32>,
    /// Keypoints only: the keypoint logits (`z`) and their gradient (`g`), `K × [B·s·s]`.
    logits: Level,
    /// `dec[0]` is the level after the decoder's linear layer (keypoints: the Gaussian maps, in `a`); `dec[j]` for j ≥ 1 follows transposed conv j − 1.
    dec: Vec<Level>,
    /// Sigmoid output; its gradient buffer holds ∂L/∂logit.
    y: Array2<f32>,
    dy: Array2<f32>,
    /// Per-pixel loss weight `[B·H·W]` (all ones without a [`LossWeighting`]).
    weight: Vec<f32>,
    /// With [`WeightedPart::Decoder`] only: ∂(plain MSE)/∂logit, the gradient the code receives (`dy` holds
    /// the weighted one); empty otherwise.
    dy_plain: Array2<f32>,
    /// The last pass's weighted squared error.
    objective: f64,
}

/// Foreground-weighted reconstruction loss: the camera is fixed, so the static `background` (e.g. the per-pixel
/// median of training frames) is known, and a pixel's squared error is weighted by
/// `1 + foreground_weight · max_c |x_c − background_c|`. The robot covers well under 1 % of the frame; with plain
/// MSE the network learns the floor and blurs the robot away, which is exactly what the representation must
/// not lose. Reported losses stay plain MSE; only the gradient is weighted.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LossWeighting {
    /// `[3, H, W]` in [0, 1].
    pub background: ndarray::Array3<f32>,
    pub foreground_weight: f32,
    /// Which parameters the weighted loss trains (see [`WeightedPart`]).
    pub part: WeightedPart,
}

/// The parameters a [`LossWeighting`] applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightedPart {
    /// Every parameter descends the weighted loss (the encoder through the code too).
    Network,
    /// Only the decoder (everything after the code: the decoder's linear layer, its normalisation, its
    /// transposed convolutions and the keypoint network's learned background) descends the weighted loss; the
    /// gradient that reaches the code, and so every encoder parameter, is the plain MSE's, exactly as without
    /// the weighting. The weighted part's gradient stops at the code: the decoder learns to draw the robot
    /// and the encoder is not asked to change the code for it. The weight is symmetric here: a pixel counts
    /// `1 + foreground_weight · max(d(x), d(y))`, with `d` the largest colour difference from the background
    /// of the input `x` or of the reconstruction `y` (held constant in the gradient), so that drawing the
    /// robot where it is not costs as much as leaving it out — the two halves of the robot-mask IoU.
    Decoder,
}

/// The layers of the keypoint bottleneck that the dense one does not have.
#[derive(Debug, Clone)]
struct KeypointLayers {
    /// The 1×1 convolution to the keypoint maps (a [`Linear`] over every pixel of the channel-major grid).
    conv: Linear,
    softmax: SpatialSoftmax,
    maps: GaussianMaps,
    /// The natural log of the keypoint logits' scale (`[1]`): learned in log space, so that Adam's steps
    /// change the scale by a factor, as sharpening a softmax needs.
    log_temperature: Param,
    /// Added to the last layer's logits: the static scene, so the convolutions only paint the robot.
    background: Param,
    /// Subtracted from the input (`[3, H·W]`, not learned): the empty scene.
    input_background: Array2<f32>,
    /// With [`KeypointConfig::links`]: the segments drawn between the decoded positions.
    links: Option<Links>,
    /// With [`KeypointConfig::positions`] `Kinematic`: the chain that turns the decoder's linear layer's output into
    /// its positions.
    kinematic: Option<Kinematic>,
}

/// What lies between the encoder's last grid and the decoder's first, beside the two linear layers.
#[derive(Debug, Clone)]
#[allow(
    clippy::large_enum_variant,
    reason = "one per model, built once and never moved in the training loop"
)]
enum Bottleneck {
    /// The paper's: the grid's features are flattened into `enc_fc`, and `dec_fc`'s output is unflattened onto
    /// the bottom grid and goes through this BatchNorm + LeakyReLU (`decoder.bn0`).
    Dense { bn0: BnLeaky },
    /// Spatial softmax to positions, Gaussian maps back ([`KeypointConfig`]).
    Keypoints(KeypointLayers),
}

impl Bottleneck {
    fn keypoints(&self) -> Option<&KeypointLayers> {
        match self {
            Bottleneck::Keypoints(kp) => Some(kp),
            Bottleneck::Dense { .. } => None,
        }
    }

    fn keypoints_mut(&mut self) -> Option<&mut KeypointLayers> {
        match self {
            Bottleneck::Keypoints(kp) => Some(kp),
            Bottleneck::Dense { .. } => None,
        }
    }

    fn dense_bn_mut(&mut self) -> Option<&mut BnLeaky> {
        match self {
            Bottleneck::Dense { bn0 } => Some(bn0),
            Bottleneck::Keypoints(_) => None,
        }
    }
}

/// The autoencoder: parameters, BatchNorm statistics and reusable buffers.
#[derive(Debug, Clone)]
pub struct Autoencoder {
    pub config: ModelConfig,
    enc_conv: Vec<Conv2d>,
    enc_bn: Vec<BnLeaky>,
    bottleneck: Bottleneck,
    /// Dense: grid features → code. Keypoints: `2K` coordinates → code.
    enc_fc: Linear,
    /// Dense: code → grid features (no bias, BatchNorm follows). Keypoints: code → `2K` coordinates.
    dec_fc: Linear,
    dec_conv: Vec<ConvTranspose2d>,
    dec_bn: Vec<BnLeaky>,
    weighting: Option<LossWeighting>,
    buffers: Option<Buffers>,
}

/// `[C, B·hw]` channel-major → `[C·hw, B]` feature-major (PyTorch's `flatten(1)` order per sample).
fn to_features(src: &ArrayView2<'_, f32>, hw: usize, mut dst: ArrayViewMut2<'_, f32>) {
    let batch = dst.ncols();
    for c in 0..src.nrows() {
        for b in 0..batch {
            for p in 0..hw {
                dst[[c * hw + p, b]] = src[[c, b * hw + p]];
            }
        }
    }
}

/// The inverse of [`to_features`].
fn from_features(src: &ArrayView2<'_, f32>, hw: usize, mut dst: ArrayViewMut2<'_, f32>) {
    let batch = src.ncols();
    for c in 0..dst.nrows() {
        for b in 0..batch {
            for p in 0..hw {
                dst[[c, b * hw + p]] = src[[c * hw + p, b]];
            }
        }
    }
}

const CHUNK: usize = 1 << 14;

impl Autoencoder {
    /// A freshly initialised network (PyTorch's default initialisation, drawn from `seed`).
    pub fn new(config: &ModelConfig, seed: u64) -> Result<Self, ModelConfigError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut cin, mut side) = (config.input_channels(), config.image_size);
        let (mut enc_conv, mut enc_bn) = (Vec::new(), Vec::new());
        for &c in &config.widths {
            enc_conv.push(Conv2d::new(cin, c, side, side, &mut rng));
            if config.keypoints.is_none() {
                enc_bn.push(BnLeaky::new(c));
            }
            cin = c;
            side /= 2;
        }
        let (bottleneck, enc_fc, dec_fc) = match &config.keypoints {
            None => {
                let bottom = cin * side * side;
                let enc_fc = Linear::new(bottom, config.latent, true, &mut rng);
                let dec_fc = Linear::new(config.latent, bottom, false, &mut rng);
                (
                    Bottleneck::Dense {
                        bn0: BnLeaky::new(cin),
                    },
                    enc_fc,
                    dec_fc,
                )
            }
            Some(kp) => {
                let k = kp.count;
                let mut conv = Linear::new(cin, k, true, &mut rng);
                conv.weight.shape = vec![k, cin, 1, 1];
                let s = config.image_size;
                let decoder_side = s >> kp.decoder_layers;
                let layers = KeypointLayers {
                    conv,
                    softmax: SpatialSoftmax::new(k, side),
                    maps: GaussianMaps::new(k, decoder_side, kp.sigma),
                    log_temperature: Param::constant(
                        "log_temperature",
                        vec![1],
                        1,
                        1,
                        kp.temperature.ln(),
                    ),
                    background: Param::constant(
                        "background",
                        vec![IMAGE_CHANNELS, s, s],
                        IMAGE_CHANNELS,
                        s * s,
                        0.0,
                    ),
                    input_background: Array2::zeros((IMAGE_CHANNELS, s * s)),
                    links: kp
                        .links
                        .then(|| Links::new(k, s, IMAGE_CHANNELS, kp.chain, kp.free)),
                    kinematic: (kp.positions != DecoderPositions::Linear).then(|| {
                        Kinematic::new(
                            k,
                            kp.segment_length
                                .unwrap_or(KINEMATIC_BODY_LENGTH / (k - 1).max(1) as f32),
                            kp.positions == DecoderPositions::KinematicCentred,
                        )
                    }),
                };
                let enc_fc = Linear::new(2 * k, config.latent, true, &mut rng);
                let dec_fc = Linear::new(config.latent, 2 * k, true, &mut rng);
                cin = k;
                side = decoder_side;
                (Bottleneck::Keypoints(layers), enc_fc, dec_fc)
            }
        };
        // Dense: the encoder's widths mirrored. Keypoints: from the K maps through hidden layers of one width.
        let mut outs: Vec<usize> = match &config.keypoints {
            Some(kp) => vec![KEYPOINT_DECODER_WIDTH; kp.decoder_layers - 1],
            None => config.widths.iter().rev().skip(1).copied().collect(),
        };
        outs.push(IMAGE_CHANNELS);
        let (mut dec_conv, mut dec_bn) = (Vec::new(), Vec::new());
        for (i, &c) in outs.iter().enumerate() {
            let last = i + 1 == outs.len();
            dec_conv.push(ConvTranspose2d::new(cin, c, side, side, last, &mut rng));
            if !last {
                dec_bn.push(BnLeaky::new(c));
            }
            cin = c;
            side *= 2;
        }
        Ok(Autoencoder {
            config: config.clone(),
            enc_conv,
            enc_bn,
            bottleneck,
            enc_fc,
            dec_fc,
            dec_conv,
            dec_bn,
            weighting: None,
            buffers: None,
        })
    }

    /// Learnable parameters, in state-dict order.
    pub fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut out: Vec<&mut Param> = Vec::new();
        let mut bns = self.enc_bn.iter_mut();
        for conv in &mut self.enc_conv {
            out.push(&mut conv.weight);
            if let Some(bn) = bns.next() {
                out.push(&mut bn.gamma);
                out.push(&mut bn.beta);
            }
        }
        let (kp_conv, kp_temperature, kp_background, kp_links, kp_chain, bn0) =
            match &mut self.bottleneck {
                Bottleneck::Keypoints(kp) => (
                    Some(&mut kp.conv),
                    Some(&mut kp.log_temperature),
                    Some(&mut kp.background),
                    kp.links.as_mut(),
                    kp.kinematic.as_mut(),
                    None,
                ),
                Bottleneck::Dense { bn0 } => (None, None, None, None, None, Some(bn0)),
            };
        if let Some(conv) = kp_conv {
            out.push(&mut conv.weight);
            out.extend(conv.bias.as_mut());
        }
        out.extend(kp_temperature);
        out.push(&mut self.enc_fc.weight);
        out.extend(self.enc_fc.bias.as_mut());
        out.push(&mut self.dec_fc.weight);
        out.extend(self.dec_fc.bias.as_mut());
        if let Some(bn) = bn0 {
            out.push(&mut bn.gamma);
            out.push(&mut bn.beta);
        }
        let mut bns = self.dec_bn.iter_mut();
        for conv in &mut self.dec_conv {
            out.push(&mut conv.weight);
            out.extend(conv.bias.as_mut());
            if let Some(bn) = bns.next() {
                out.push(&mut bn.gamma);
                out.push(&mut bn.beta);
            }
        }
        out.extend(kp_background);
        if let Some(links) = kp_links {
            out.extend([&mut links.strength, &mut links.log_width, &mut links.colour]);
        }
        if let Some(chain) = kp_chain {
            out.push(&mut chain.log_length);
        }
        out
    }

    /// The decoder's learnable parameters: everything after the code (a subset of [`Self::params_mut`]).
    fn decoder_params_mut(&mut self) -> Vec<&mut Param> {
        let mut out: Vec<&mut Param> = vec![&mut self.dec_fc.weight];
        out.extend(self.dec_fc.bias.as_mut());
        match &mut self.bottleneck {
            Bottleneck::Dense { bn0 } => {
                out.push(&mut bn0.gamma);
                out.push(&mut bn0.beta);
            }
            Bottleneck::Keypoints(kp) => {
                out.push(&mut kp.background);
                if let Some(links) = kp.links.as_mut() {
                    out.extend([&mut links.strength, &mut links.log_width, &mut links.colour]);
                }
                if let Some(chain) = kp.kinematic.as_mut() {
                    out.push(&mut chain.log_length);
                }
            }
        }
        for conv in &mut self.dec_conv {
            out.push(&mut conv.weight);
            out.extend(conv.bias.as_mut());
        }
        for bn in &mut self.dec_bn {
            out.push(&mut bn.gamma);
            out.push(&mut bn.beta);
        }
        out
    }

    /// For each parameter of [`Self::params_mut`], whether it is the decoder's ([`Self::decoder_params_mut`]).
    pub(crate) fn decoder_mask(&mut self) -> Vec<bool> {
        let decoder: Vec<*const Param> = self
            .decoder_params_mut()
            .into_iter()
            .map(|p| std::ptr::from_mut(p).cast_const())
            .collect();
        self.params_mut()
            .into_iter()
            .map(|p| decoder.contains(&std::ptr::from_mut(p).cast_const()))
            .collect()
    }

    /// Number of learnable scalars.
    pub fn param_count(&mut self) -> usize {
        self.params_mut().iter().map(|p| p.len()).sum()
    }

    /// Multiply-adds of one forward pass per sample (convolutions and linear layers).
    #[must_use]
    pub fn macs_per_sample(&self) -> usize {
        let enc: usize = self
            .enc_conv
            .iter()
            .map(|c| c.cout * (c.h / 2) * (c.w / 2) * c.cin * 16)
            .sum();
        let dec: usize = self
            .dec_conv
            .iter()
            .map(|c| c.cin * c.h * c.w * c.cout * 16)
            .sum();
        let keypoints = self.bottleneck.keypoints().map_or(0, |kp| {
            kp.conv.inputs * kp.conv.outputs * kp.softmax.side * kp.softmax.side
        });
        enc + dec + keypoints + 2 * self.enc_fc.inputs * self.enc_fc.outputs
    }

    fn buffers(&mut self, batch: usize) -> &mut Buffers {
        if self.buffers.as_ref().is_none_or(|b| b.batch != batch) {
            let size = self.config.image_size;
            let enc = self
                .enc_conv
                .iter()
                .map(|c| Level::new(c.cout, batch * (c.h / 2) * (c.w / 2)))
                .collect();
            let bottom_hw = self.config.bottom_size().pow(2);
            let first = &self.dec_conv[0];
            let mut dec = vec![Level::new(first.cin, batch * first.h * first.w)];
            let k = self.bottleneck.keypoints().map_or(0, |kp| kp.conv.outputs);
            let logits = Level::new(k, batch * bottom_hw);
            let xin_channels = if self.has_keypoints() {
                self.config.input_channels()
            } else {
                0
            };
            for conv in &self.dec_conv[..self.dec_conv.len() - 1] {
                dec.push(Level::new(conv.cout, batch * 4 * conv.h * conv.w));
            }
            let pixels = batch * size * size;
            let mut x = Array2::zeros((self.config.input_channels(), pixels));
            if self.config.coord_channels {
                // Constant planes: written once per buffer, never touched by `load`.
                let coord = |i: usize| (2 * i + 1) as f32 / size as f32 - 1.0;
                for p in 0..pixels {
                    let (row, col) = ((p / size) % size, p % size);
                    x[[IMAGE_CHANNELS, p]] = coord(col);
                    x[[IMAGE_CHANNELS + 1, p]] = -coord(row);
                }
            }
            // The keypoint encoder's input: the colours minus the background (written by `load`), and the same
            // constant coordinate planes as `x`.
            let mut xin = Array2::zeros((xin_channels, pixels));
            for ch in IMAGE_CHANNELS..xin_channels {
                xin.row_mut(ch).assign(&x.row(ch));
            }
            let chained = self
                .bottleneck
                .keypoints()
                .is_some_and(|kp| kp.kinematic.is_some());
            let chain_dim = if chained {
                (self.dec_fc.outputs, batch)
            } else {
                (0, 0)
            };
            self.buffers = Some(Buffers {
                batch,
                x,
                xin,
                support: Vec::new(),
                enc,
                feat: Array2::zeros((self.enc_fc.inputs, batch)),
                dfeat: Array2::zeros((self.enc_fc.inputs, batch)),
                code: Array2::zeros((self.config.latent, batch)),
                dcode: Array2::zeros((self.config.latent, batch)),
                h: Array2::zeros((self.dec_fc.outputs, batch)),
                dh: Array2::zeros((self.dec_fc.outputs, batch)),
                raw: Array2::zeros(chain_dim),
                draw: Array2::zeros(chain_dim),
                logits,
                dec,
                y: Array2::zeros((IMAGE_CHANNELS, pixels)),
                dy: Array2::zeros((IMAGE_CHANNELS, pixels)),
                weight: vec![1.0; pixels],
                dy_plain: Array2::zeros((0, 0)),
                objective: f64::NAN,
            });
        }
        self.buffers.as_mut().expect("invariant: just made")
    }

    /// Copies an NCHW batch into the channel-major input buffer.
    fn load(&mut self, images: &ArrayView4<'_, f32>) {
        let (batch, c, h, w) = images.dim();
        assert_eq!(
            (c, h, w),
            (
                IMAGE_CHANNELS,
                self.config.image_size,
                self.config.image_size
            ),
            "input shape"
        );
        self.buffers(batch);
        let buf = self.buffers.as_mut().expect("invariant: just made");
        for ch in 0..c {
            let mut row = buf.x.row_mut(ch);
            let dst = row.as_slice_mut().expect("invariant: rows are contiguous");
            for (b, chunk) in dst.chunks_mut(h * w).enumerate() {
                for (d, s) in chunk.iter_mut().zip(images.slice(s![b, ch, .., ..]).iter()) {
                    *d = *s;
                }
            }
        }
        if let Some(kp) = self.bottleneck.keypoints() {
            let hw = h * w;
            for ch in 0..c {
                let x = buf.x.row(ch);
                let x = x.to_slice().expect("invariant: rows are contiguous");
                let bg = kp.input_background.row(ch);
                let bg = bg.to_slice().expect("invariant: rows are contiguous");
                let mut xin = buf.xin.row_mut(ch);
                let xin = xin.as_slice_mut().expect("invariant: rows are contiguous");
                xin.par_chunks_mut(hw)
                    .zip(x.par_chunks(hw))
                    .for_each(|(d, s)| {
                        for ((d, &s), &b) in d.iter_mut().zip(s).zip(bg) {
                            *d = s - b;
                        }
                    });
            }
            if self.config.foreground_softmax() {
                buf.support = foreground_cells(
                    buf.xin.view(),
                    IMAGE_CHANNELS,
                    h,
                    self.config.widths.len(),
                    self.config.keypoints.as_ref().map_or(
                        KEYPOINT_FOREGROUND_THRESHOLD,
                        KeypointConfig::support_threshold,
                    ),
                );
            }
        }
        if let Some(lw) = &self.weighting {
            let hw = h * w;
            let bg = lw
                .background
                .as_slice()
                .expect("invariant: standard layout");
            let x = &buf.x;
            buf.weight
                .par_chunks_mut(hw)
                .enumerate()
                .for_each(|(b, wb)| {
                    for (p, wv) in wb.iter_mut().enumerate() {
                        let mut d = 0.0f32;
                        for ch in 0..c {
                            d = d.max((x[[ch, b * hw + p]] - bg[ch * hw + p]).abs());
                        }
                        *wv = 1.0 + lw.foreground_weight * d;
                    }
                });
        }
    }

    /// Every BatchNorm layer, encoder first.
    fn batch_norms_mut(&mut self) -> Vec<&mut BnLeaky> {
        let mut out: Vec<&mut BnLeaky> = self.enc_bn.iter_mut().collect();
        out.extend(self.bottleneck.dense_bn_mut());
        out.extend(self.dec_bn.iter_mut());
        out
    }

    /// Replaces every BatchNorm's running statistics by the plain average of the batch statistics over
    /// `batches` ("precise BN", as Detectron does before evaluating). The running averages of training
    /// (momentum 0.1) follow the last few batches of weights that were still moving; eval mode then sees
    /// statistics that do not belong to the final weights, and the codes drift from what training optimised.
    /// Weights and gradients are not touched; the batches go through the network in train mode.
    pub(crate) fn recalibrate_batch_norm<'a>(
        &mut self,
        batches: impl IntoIterator<Item = ArrayView4<'a, f32>>,
    ) {
        let tracked: Vec<i64> = self
            .batch_norms_mut()
            .iter()
            .map(|b| b.batches_tracked)
            .collect();
        let mut sums: Vec<Vec<(f64, f64)>> = self
            .batch_norms_mut()
            .iter()
            .map(|b| vec![(0.0, 0.0); b.channels])
            .collect();
        let mut count = 0usize;
        for images in batches {
            self.load(&images);
            self.forward(true);
            for (bn, sum) in self.batch_norms_mut().into_iter().zip(&mut sums) {
                for (s, &(mean, var)) in sum.iter_mut().zip(&bn.last_batch) {
                    s.0 += f64::from(mean);
                    s.1 += f64::from(var);
                }
            }
            count += 1;
        }
        if count == 0 {
            return;
        }
        let n = count as f64;
        for ((bn, sum), tracked) in self.batch_norms_mut().into_iter().zip(sums).zip(tracked) {
            bn.running_mean = sum.iter().map(|s| (s.0 / n) as f32).collect();
            bn.running_var = sum.iter().map(|s| (s.1 / n) as f32).collect();
            bn.batches_tracked = tracked;
        }
    }

    /// Whether the network has the keypoint bottleneck.
    #[must_use]
    pub(crate) fn has_keypoints(&self) -> bool {
        matches!(self.bottleneck, Bottleneck::Keypoints(_))
    }

    /// Gives the keypoint network the empty scene `background` (`[3, size, size]` in [0, 1], e.g. the
    /// per-pixel median of training frames): it is subtracted from every input, and the decoder's learned
    /// background starts at the logits that make it, so training begins by painting the robot instead of
    /// first learning the floor. No effect on the dense network.
    ///
    /// # Panics
    /// When the shape is not `[3, image_size, image_size]`.
    pub(crate) fn init_background(&mut self, background: &ndarray::Array3<f32>) {
        let s = self.config.image_size;
        assert_eq!(background.dim(), (IMAGE_CHANNELS, s, s), "background shape");
        if let Some(kp) = self.bottleneck.keypoints_mut() {
            for ((dst, input), &v) in kp
                .background
                .value
                .iter_mut()
                .zip(kp.input_background.iter_mut())
                .zip(background.iter())
            {
                *input = v;
                let v = v.clamp(0.01, 0.99);
                *dst = (v / (1.0 - v)).ln();
            }
        }
    }

    /// Gives the keypoint decoder's links ([`KeypointConfig::links`]) the robot's colour: the mean over the
    /// pixels of `frames` (`[n, 3, size, size]`) that differ from `background` by more than
    /// [`crate::train::foreground::ROBOT_THRESHOLD`] of each colour's logit less the background's. Without it the
    /// links start colourless, and the decoder's blob, already painted where the robot is, keeps them so. No
    /// effect without links or robot pixels.
    pub(crate) fn init_link_colour(
        &mut self,
        frames: &ndarray::Array4<f32>,
        background: &ndarray::Array3<f32>,
    ) {
        let Some(links) = self
            .bottleneck
            .keypoints_mut()
            .and_then(|kp| kp.links.as_mut())
        else {
            return;
        };
        let logit = |v: f32| {
            let v = v.clamp(0.01, 0.99);
            f64::from((v / (1.0 - v)).ln())
        };
        let (mut sum, mut count) = ([0.0f64; IMAGE_CHANNELS], 0usize);
        for frame in frames.outer_iter() {
            for ((y, x), _) in background.index_axis(ndarray::Axis(0), 0).indexed_iter() {
                let robot = (0..IMAGE_CHANNELS).any(|c| {
                    (frame[[c, y, x]] - background[[c, y, x]]).abs()
                        > crate::train::foreground::ROBOT_THRESHOLD
                });
                if robot {
                    for (c, s) in sum.iter_mut().enumerate() {
                        *s += logit(frame[[c, y, x]]) - logit(background[[c, y, x]]);
                    }
                    count += 1;
                }
            }
        }
        if count > 0 {
            links.set_colour(&sum.map(|s| (s / count as f64) as f32));
        }
    }

    /// Sets (or clears) the foreground weighting of the training loss.
    ///
    /// # Panics
    /// When the background's shape is not `[3, image_size, image_size]`.
    pub(crate) fn set_loss_weighting(&mut self, weighting: Option<LossWeighting>) {
        if let Some(lw) = &weighting {
            let s = self.config.image_size;
            assert_eq!(
                lw.background.dim(),
                (IMAGE_CHANNELS, s, s),
                "background shape"
            );
        }
        if weighting.is_none()
            && let Some(buf) = self.buffers.as_mut()
        {
            buf.weight.fill(1.0);
            buf.dy_plain = Array2::zeros((0, 0));
        }
        self.weighting = weighting;
    }
}
