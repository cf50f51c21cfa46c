//! train, model: the passes — forward (batch or running statistics), the loss (plain or foreground-weighted
//! MSE, plus the keypoint terms) and backward, and the steps built from them.

use ndarray::{Array2, ArrayView2, ArrayView4};
use rayon::prelude::*;

use super::{
    Autoencoder, Bottleneck, CHUNK, IMAGE_CHANNELS, WeightedPart, from_features, to_features,
};
use crate::train::norm::{leaky_backward, leaky_forward};

impl Autoencoder {
    /// Runs the network on the loaded input; `train` selects batch statistics (and updates the running ones).
    pub(super) fn forward(&mut self, train: bool) {
        let batch = self
            .buffers
            .as_ref()
            .expect("invariant: input loaded")
            .batch;
        let bottom_hw = self.config.bottom_size().pow(2);
        let buf = self.buffers.as_mut().expect("invariant: input loaded");
        let x_enc = if matches!(self.bottleneck, Bottleneck::Keypoints(_)) {
            buf.xin.view()
        } else {
            buf.x.view()
        };
        for i in 0..self.enc_conv.len() {
            let (prev, rest) = buf.enc.split_at_mut(i);
            let input = prev.last().map_or(x_enc, |l| l.a.view());
            let level = &mut rest[0];
            self.enc_conv[i].forward(input, batch, level.z.view_mut());
            match self.enc_bn.get_mut(i) {
                Some(bn) if train => bn.forward_train(level.z.view_mut(), level.a.view_mut()),
                Some(bn) => bn.forward_eval(level.z.view(), level.a.view_mut()),
                None => leaky_forward(level.z.view(), level.a.view_mut()),
            }
        }
        let top = buf.enc.last().expect("invariant: at least one layer");
        if let Some(kp) = self.bottleneck.keypoints_mut() {
            kp.conv.forward(top.a.view(), buf.logits.z.view_mut());
            let t = kp.log_temperature.value[[0, 0]].exp();
            buf.logits.z.par_mapv_inplace(|v| v * t);
            let support = self
                .config
                .foreground_softmax()
                .then_some(buf.support.as_slice());
            kp.softmax
                .forward(buf.logits.z.view(), support, buf.feat.view_mut());
        } else {
            to_features(&top.a.view(), bottom_hw, buf.feat.view_mut());
        }
        self.enc_fc.forward(buf.feat.view(), buf.code.view_mut());
        match self
            .bottleneck
            .keypoints()
            .and_then(|kp| kp.kinematic.as_ref())
        {
            Some(chain) => {
                self.dec_fc.forward(buf.code.view(), buf.raw.view_mut());
                chain.forward(buf.raw.view(), buf.h.view_mut());
            }
            None => self.dec_fc.forward(buf.code.view(), buf.h.view_mut()),
        }
        let level = &mut buf.dec[0];
        match &mut self.bottleneck {
            Bottleneck::Keypoints(kp) => kp.maps.forward(buf.h.view(), level.a.view_mut()),
            Bottleneck::Dense { bn0 } => {
                from_features(&buf.h.view(), bottom_hw, level.z.view_mut());
                if train {
                    bn0.forward_train(level.z.view_mut(), level.a.view_mut());
                } else {
                    bn0.forward_eval(level.z.view(), level.a.view_mut());
                }
            }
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
        if let Some(kp) = self.bottleneck.keypoints_mut() {
            let hw = self.config.image_size.pow(2);
            for (mut row, bg) in buf.y.outer_iter_mut().zip(kp.background.value.outer_iter()) {
                let row = row.as_slice_mut().expect("invariant: contiguous");
                let bg = bg.to_slice().expect("invariant: contiguous");
                row.par_chunks_mut(hw).for_each(|sample| {
                    sample.iter_mut().zip(bg).for_each(|(v, b)| *v += b);
                });
            }
            if let Some(links) = kp.links.as_mut() {
                links.forward(buf.h.view(), buf.y.view_mut());
            }
        }
        let ys = buf.y.as_slice_mut().expect("invariant: contiguous");
        ys.par_chunks_mut(CHUNK)
            .for_each(|c| c.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp())));
    }

    /// MSE of the current output against the input, and ∂L/∂logit of the (weighted, see [`LossWeighting`])
    /// squared error into `dy` when `grad` (with [`WeightedPart::Decoder`], the plain MSE's into `dy_plain` too).
    fn loss(&mut self, grad: bool) -> f64 {
        let decoder_only = self
            .weighting
            .as_ref()
            .filter(|lw| lw.part == WeightedPart::Decoder);
        let buf = self.buffers.as_mut().expect("invariant: forward ran");
        let n = buf.y.len() as f64;
        let scale = (2.0 / n) as f32;
        if let Some(lw) = decoder_only {
            // The symmetric weight: the input's (already in `weight`) or the reconstruction's difference from
            // the background, whichever is larger.
            let hw = self.config.image_size.pow(2);
            let bg = lw
                .background
                .as_slice()
                .expect("invariant: standard layout");
            let y = &buf.y;
            buf.weight
                .par_chunks_mut(hw)
                .enumerate()
                .for_each(|(b, wb)| {
                    for (p, wv) in wb.iter_mut().enumerate() {
                        let mut d = 0.0f32;
                        for ch in 0..IMAGE_CHANNELS {
                            d = d.max((y[[ch, b * hw + p]] - bg[ch * hw + p]).abs());
                        }
                        *wv = wv.max(1.0 + lw.foreground_weight * d);
                    }
                });
            if grad && buf.dy_plain.dim() != buf.dy.dim() {
                buf.dy_plain = Array2::zeros(buf.dy.dim());
            }
        }
        let weight = &buf.weight;
        let plain = decoder_only.is_some() && grad;
        let (mut total, mut total_weighted) = (0.0, 0.0);
        for ch in 0..IMAGE_CHANNELS {
            let (x, y) = (
                buf.x.row(ch).to_slice().expect("contiguous"),
                buf.y.row(ch).to_slice().expect("contiguous"),
            );
            let mut dy_row = buf.dy.row_mut(ch);
            let dy = dy_row.as_slice_mut().expect("contiguous");
            let mut dp_row = if plain {
                Some(buf.dy_plain.row_mut(ch))
            } else {
                None
            };
            let mut empty: [f32; 0] = [];
            let dp: &mut [f32] = match dp_row.as_mut() {
                Some(row) => row.as_slice_mut().expect("contiguous"),
                None => &mut empty,
            };
            let chunks = x.len().div_ceil(CHUNK);
            let mut dp_chunks: Vec<&mut [f32]> = dp.chunks_mut(CHUNK).collect();
            dp_chunks.resize_with(chunks, || &mut []);
            let partial: Vec<(f64, f64)> = x
                .par_chunks(CHUNK)
                .zip(y.par_chunks(CHUNK))
                .zip(dy.par_chunks_mut(CHUNK))
                .zip(weight.par_chunks(CHUNK))
                .zip(dp_chunks.into_par_iter())
                .map(|((((xc, yc), dc), wc), pc)| {
                    let (mut sum, mut weighted) = (0.0f64, 0.0f64);
                    for (i, (((&xv, &yv), d), &wv)) in
                        xc.iter().zip(yc).zip(dc.iter_mut()).zip(wc).enumerate()
                    {
                        let e = yv - xv;
                        sum += f64::from(e * e);
                        weighted += f64::from(wv * e * e);
                        if grad {
                            let g = scale * e * yv * (1.0 - yv);
                            *d = wv * g;
                            if let Some(p) = pc.get_mut(i) {
                                *p = g;
                            }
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

    #[cfg(test)]
    /// The objective the last pass differentiated: the weighted squared error (equal to the MSE without a
    /// [`LossWeighting`]).
    #[must_use]
    pub(crate) fn last_objective(&self) -> f64 {
        self.buffers.as_ref().map_or(f64::NAN, |b| b.objective)
    }

    fn backward(&mut self) {
        let decoder_only = self
            .weighting
            .as_ref()
            .is_some_and(|lw| lw.part == WeightedPart::Decoder);
        self.backward_decoder();
        if decoder_only {
            // The decoder's gradients are the weighted loss's; the code's is the plain MSE's, through the same
            // decoder: a second pass from `dy_plain`, whose parameter gradients are dropped.
            let weighted: Vec<Array2<f32>> = self
                .decoder_params_mut()
                .into_iter()
                .map(|p| p.grad.clone())
                .collect();
            let buf = self.buffers.as_mut().expect("invariant: forward ran");
            std::mem::swap(&mut buf.dy, &mut buf.dy_plain);
            self.backward_decoder();
            let buf = self.buffers.as_mut().expect("invariant: forward ran");
            std::mem::swap(&mut buf.dy, &mut buf.dy_plain);
            for (p, g) in self.decoder_params_mut().into_iter().zip(weighted) {
                p.grad = g;
            }
        }
        self.backward_encoder();
    }

    /// From `dy` (∂L/∂logit) back to `dcode`, writing the decoder's parameter gradients.
    fn backward_decoder(&mut self) {
        let batch = self.buffers.as_ref().expect("invariant: forward ran").batch;
        let bottom_hw = self.config.bottom_size().pow(2);
        let buf = self.buffers.as_mut().expect("invariant: forward ran");
        let last = self.dec_conv.len() - 1;
        if let Some(kp) = self.bottleneck.keypoints_mut() {
            let hw = self.config.image_size.pow(2);
            for (dy, mut grad) in buf.dy.outer_iter().zip(kp.background.grad.outer_iter_mut()) {
                let dy = dy.to_slice().expect("invariant: contiguous");
                let grad = grad.as_slice_mut().expect("invariant: contiguous");
                grad.fill(0.0);
                for sample in dy.chunks(hw) {
                    grad.iter_mut().zip(sample).for_each(|(g, d)| *g += d);
                }
            }
        }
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
        match &mut self.bottleneck {
            Bottleneck::Keypoints(kp) => {
                kp.maps.backward(
                    buf.h.view(),
                    level.a.view(),
                    level.g.view(),
                    buf.dh.view_mut(),
                );
                if let Some(links) = kp.links.as_mut() {
                    links.backward(buf.h.view(), buf.dy.view(), buf.dh.view_mut());
                }
                if let Some(cfg) = self.config.keypoints.as_ref().filter(|k| k.tie > 0.0) {
                    add_pull(
                        &mut buf.dh,
                        &buf.h,
                        &buf.feat,
                        cfg.tie / batch as f32,
                        cfg.free,
                    );
                }
            }
            Bottleneck::Dense { bn0 } => {
                bn0.backward(level.z.view(), level.a.view(), level.g.view_mut());
                to_features(&level.g.view(), bottom_hw, buf.dh.view_mut());
            }
        }
        match self
            .bottleneck
            .keypoints_mut()
            .and_then(|kp| kp.kinematic.as_mut())
        {
            Some(chain) => {
                chain.backward(buf.raw.view(), buf.dh.view(), buf.draw.view_mut());
                self.dec_fc
                    .backward(buf.code.view(), buf.draw.view(), Some(buf.dcode.view_mut()));
            }
            None => {
                self.dec_fc
                    .backward(buf.code.view(), buf.dh.view(), Some(buf.dcode.view_mut()));
            }
        }
    }

    /// From `dcode` back to the input, writing the encoder's parameter gradients.
    fn backward_encoder(&mut self) {
        let batch = self.buffers.as_ref().expect("invariant: forward ran").batch;
        let bottom_hw = self.config.bottom_size().pow(2);
        let buf = self.buffers.as_mut().expect("invariant: forward ran");
        self.enc_fc.backward(
            buf.feat.view(),
            buf.dcode.view(),
            Some(buf.dfeat.view_mut()),
        );
        let top = buf.enc.last_mut().expect("invariant: at least one layer");
        if let Some(kp) = self.bottleneck.keypoints_mut() {
            let terms = self.config.keypoints.as_ref();
            if let Some(cfg) = terms.filter(|k| k.pull > 0.0) {
                add_pull(
                    &mut buf.dfeat,
                    &buf.feat,
                    &buf.h,
                    cfg.pull / batch as f32,
                    cfg.free,
                );
            }
            if let Some(cfg) = terms.filter(|k| k.separation > 0.0) {
                crate::train::keypoints::add_separation(
                    buf.feat.view(),
                    cfg.sigma,
                    cfg.separation,
                    cfg.free,
                    buf.dfeat.view_mut(),
                );
            }
            kp.softmax
                .backward(buf.feat.view(), buf.dfeat.view(), buf.logits.g.view_mut());
            if let Some(cfg) = terms.filter(|k| k.concentration > 0.0) {
                kp.softmax.add_concentration(
                    buf.feat.view(),
                    cfg.concentration,
                    cfg.free,
                    buf.logits.g.view_mut(),
                );
            }
            // The logits are t·(W a + b) with t = e^τ: ∂L/∂τ = t·Σ g·(W a + b) = Σ g·logit, and the layer
            // sees t·g.
            let t = kp.log_temperature.value[[0, 0]].exp();
            let dt: f64 = buf
                .logits
                .g
                .as_slice()
                .expect("invariant: contiguous")
                .par_chunks(CHUNK)
                .zip(
                    buf.logits
                        .z
                        .as_slice()
                        .expect("invariant: contiguous")
                        .par_chunks(CHUNK),
                )
                .map(|(g, z)| {
                    g.iter()
                        .zip(z)
                        .map(|(&g, &z)| f64::from(g * z))
                        .sum::<f64>()
                })
                .sum();
            kp.log_temperature.grad[[0, 0]] = dt as f32;
            buf.logits.g.par_mapv_inplace(|v| v * t);
            kp.conv
                .backward(top.a.view(), buf.logits.g.view(), Some(top.g.view_mut()));
        } else {
            from_features(&buf.dfeat.view(), bottom_hw, top.g.view_mut());
        }
        let x_enc = if matches!(self.bottleneck, Bottleneck::Keypoints(_)) {
            buf.xin.view()
        } else {
            buf.x.view()
        };
        for i in (0..self.enc_conv.len()).rev() {
            let (prev, rest) = buf.enc.split_at_mut(i);
            let level = &mut rest[0];
            match self.enc_bn.get_mut(i) {
                Some(bn) => bn.backward(level.z.view(), level.a.view(), level.g.view_mut()),
                None => leaky_backward(level.a.view(), level.g.view_mut()),
            }
            match prev.last_mut() {
                Some(p) => self.enc_conv[i].backward(
                    p.a.view(),
                    level.g.view(),
                    batch,
                    Some(p.g.view_mut()),
                ),
                None => self.enc_conv[i].backward(x_enc, level.g.view(), batch, None),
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
    pub(crate) fn evaluate(&mut self, images: &ArrayView4<'_, f32>) -> f64 {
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
    pub(crate) fn last_codes(&self) -> ArrayView2<'_, f32> {
        self.buffers
            .as_ref()
            .expect("invariant: forward ran")
            .code
            .view()
    }
}

/// Adds `scale · (from − to)` to `grad`, the gradient of `scale / 2 · ‖from − to‖²` through `from` alone, for
/// the keypoint positions `2K × B` (rows 0..K x, K..2K y) from keypoint `free` on: the tie and the pull.
fn add_pull(grad: &mut Array2<f32>, from: &Array2<f32>, to: &Array2<f32>, scale: f32, free: usize) {
    let k = grad.nrows() / 2;
    for (r, (mut g, (a, b))) in grad
        .outer_iter_mut()
        .zip(from.outer_iter().zip(to.outer_iter()))
        .enumerate()
    {
        if r % k >= free {
            ndarray::Zip::from(&mut g)
                .and(&a)
                .and(&b)
                .for_each(|g, &a, &b| *g += scale * (a - b));
        }
    }
}

#[cfg(test)]
mod tests {
    use ndarray::{Array2, Array3, Array4};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::super::{
        DecoderPositions, KeypointConfig, LossWeighting, ModelConfig, WeightedPart,
    };
    use super::Autoencoder;
    use crate::train::param::Param;

    /// The gradients of the encoder's parameters (every parameter not in `decoder_params_mut`) and of the
    /// decoder's, after one training step on `images`.
    fn step_gradients(
        mut model: Autoencoder,
        images: &Array4<f32>,
    ) -> (Vec<Array2<f32>>, Vec<Array2<f32>>) {
        model.train_step(&images.view());
        let decoder: Vec<*const Param> = model
            .decoder_params_mut()
            .into_iter()
            .map(|p| std::ptr::from_ref(p))
            .collect();
        let decoder_grads: Vec<Array2<f32>> = model
            .decoder_params_mut()
            .into_iter()
            .map(|p| p.grad.clone())
            .collect();
        let all = model.params_mut();
        let total = all.len();
        let encoder_grads: Vec<Array2<f32>> = all
            .into_iter()
            .filter(|p| !decoder.contains(&std::ptr::from_ref(&**p)))
            .map(|p| p.grad.clone())
            .collect();
        assert_eq!(encoder_grads.len() + decoder_grads.len(), total);
        assert!(!encoder_grads.is_empty() && !decoder_grads.is_empty());
        (encoder_grads, decoder_grads)
    }

    fn largest_difference(a: &[Array2<f32>], b: &[Array2<f32>]) -> f32 {
        a.iter()
            .zip(b)
            .flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()))
            .fold(0.0, f32::max)
    }

    /// A background and frames of it with a "robot" of random pixels somewhere different in each.
    fn scene(size: usize, rng: &mut ChaCha8Rng) -> (Array3<f32>, Array4<f32>) {
        let background = Array3::from_shape_fn((3, size, size), |_| rng.random_range(0.2..0.8f32));
        let mut images = Array4::zeros((4, 3, size, size));
        for mut frame in images.outer_iter_mut() {
            frame.assign(&background);
            let (r0, c0) = (rng.random_range(0..size - 3), rng.random_range(0..size - 3));
            for r in r0..r0 + 3 {
                for c in c0..c0 + 2 {
                    for ch in 0..3 {
                        frame[[ch, r, c]] = rng.random_range(0.0..1.0f32);
                    }
                }
            }
        }
        (background, images)
    }

    fn check(mut model: Autoencoder, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (background, images) = scene(model.config.image_size, &mut rng);
        model.init_background(&background);
        let weighted = |part| {
            let mut m = model.clone();
            m.set_loss_weighting(Some(LossWeighting {
                background: background.clone(),
                foreground_weight: 20.0,
                part,
            }));
            m
        };
        let (plain_enc, plain_dec) = step_gradients(model.clone(), &images);
        let (dec_enc, dec_dec) = step_gradients(weighted(WeightedPart::Decoder), &images);
        let (net_enc, net_dec) = step_gradients(weighted(WeightedPart::Network), &images);
        // The encoder's gradient is the plain MSE's, bit for bit…
        assert_eq!(dec_enc, plain_enc);
        // …while the decoder's is not, and weighting the whole network moves the encoder's too.
        let scale = plain_dec
            .iter()
            .flat_map(|g| g.iter().map(|v| v.abs()))
            .fold(0.0, f32::max);
        assert!(largest_difference(&dec_dec, &plain_dec) > 0.1 * scale);
        assert!(largest_difference(&net_dec, &plain_dec) > 0.1 * scale);
        let enc_scale = plain_enc
            .iter()
            .flat_map(|g| g.iter().map(|v| v.abs()))
            .fold(0.0, f32::max);
        assert!(largest_difference(&net_enc, &plain_enc) > 0.1 * enc_scale);
    }

    /// The codes of `config`'s network (seed 3) on `images`, with `background` as its empty arena.
    fn codes_of(
        config: &ModelConfig,
        background: &Array3<f32>,
        images: &Array4<f32>,
    ) -> Array2<f32> {
        let mut model = Autoencoder::new(config, 3).expect("valid config");
        model.init_background(background);
        model.evaluate(&images.view());
        model.last_codes().to_owned()
    }

    #[test]
    fn sensor_noise_above_the_support_threshold_makes_every_cell_the_robots() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (background, mut images) = scene(16, &mut rng);
        // Noise of up to 8 levels of 255 on every pixel: above the default threshold (4), below 0.1.
        images.mapv_inplace(|v| v + rng.random_range(-0.03..0.03f32));
        let whole_grid = codes_of(&small_keypoint_config(3, 0.0, false), &background, &images);
        let default = codes_of(&small_keypoint_config(3, 0.0, true), &background, &images);
        let mut above = small_keypoint_config(3, 0.0, true);
        if let Some(kp) = above.keypoints.as_mut() {
            kp.foreground_threshold = Some(0.1);
        }
        let above_noise = codes_of(&above, &background, &images);
        let gap = |a: &Array2<f32>, b: &Array2<f32>| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max)
        };
        assert!(
            gap(&default, &whole_grid) < 1e-5,
            "under the noise, the default threshold's softmax runs over the whole grid"
        );
        assert!(
            gap(&above_noise, &whole_grid) > 1e-2,
            "a threshold above the noise restricts it to the robot's cells"
        );
    }

    /// A 16² keypoint network of two keypoints, small enough to step in a test.
    fn small_keypoint_config(latent: usize, tie: f32, foreground_softmax: bool) -> ModelConfig {
        ModelConfig {
            image_size: 16,
            widths: vec![3, 4],
            latent,
            coord_channels: false,
            keypoints: Some(KeypointConfig {
                count: 2,
                sigma: 0.3,
                temperature: 2.0,
                decoder_layers: 2,
                links: false,
                chain: false,
                tie,
                foreground_softmax,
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

    #[test]
    fn weighting_the_decoder_leaves_the_keypoint_encoders_gradient_to_the_plain_mse() {
        for foreground_softmax in [false, true] {
            let config = small_keypoint_config(3, 0.0, foreground_softmax);
            check(Autoencoder::new(&config, 3).expect("valid config"), 21);
        }
    }

    #[test]
    fn the_links_start_with_the_robots_colour_over_the_background() {
        let config = ModelConfig {
            image_size: 8,
            widths: vec![3],
            latent: 4,
            coord_channels: false,
            keypoints: Some(KeypointConfig {
                count: 2,
                sigma: 0.3,
                temperature: 2.0,
                decoder_layers: 1,
                links: true,
                chain: false,
                tie: 0.0,
                foreground_softmax: true,
                foreground_threshold: None,
                concentration: 0.0,
                separation: 0.0,
                free: 0,
                pull: 0.0,
                positions: DecoderPositions::Linear,
                segment_length: None,
            }),
        };
        let mut model = Autoencoder::new(&config, 3).expect("valid config");
        let background = Array3::from_elem((3, 8, 8), 0.5f32);
        // Two frames, each with a few pixels of (0.9, 0.1, 0.5); the blue channel does not differ.
        let mut frames = Array4::from_elem((2, 3, 8, 8), 0.5f32);
        for (b, (r, c)) in [(0, (1, 2)), (0, (1, 3)), (1, (6, 6))] {
            frames[[b, 0, r, c]] = 0.9;
            frames[[b, 1, r, c]] = 0.1;
        }
        model.init_link_colour(&frames, &background);
        let colour = model
            .state_dict()
            .into_iter()
            .find(|(name, _, _)| name == "decoder.links.colour")
            .map(|(_, _, v)| v.to_vec())
            .expect("the links are in the state dict");
        let expected = (0.9f32 / 0.1).ln();
        let gain = colour[0] / expected;
        assert!(gain > 0.0, "red is drawn redder: {colour:?}");
        assert!((colour[1] / gain + expected).abs() < 1e-4, "{colour:?}");
        assert!(colour[2].abs() < 1e-6, "{colour:?}");
    }

    #[test]
    fn the_tie_adds_the_pull_towards_the_keypoints_to_the_decoders_positions() {
        let config = |tie, free| {
            let mut config = small_keypoint_config(5, tie, true);
            config.keypoints.as_mut().expect("keypoints").free = free;
            config
        };
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let (background, images) = scene(16, &mut rng);
        let step = |tie, free| {
            let mut model = Autoencoder::new(&config(tie, free), 3).expect("valid config");
            model.init_background(&background);
            model.train_step(&images.view());
            let buf = model.buffers.as_ref().expect("a step ran");
            // ∂L/∂(decoder.fc.bias) is Σ over the batch of ∂L/∂h.
            let pull = (&buf.h - &buf.feat).sum_axis(ndarray::Axis(1));
            let grad = model.dec_fc.bias.as_ref().expect("a bias").grad.clone();
            (grad, pull)
        };
        let (untied, pull) = step(0.0, 0);
        let batch = images.dim().0 as f32;
        let k = pull.len() / 2;
        // With `free` 1 the first keypoint's two rows (x and y) are not pulled.
        for free in [0, 1] {
            let (tied, _) = step(0.5, free);
            for (i, &p) in pull.iter().enumerate() {
                let pulled = if i % k >= free { 0.5 / batch * p } else { 0.0 };
                let expected = untied[[i, 0]] + pulled;
                assert!(
                    (tied[[i, 0]] - expected).abs() < 1e-5 * (1.0 + expected.abs()),
                    "free {free}, position {i}: {} against {expected}",
                    tied[[i, 0]]
                );
            }
        }
        assert!(
            pull[0].abs().max(pull[k].abs()) > 1e-3,
            "the free keypoint's position differs from it, so leaving it unpulled shows"
        );
    }

    #[test]
    fn the_pull_adds_the_way_to_the_decoders_positions_to_the_keypoints_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(25);
        let (background, images) = scene(16, &mut rng);
        let step = |pull, free| {
            let mut config = small_keypoint_config(5, 0.0, true);
            let kp = config.keypoints.as_mut().expect("keypoints");
            (kp.pull, kp.free) = (pull, free);
            let mut model = Autoencoder::new(&config, 3).expect("valid config");
            model.init_background(&background);
            model.train_step(&images.view());
            let buf = model.buffers.as_ref().expect("a step ran");
            (buf.dfeat.clone(), &buf.feat - &buf.h)
        };
        let (unpulled, way) = step(0.0, 0);
        let batch = images.dim().0 as f32;
        let k = way.nrows() / 2;
        assert!(
            way.row(0).iter().chain(way.row(k)).any(|d| d.abs() > 1e-3),
            "the first keypoint lies away from the decoder's first position, so leaving it free shows"
        );
        for free in [0, 1] {
            let (pulled, _) = step(0.5, free);
            for ((r, b), &d) in pulled.indexed_iter() {
                let pull = if r % k >= free {
                    0.5 / batch * way[[r, b]]
                } else {
                    0.0
                };
                let expected = unpulled[[r, b]] + pull;
                assert!(
                    (d - expected).abs() < 1e-6 * (1.0 + expected.abs()),
                    "free {free}, row {r}, sample {b}: {d} against {expected}"
                );
            }
        }
    }

    #[test]
    fn concentration_and_separation_move_only_the_gradient_before_the_keypoints() {
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        let (background, images) = scene(16, &mut rng);
        // After one step: the gradients of the parameters before the positions (the encoder's convolutions and
        // the keypoint convolution) and of those after them (`encoder.fc` and the whole decoder).
        let grads = |concentration: f32, separation: f32| {
            let mut config = small_keypoint_config(5, 0.0, true);
            let kp = config.keypoints.as_mut().expect("keypoints");
            (kp.concentration, kp.separation) = (concentration, separation);
            let mut model = Autoencoder::new(&config, 3).expect("valid config");
            model.init_background(&background);
            model.train_step(&images.view());
            let kp = model.bottleneck.keypoints().expect("keypoints");
            let mut before: Vec<Array2<f32>> = model
                .enc_conv
                .iter()
                .map(|c| c.weight.grad.clone())
                .collect();
            before.push(kp.conv.weight.grad.clone());
            let mut after = vec![
                model.enc_fc.weight.grad.clone(),
                model.dec_fc.weight.grad.clone(),
            ];
            after.extend(model.dec_conv.iter().map(|c| c.weight.grad.clone()));
            (before, after)
        };
        let (plain_before, plain_after) = grads(0.0, 0.0);
        for (concentration, separation) in [(0.5, 0.0), (0.0, 0.5)] {
            let (before, after) = grads(concentration, separation);
            for (i, (g, p)) in before.iter().zip(&plain_before).enumerate() {
                assert!(
                    (g - p).iter().any(|d| d.abs() > 1e-7),
                    "({concentration}, {separation}) reaches the encoder's layer {i}"
                );
            }
            assert_eq!(
                after, plain_after,
                "the layers after the positions see the plain loss"
            );
        }
    }

    #[test]
    fn weighting_the_decoder_leaves_the_dense_encoders_gradient_to_the_plain_mse() {
        let config = ModelConfig {
            image_size: 8,
            widths: vec![3, 4, 2],
            latent: 3,
            coord_channels: false,
            keypoints: None,
        };
        check(Autoencoder::new(&config, 3).expect("valid config"), 22);
    }
}
