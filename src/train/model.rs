//! train: the paper's convolutional autoencoder — L × (4×4 stride-2 conv + BatchNorm + LeakyReLU 0.2) down to
//! a small grid, a linear bottleneck to the code, and the mirrored decoder (linear + BN + LeakyReLU, L transposed
//! convolutions, sigmoid) — with its forward and backward passes. Reads image batches (NCHW in [0, 1]), writes
//! reconstructions, codes, the MSE loss and parameter gradients.
//!
//! It is the network of `../shared/peers/torch_ae.py` layer for layer, with the same state-dict names and
//! tensor layouts, so `model.safetensors` loads into that PyTorch model. Activations are stored channel-major
//! (`C × [B·H·W]`), which makes every convolution one GEMM per slab of samples and every BatchNorm channel one
//! contiguous row. All buffers are kept between steps and only re-made when the batch size changes.

use ndarray::{Array2, ArrayView2, ArrayView4, ArrayViewMut2, s};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::conv::{Conv2d, ConvTranspose2d};
use super::linear::Linear;
use super::norm::BnLeaky;
use super::param::Param;

/// Colour channels of the input.
pub const IMAGE_CHANNELS: usize = 3;

/// The network's shape.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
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
}

/// A model shape that cannot be built.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ModelConfigError {
    #[error(
        "{layers} stride-2 layers do not fit a {size}×{size} input: the size must be a multiple of 2^{layers}"
    )]
    SizeNotDivisible { size: usize, layers: usize },
    #[error("the model needs at least one layer, every width ≥ 1 and a code of at least 1 value")]
    Empty,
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

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        if self.widths.is_empty()
            || self.widths.contains(&0)
            || self.latent == 0
            || self.image_size == 0
        {
            return Err(ModelConfigError::Empty);
        }
        let layers = self.widths.len();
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

    /// Side of the innermost grid.
    #[must_use]
    pub fn bottom_size(&self) -> usize {
        self.image_size >> self.widths.len()
    }
}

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
    enc: Vec<Level>,
    feat: Array2<f32>,
    dfeat: Array2<f32>,
    code: Array2<f32>,
    dcode: Array2<f32>,
    h: Array2<f32>,
    dh: Array2<f32>,
    /// `dec[0]` is the level after the decoder's linear layer; `dec[j]` for j ≥ 1 follows transposed conv j − 1.
    dec: Vec<Level>,
    /// Sigmoid output; its gradient buffer holds ∂L/∂logit.
    y: Array2<f32>,
    dy: Array2<f32>,
    /// Per-pixel loss weight `[B·H·W]` (all ones without a [`LossWeighting`]).
    weight: Vec<f32>,
    /// The last pass's weighted squared error.
    objective: f64,
}

/// Foreground-weighted reconstruction loss: the camera is fixed, so the static `background` (e.g. the per-pixel
/// median of training frames) is known, and a pixel's squared error is weighted by
/// `1 + foreground_weight · max_c |x_c − background_c|`. The robot covers well under 1 % of the frame; with plain
/// MSE the network learns the floor and blurs the robot away, which is exactly what the representation must
/// not lose. Reported losses stay plain MSE; only the gradient is weighted.
#[derive(Debug, Clone, PartialEq)]
pub struct LossWeighting {
    /// `[3, H, W]` in [0, 1].
    pub background: ndarray::Array3<f32>,
    pub foreground_weight: f32,
}

/// The autoencoder: parameters, BatchNorm statistics and reusable buffers.
#[derive(Debug, Clone)]
pub struct Autoencoder {
    pub config: ModelConfig,
    enc_conv: Vec<Conv2d>,
    enc_bn: Vec<BnLeaky>,
    enc_fc: Linear,
    dec_fc: Linear,
    dec_bn0: BnLeaky,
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

type StateEntry<'a> = (String, Vec<usize>, &'a [f32]);

fn push_param<'a>(out: &mut Vec<StateEntry<'a>>, prefix: &str, p: &'a Param) {
    let values = p
        .value
        .as_slice()
        .expect("invariant: parameters are contiguous");
    out.push((format!("{prefix}.{}", p.name), p.shape.clone(), values));
}

fn push_bn<'a>(out: &mut Vec<StateEntry<'a>>, prefix: &str, bn: &'a BnLeaky) {
    push_param(out, prefix, &bn.gamma);
    push_param(out, prefix, &bn.beta);
    let c = vec![bn.channels];
    out.push((
        format!("{prefix}.running_mean"),
        c.clone(),
        bn.running_mean.as_slice().expect("invariant: contiguous"),
    ));
    out.push((
        format!("{prefix}.running_var"),
        c,
        bn.running_var.as_slice().expect("invariant: contiguous"),
    ));
}

