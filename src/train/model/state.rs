//! train: the autoencoder's state dict — PyTorch names, shapes and values of every parameter and BatchNorm
//! buffer, read for `model.safetensors` and checkpoints and written back when they are loaded.

use super::{Autoencoder, BnLeaky, Bottleneck, IMAGE_CHANNELS, Param};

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
    /// State-dict entries (parameters and BatchNorm buffers) in PyTorch order: (name, shape, values).
    /// `num_batches_tracked` is returned separately by [`Self::batch_counters`].
    #[must_use]
    pub(crate) fn state_dict(&self) -> Vec<(String, Vec<usize>, &[f32])> {
        let mut out = Vec::new();
        for (i, conv) in self.enc_conv.iter().enumerate() {
            push_param(&mut out, &format!("encoder.conv.{}", 3 * i), &conv.weight);
            if let Some(bn) = self.enc_bn.get(i) {
                push_bn(&mut out, &format!("encoder.conv.{}", 3 * i + 1), bn);
            }
        }
        if let Some(kp) = self.bottleneck.keypoints() {
            out.push((
                "encoder.input_background".into(),
                vec![
                    IMAGE_CHANNELS,
                    self.config.image_size,
                    self.config.image_size,
                ],
                kp.input_background
                    .as_slice()
                    .expect("invariant: contiguous"),
            ));
            push_param(&mut out, "encoder.keypoints", &kp.conv.weight);
            if let Some(b) = &kp.conv.bias {
                push_param(&mut out, "encoder.keypoints", b);
            }
            push_param(&mut out, "encoder.keypoints", &kp.log_temperature);
        }
        push_param(&mut out, "encoder.fc", &self.enc_fc.weight);
        if let Some(b) = &self.enc_fc.bias {
            push_param(&mut out, "encoder.fc", b);
        }
        push_param(&mut out, "decoder.fc", &self.dec_fc.weight);
        if let Some(b) = &self.dec_fc.bias {
            push_param(&mut out, "decoder.fc", b);
        }
        if let Bottleneck::Dense { bn0: bn } = &self.bottleneck {
            push_bn(&mut out, "decoder.bn0", bn);
        }
        for (j, conv) in self.dec_conv.iter().enumerate() {
            push_param(&mut out, &format!("decoder.deconv.{}", 3 * j), &conv.weight);
            if let Some(b) = &conv.bias {
                push_param(&mut out, &format!("decoder.deconv.{}", 3 * j), b);
            }
            if let Some(bn) = self.dec_bn.get(j) {
                push_bn(&mut out, &format!("decoder.deconv.{}", 3 * j + 1), bn);
            }
        }
        if let Some(kp) = self.bottleneck.keypoints() {
            push_param(&mut out, "decoder", &kp.background);
            if let Some(links) = &kp.links {
                for p in [&links.strength, &links.log_width, &links.colour] {
                    push_param(&mut out, "decoder.links", p);
                }
            }
            if let Some(chain) = &kp.kinematic {
                push_param(&mut out, "decoder.kinematic", &chain.log_length);
            }
        }
        out
    }

    /// `num_batches_tracked` of every BatchNorm layer, by state-dict prefix.
    #[must_use]
    pub(crate) fn batch_counters(&self) -> Vec<(String, i64)> {
        let mut out: Vec<(String, i64)> = self
            .enc_bn
            .iter()
            .enumerate()
            .map(|(i, bn)| (format!("encoder.conv.{}", 3 * i + 1), bn.batches_tracked))
            .collect();
        if let Bottleneck::Dense { bn0: bn } = &self.bottleneck {
            out.push(("decoder.bn0".into(), bn.batches_tracked));
        }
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
    pub(crate) fn set_tensor(&mut self, name: &str, values: &[f32]) -> bool {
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
            ["encoder", "input_background"] => {
                if let Some(kp) = self.bottleneck.keypoints_mut() {
                    set(kp.input_background.as_slice_mut().expect("contiguous"));
                }
            }
            ["encoder", "keypoints", field] => {
                if let Some(kp) = self.bottleneck.keypoints_mut() {
                    match *field {
                        "weight" => set(kp.conv.weight.value.as_slice_mut().expect("contiguous")),
                        "log_temperature" => {
                            set(kp.log_temperature.value.as_slice_mut().expect("contiguous"));
                        }
                        "bias" => {
                            if let Some(b) = kp.conv.bias.as_mut() {
                                set(b.value.as_slice_mut().expect("contiguous"));
                            }
                        }
                        _ => {}
                    }
                }
            }
            ["decoder", "background"] => {
                if let Some(kp) = self.bottleneck.keypoints_mut() {
                    set(kp.background.value.as_slice_mut().expect("contiguous"));
                }
            }
            ["decoder", "links", field] => {
                if let Some(links) = self
                    .bottleneck
                    .keypoints_mut()
                    .and_then(|kp| kp.links.as_mut())
                {
                    let p = match *field {
                        "strength" => Some(&mut links.strength),
                        "log_width" => Some(&mut links.log_width),
                        "colour" => Some(&mut links.colour),
                        _ => None,
                    };
                    if let Some(p) = p {
                        set(p.value.as_slice_mut().expect("contiguous"));
                    }
                }
            }
            ["decoder", "kinematic", "log_length"] => {
                if let Some(chain) = self
                    .bottleneck
                    .keypoints_mut()
                    .and_then(|kp| kp.kinematic.as_mut())
                {
                    set(chain.log_length.value.as_slice_mut().expect("contiguous"));
                }
            }
            ["decoder", "fc", "bias"] => {
                if let Some(b) = self.dec_fc.bias.as_mut() {
                    set(b.value.as_slice_mut().expect("contiguous"));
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
            ["decoder", "bn0", field] => {
                if let Some(bn) = self.bottleneck.dense_bn_mut() {
                    bn_set(bn, field, &mut set);
                }
            }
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
    pub(crate) fn set_batch_counter(&mut self, prefix: &str, value: i64) {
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
        let bn0 = self
            .bottleneck
            .dense_bn_mut()
            .map(|bn| ("decoder.bn0".to_string(), bn));
        for (name, bn) in bns.chain(bn0).chain(dec) {
            if name == prefix {
                bn.batches_tracked = value;
            }
        }
    }
}