impl Autoencoder {
    /// A freshly initialised network (PyTorch's default initialisation, drawn from `seed`).
    pub fn new(config: &ModelConfig, seed: u64) -> Result<Self, ModelConfigError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut cin, mut side) = (config.input_channels(), config.image_size);
        let (mut enc_conv, mut enc_bn) = (Vec::new(), Vec::new());
        for &c in &config.widths {
            enc_conv.push(Conv2d::new(cin, c, side, side, &mut rng));
            enc_bn.push(BnLeaky::new(c));
            cin = c;
            side /= 2;
        }
        let bottom = cin * side * side;
        let enc_fc = Linear::new(bottom, config.latent, true, &mut rng);
        let dec_fc = Linear::new(config.latent, bottom, false, &mut rng);
        let dec_bn0 = BnLeaky::new(cin);
        let mut outs: Vec<usize> = config.widths.iter().rev().skip(1).copied().collect();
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
            enc_fc,
            dec_fc,
            dec_bn0,
            dec_conv,
            dec_bn,
            weighting: None,
            buffers: None,
        })
    }

    /// Learnable parameters, in state-dict order.
    pub fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut out: Vec<&mut Param> = Vec::new();
        for (conv, bn) in self.enc_conv.iter_mut().zip(self.enc_bn.iter_mut()) {
            out.push(&mut conv.weight);
            out.push(&mut bn.gamma);
            out.push(&mut bn.beta);
        }
        out.push(&mut self.enc_fc.weight);
        out.extend(self.enc_fc.bias.as_mut());
        out.push(&mut self.dec_fc.weight);
        out.push(&mut self.dec_bn0.gamma);
        out.push(&mut self.dec_bn0.beta);
        let mut bns = self.dec_bn.iter_mut();
        for conv in &mut self.dec_conv {
            out.push(&mut conv.weight);
            out.extend(conv.bias.as_mut());
            if let Some(bn) = bns.next() {
                out.push(&mut bn.gamma);
                out.push(&mut bn.beta);
            }
        }
        out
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
        enc + dec + 2 * self.enc_fc.inputs * self.enc_fc.outputs
    }

    /// State-dict entries (parameters and BatchNorm buffers) in PyTorch order: (name, shape, values).
    /// `num_batches_tracked` is returned separately by [`Self::batch_counters`].
    #[must_use]
    pub fn state_dict(&self) -> Vec<(String, Vec<usize>, &[f32])> {
        let mut out = Vec::new();
        for (i, (conv, bn)) in self.enc_conv.iter().zip(&self.enc_bn).enumerate() {
            push_param(&mut out, &format!("encoder.conv.{}", 3 * i), &conv.weight);
            push_bn(&mut out, &format!("encoder.conv.{}", 3 * i + 1), bn);
        }
        push_param(&mut out, "encoder.fc", &self.enc_fc.weight);
        if let Some(b) = &self.enc_fc.bias {
            push_param(&mut out, "encoder.fc", b);
        }
        push_param(&mut out, "decoder.fc", &self.dec_fc.weight);
        push_bn(&mut out, "decoder.bn0", &self.dec_bn0);
        for (j, conv) in self.dec_conv.iter().enumerate() {
            push_param(&mut out, &format!("decoder.deconv.{}", 3 * j), &conv.weight);
            if let Some(b) = &conv.bias {
                push_param(&mut out, &format!("decoder.deconv.{}", 3 * j), b);
            }
            if let Some(bn) = self.dec_bn.get(j) {
                push_bn(&mut out, &format!("decoder.deconv.{}", 3 * j + 1), bn);
            }
        }
        out
    }

    /// `num_batches_tracked` of every BatchNorm layer, by state-dict prefix.
    #[must_use]
    pub fn batch_counters(&self) -> Vec<(String, i64)> {
        let mut out: Vec<(String, i64)> = self
            .enc_bn
            .iter()
            .enumerate()
            .map(|(i, bn)| (format!("encoder.conv.{}", 3 * i + 1), bn.batches_tracked))
            .collect();
        out.push(("decoder.bn0".into(), self.dec_bn0.batches_tracked));
        out.extend(
            self.dec_bn
                .iter()
                .enumerate()
                .map(|(j, bn)| (format!("decoder.deconv.{}", 3 * j + 1), bn.batches_tracked)),
        );
        out
    }

    /// Overwrites the state-dict entry `name` (as listed by [`Self::state_dict`]) with `values`.
    /// Returns false when the name is unknown or the length differs.
    pub fn set_tensor(&mut self, name: &str, values: &[f32]) -> bool {
        let mut done = false;
        let mut set = |dst: &mut [f32]| {
            if dst.len() == values.len() {
                dst.copy_from_slice(values);
                done = true;
            }
        };
        let bn_set = |bn: &mut BnLeaky, field: &str, set: &mut dyn FnMut(&mut [f32])| match field {
            "weight" => set(bn.gamma.value.as_slice_mut().expect("contiguous")),
            "bias" => set(bn.beta.value.as_slice_mut().expect("contiguous")),
            "running_mean" => set(bn.running_mean.as_slice_mut().expect("contiguous")),
            "running_var" => set(bn.running_var.as_slice_mut().expect("contiguous")),
            _ => {}
        };
        let parts: Vec<&str> = name.split('.').collect();
        match parts.as_slice() {
            ["encoder", "conv", idx, field] => {
                let idx: usize = idx.parse().unwrap_or(usize::MAX);
                if idx.is_multiple_of(3) && *field == "weight" {
                    if let Some(c) = self.enc_conv.get_mut(idx / 3) {
                        set(c.weight.value.as_slice_mut().expect("contiguous"));
                    }
                } else if idx % 3 == 1
                    && let Some(bn) = self.enc_bn.get_mut(idx / 3)
                {
                    bn_set(bn, field, &mut set);
                }
            }
            ["encoder", "fc", "weight"] => {
                set(self.enc_fc.weight.value.as_slice_mut().expect("contiguous"));
            }
            ["encoder", "fc", "bias"] => {
                if let Some(b) = self.enc_fc.bias.as_mut() {
                    set(b.value.as_slice_mut().expect("contiguous"));
                }
            }
            ["decoder", "fc", "weight"] => {
                set(self.dec_fc.weight.value.as_slice_mut().expect("contiguous"));
            }
            ["decoder", "bn0", field] => bn_set(&mut self.dec_bn0, field, &mut set),
            ["decoder", "deconv", idx, field] => {
                let idx: usize = idx.parse().unwrap_or(usize::MAX);
                if idx.is_multiple_of(3) {
                    if let Some(c) = self.dec_conv.get_mut(idx / 3) {
                        match *field {
                            "weight" => set(c.weight.value.as_slice_mut().expect("contiguous")),
                            "bias" => {
                                if let Some(b) = c.bias.as_mut() {
                                    set(b.value.as_slice_mut().expect("contiguous"));
                                }
                            }
                            _ => {}
                        }
                    }
                } else if idx % 3 == 1
                    && let Some(bn) = self.dec_bn.get_mut(idx / 3)
                {
                    bn_set(bn, field, &mut set);
                }
            }
            _ => {}
        }
        done
    }

    /// Sets `num_batches_tracked` of the BatchNorm layer with state-dict prefix `prefix`.
    pub fn set_batch_counter(&mut self, prefix: &str, value: i64) {
        let bns = self
            .enc_bn
            .iter_mut()
            .enumerate()
            .map(|(i, bn)| (format!("encoder.conv.{}", 3 * i + 1), bn));
        let dec = self
            .dec_bn
            .iter_mut()
            .enumerate()
            .map(|(j, bn)| (format!("decoder.deconv.{}", 3 * j + 1), bn));
        for (name, bn) in bns
            .chain(std::iter::once((
                "decoder.bn0".to_string(),
                &mut self.dec_bn0,
            )))
            .chain(dec)
        {
            if name == prefix {
                bn.batches_tracked = value;
            }
        }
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
            let c0 = self.dec_bn0.channels;
            let mut dec = vec![Level::new(c0, batch * bottom_hw)];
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
            self.buffers = Some(Buffers {
                batch,
                x,
                enc,
                feat: Array2::zeros((self.enc_fc.inputs, batch)),
                dfeat: Array2::zeros((self.enc_fc.inputs, batch)),
                code: Array2::zeros((self.config.latent, batch)),
                dcode: Array2::zeros((self.config.latent, batch)),
                h: Array2::zeros((self.dec_fc.outputs, batch)),
                dh: Array2::zeros((self.dec_fc.outputs, batch)),
                dec,
                y: Array2::zeros((IMAGE_CHANNELS, pixels)),
                dy: Array2::zeros((IMAGE_CHANNELS, pixels)),
                weight: vec![1.0; pixels],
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
        out.push(&mut self.dec_bn0);
        out.extend(self.dec_bn.iter_mut());
        out
    }

    /// Replaces every BatchNorm's running statistics by the plain average of the batch statistics over
    /// `batches` ("precise BN", as Detectron does before evaluating). The running averages of training
    /// (momentum 0.1) follow the last few batches of weights that were still moving; eval mode then sees
    /// statistics that do not belong to the final weights, and the codes drift from what training optimised.
    /// Weights and gradients are not touched; the batches go through the network in train mode.
    pub fn recalibrate_batch_norm<'a>(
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

    /// Sets (or clears) the foreground weighting of the training loss.
    ///
    /// # Panics
    /// When the background's shape is not `[3, image_size, image_size]`.
    pub fn set_loss_weighting(&mut self, weighting: Option<LossWeighting>) {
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
        }
        self.weighting = weighting;
    }

    /// Runs the network on the loaded input; `train` selects batch statistics (and updates the running ones).
    fn forward(&mut self, train: bool) {
        let batch = self
            .buffers
            .as_ref()
            .expect("invariant: input loaded")
            .batch;
        let bottom_hw = self.config.bottom_size().pow(2);
        let buf = self.buffers.as_mut().expect("invariant: input loaded");
        for i in 0..self.enc_conv.len() {
            let (prev, rest) = buf.enc.split_at_mut(i);
            let input = prev.last().map_or(buf.x.view(), |l| l.a.view());
            let level = &mut rest[0];
            self.enc_conv[i].forward(input, batch, level.z.view_mut());
            if train {
                self.enc_bn[i].forward_train(level.z.view_mut(), level.a.view_mut());
            } else {
                self.enc_bn[i].forward_eval(level.z.view(), level.a.view_mut());
            }
        }
        let top = buf.enc.last().expect("invariant: at least one layer");
        to_features(&top.a.view(), bottom_hw, buf.feat.view_mut());
        self.enc_fc.forward(buf.feat.view(), buf.code.view_mut());
        self.dec_fc.forward(buf.code.view(), buf.h.view_mut());
        from_features(&buf.h.view(), bottom_hw, buf.dec[0].z.view_mut());
        let level = &mut buf.dec[0];
        if train {
            self.dec_bn0
                .forward_train(level.z.view_mut(), level.a.view_mut());
        } else {
            self.dec_bn0
                .forward_eval(level.z.view(), level.a.view_mut());
        }
        let last = self.dec_conv.len() - 1;
        for j in 0..last {
            let (prev, rest) = buf.dec.split_at_mut(j + 1);
            let level = &mut rest[0];
            self.dec_conv[j].forward(prev[j].a.view(), batch, level.z.view_mut());
            if train {
                self.dec_bn[j].forward_train(level.z.view_mut(), level.a.view_mut());
            } else {
                self.dec_bn[j].forward_eval(level.z.view(), level.a.view_mut());
            }
        }
        self.dec_conv[last].forward(buf.dec[last].a.view(), batch, buf.y.view_mut());
        let ys = buf.y.as_slice_mut().expect("invariant: contiguous");
        ys.par_chunks_mut(CHUNK)
            .for_each(|c| c.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp())));
    }

    /// MSE of the current output against the input, and ∂L/∂logit of the (weighted, see [`LossWeighting`])
    /// squared error into `dy` when `grad`.
    fn loss(&mut self, grad: bool) -> f64 {
        let buf = self.buffers.as_mut().expect("invariant: forward ran");
        let n = buf.y.len() as f64;
        let scale = (2.0 / n) as f32;
        let weight = &buf.weight;
        let (mut total, mut total_weighted) = (0.0, 0.0);
        for ch in 0..IMAGE_CHANNELS {
            let (x, y) = (
                buf.x.row(ch).to_slice().expect("contiguous"),
                buf.y.row(ch).to_slice().expect("contiguous"),
            );
            let mut dy_row = buf.dy.row_mut(ch);
            let dy = dy_row.as_slice_mut().expect("contiguous");
            let partial: Vec<(f64, f64)> = x
                .par_chunks(CHUNK)
                .zip(y.par_chunks(CHUNK))
                .zip(dy.par_chunks_mut(CHUNK))
                .zip(weight.par_chunks(CHUNK))
                .map(|(((xc, yc), dc), wc)| {
                    let (mut sum, mut weighted) = (0.0f64, 0.0f64);
                    for (((&xv, &yv), d), &wv) in xc.iter().zip(yc).zip(dc.iter_mut()).zip(wc) {
                        let e = yv - xv;
                        sum += f64::from(e * e);
                        weighted += f64::from(wv * e * e);
                        if grad {
                            *d = scale * wv * e * yv * (1.0 - yv);
                        }
                    }
                    (sum, weighted)
                })
                .collect();
            total += partial.iter().map(|p| p.0).sum::<f64>();
            total_weighted += partial.iter().map(|p| p.1).sum::<f64>();
        }
        buf.objective = total_weighted / n;
        total / n
    }

    /// The objective the last pass differentiated: the weighted squared error (equal to the MSE without a
    /// [`LossWeighting`]).
    #[must_use]
    pub fn last_objective(&self) -> f64 {
        self.buffers.as_ref().map_or(f64::NAN, |b| b.objective)
    }

    fn backward(&mut self) {
        let batch = self.buffers.as_ref().expect("invariant: forward ran").batch;
        let bottom_hw = self.config.bottom_size().pow(2);
        let buf = self.buffers.as_mut().expect("invariant: forward ran");
        let last = self.dec_conv.len() - 1;
        {
            let level = &mut buf.dec[last];
            self.dec_conv[last].backward(level.a.view(), buf.dy.view(), batch, level.g.view_mut());
        }
        for j in (0..last).rev() {
            let (prev, rest) = buf.dec.split_at_mut(j + 1);
            let level = &mut rest[0];
            self.dec_bn[j].backward(level.z.view(), level.a.view(), level.g.view_mut());
            self.dec_conv[j].backward(
                prev[j].a.view(),
                level.g.view(),
                batch,
                prev[j].g.view_mut(),
            );
        }
        let level = &mut buf.dec[0];
        self.dec_bn0
            .backward(level.z.view(), level.a.view(), level.g.view_mut());
        to_features(&level.g.view(), bottom_hw, buf.dh.view_mut());
        self.dec_fc
            .backward(buf.code.view(), buf.dh.view(), Some(buf.dcode.view_mut()));
        self.enc_fc.backward(
            buf.feat.view(),
            buf.dcode.view(),
            Some(buf.dfeat.view_mut()),
        );
        let top = buf.enc.last_mut().expect("invariant: at least one layer");
        from_features(&buf.dfeat.view(), bottom_hw, top.g.view_mut());
        for i in (0..self.enc_conv.len()).rev() {
            let (prev, rest) = buf.enc.split_at_mut(i);
            let level = &mut rest[0];
            self.enc_bn[i].backward(level.z.view(), level.a.view(), level.g.view_mut());
            match prev.last_mut() {
                Some(p) => self.enc_conv[i].backward(
                    p.a.view(),
                    level.g.view(),
                    batch,
                    Some(p.g.view_mut()),
                ),
                None => self.enc_conv[i].backward(buf.x.view(), level.g.view(), batch, None),
            }
        }
    }

    /// One training pass: forward in train mode, MSE, backward. Gradients are overwritten (not accumulated).
    /// Returns the batch MSE.
    pub fn train_step(&mut self, images: &ArrayView4<'_, f32>) -> f64 {
        self.load(images);
        self.forward(true);
        let loss = self.loss(true);
        self.backward();
        loss
    }

    /// Eval mode (running BatchNorm statistics): the batch MSE, and the reconstructions as NCHW when asked.
    pub fn evaluate(&mut self, images: &ArrayView4<'_, f32>) -> f64 {
        self.load(images);
        self.forward(false);
        self.loss(false)
    }

    /// The reconstructions of the last forward pass, as `[B, 3, H, W]`.
    #[must_use]
    pub fn reconstructions(&self) -> ndarray::Array4<f32> {
        let buf = self.buffers.as_ref().expect("invariant: forward ran");
        let s = self.config.image_size;
        let y = buf
            .y
            .view()
            .into_shape_with_order((IMAGE_CHANNELS, buf.batch, s, s))
            .expect("invariant: shape");
        y.permuted_axes([1, 0, 2, 3])
            .as_standard_layout()
            .into_owned()
    }

    /// Eval-mode codes of `images`: `[B, latent]`. Runs the whole network (the decoder's cost is small next to
    /// reading the data) so that the buffers stay one set.
    pub fn encode(&mut self, images: &ArrayView4<'_, f32>) -> Array2<f32> {
        self.load(images);
        self.forward(false);
        self.buffers
            .as_ref()
            .expect("invariant: forward ran")
            .code
            .t()
            .to_owned()
    }

    /// The codes of the last forward pass, `[latent, B]`.
    #[must_use]
    pub fn last_codes(&self) -> ArrayView2<'_, f32> {
        self.buffers
            .as_ref()
            .expect("invariant: forward ran")
            .code
            .view()
    }
}
