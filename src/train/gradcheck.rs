//! train (tests): every layer's backward pass and the whole network's against central finite differences.
//! Each check compares the analytic directional derivative ⟨∇L, d⟩ with (L(θ + εd) − L(θ − εd)) / 2ε for a
//! random direction d, and a few single coordinates, with L = ⟨layer(x), r⟩ for a random r.

use ndarray::{Array2, Array3, Array4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::conv::{Conv2d, ConvTranspose2d};
use super::linear::Linear;
use super::lstm::LstmNet;
use super::model::{
    Autoencoder, DecoderPositions, KeypointConfig, LossWeighting, ModelConfig, WeightedPart,
};
use super::norm::BnLeaky;

fn random(shape: (usize, usize), rng: &mut ChaCha8Rng) -> Array2<f32> {
    Array2::from_shape_fn(shape, |_| rng.random_range(-1.0..1.0))
}

fn dot(a: &Array2<f32>, b: &Array2<f32>) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

/// Checks `analytic` against the central difference of `loss` along `dir`.
fn assert_close(what: &str, analytic: f64, plus: f64, minus: f64, eps: f64) {
    let numeric = (plus - minus) / (2.0 * eps);
    let tol = 2e-2 * numeric.abs().max(analytic.abs()).max(1e-2);
    assert!(
        (analytic - numeric).abs() <= tol,
        "{what}: analytic {analytic} vs numeric {numeric}"
    );
}

#[test]
fn conv2d_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (batch, cin, cout, h) = (3, 2, 3, 6);
    let mut conv = Conv2d::new(cin, cout, h, h, &mut rng);
    let x = random((cin, batch * h * h), &mut rng);
    let r = random((cout, batch * h * h / 4), &mut rng);
    let mut y = Array2::zeros(r.dim());
    let mut dx = Array2::zeros(x.dim());
    conv.forward(x.view(), batch, y.view_mut());
    conv.backward(x.view(), r.view(), batch, Some(dx.view_mut()));
    let loss = |conv: &mut Conv2d, x: &Array2<f32>| {
        let mut y = Array2::zeros(r.dim());
        conv.forward(x.view(), batch, y.view_mut());
        dot(&y, &r)
    };
    let eps = 1e-2;
    let dir = random(x.dim(), &mut rng);
    let (xp, xm) = (&x + &(&dir * eps as f32), &x - &(&dir * eps as f32));
    let (lp, lm) = (loss(&mut conv, &xp), loss(&mut conv, &xm));
    assert_close("conv dx", dot(&dx, &dir), lp, lm, eps);
    let grad = conv.weight.grad.clone();
    let dirw = random(grad.dim(), &mut rng);
    let w0 = conv.weight.value.clone();
    conv.weight.value = &w0 + &(&dirw * eps as f32);
    let lp = loss(&mut conv, &x);
    conv.weight.value = &w0 - &(&dirw * eps as f32);
    let lm = loss(&mut conv, &x);
    assert_close("conv dW", dot(&grad, &dirw), lp, lm, eps);
}

#[test]
fn conv_transpose_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (batch, cin, cout, h) = (3, 3, 2, 3);
    let mut conv = ConvTranspose2d::new(cin, cout, h, h, true, &mut rng);
    let x = random((cin, batch * h * h), &mut rng);
    let r = random((cout, batch * 4 * h * h), &mut rng);
    let mut y = Array2::zeros(r.dim());
    let mut dx = Array2::zeros(x.dim());
    conv.forward(x.view(), batch, y.view_mut());
    conv.backward(x.view(), r.view(), batch, dx.view_mut());
    let loss = |conv: &mut ConvTranspose2d, x: &Array2<f32>| {
        let mut y = Array2::zeros(r.dim());
        conv.forward(x.view(), batch, y.view_mut());
        dot(&y, &r)
    };
    let eps = 1e-2;
    let dir = random(x.dim(), &mut rng);
    let (lp, lm) = (
        loss(&mut conv, &(&x + &(&dir * eps as f32))),
        loss(&mut conv, &(&x - &(&dir * eps as f32))),
    );
    assert_close("convT dx", dot(&dx, &dir), lp, lm, eps);
    let grad = conv.weight.grad.clone();
    let dirw = random(grad.dim(), &mut rng);
    let w0 = conv.weight.value.clone();
    conv.weight.value = &w0 + &(&dirw * eps as f32);
    let lp = loss(&mut conv, &x);
    conv.weight.value = &w0 - &(&dirw * eps as f32);
    let lm = loss(&mut conv, &x);
    conv.weight.value = w0;
    assert_close("convT dW", dot(&grad, &dirw), lp, lm, eps);
    // The bias gradient is the sum of r over each output channel.
    let bias = conv.bias.as_ref().expect("built with a bias");
    for c in 0..cout {
        let expected: f32 = r.row(c).sum();
        assert!((bias.grad[[c, 0]] - expected).abs() < 1e-3, "bias {c}");
    }
}

#[test]
fn batchnorm_leaky_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (channels, n) = (3, 40);
    let mut bn = BnLeaky::new(channels);
    bn.gamma.value = random((channels, 1), &mut rng) + 1.5;
    bn.beta.value = random((channels, 1), &mut rng) * 0.3;
    let z = random((channels, n), &mut rng) * 2.0 + 0.5;
    let r = random((channels, n), &mut rng);
    let loss = |bn: &mut BnLeaky, z: &Array2<f32>| {
        let (mut zz, mut a) = (z.clone(), Array2::zeros(z.dim()));
        bn.forward_train(zz.view_mut(), a.view_mut());
        dot(&a, &r)
    };
    let (mut xhat, mut a) = (z.clone(), Array2::zeros(z.dim()));
    bn.forward_train(xhat.view_mut(), a.view_mut());
    let mut g = r.clone();
    bn.backward(xhat.view(), a.view(), g.view_mut());
    let eps = 1e-3;
    let dir = random(z.dim(), &mut rng);
    let (lp, lm) = (
        loss(&mut bn, &(&z + &(&dir * eps as f32))),
        loss(&mut bn, &(&z - &(&dir * eps as f32))),
    );
    assert_close("bn dz", dot(&g, &dir), lp, lm, eps);
    let (dgamma, dbeta) = (bn.gamma.grad.clone(), bn.beta.grad.clone());
    for c in 0..channels {
        let g0 = bn.gamma.value[[c, 0]];
        bn.gamma.value[[c, 0]] = g0 + eps as f32;
        let lp = loss(&mut bn, &z);
        bn.gamma.value[[c, 0]] = g0 - eps as f32;
        let lm = loss(&mut bn, &z);
        bn.gamma.value[[c, 0]] = g0;
        assert_close("bn dgamma", f64::from(dgamma[[c, 0]]), lp, lm, eps);
        let b0 = bn.beta.value[[c, 0]];
        bn.beta.value[[c, 0]] = b0 + eps as f32;
        let lp = loss(&mut bn, &z);
        bn.beta.value[[c, 0]] = b0 - eps as f32;
        let lm = loss(&mut bn, &z);
        bn.beta.value[[c, 0]] = b0;
        assert_close("bn dbeta", f64::from(dbeta[[c, 0]]), lp, lm, eps);
    }
}

#[test]
fn batchnorm_running_statistics_follow_pytorch_and_drive_eval_mode() {
    let mut bn = BnLeaky::new(1);
    // One channel, values 1..=4: mean 2.5, biased var 1.25, unbiased 5/3.
    let mut z = Array2::from_shape_vec((1, 4), vec![1.0, 2.0, 3.0, 4.0]).expect("shape");
    let mut a = Array2::zeros((1, 4));
    bn.forward_train(z.view_mut(), a.view_mut());
    assert!((bn.running_mean[0] - 0.25).abs() < 1e-6);
    assert!((bn.running_var[0] - (0.9 + 0.1 * 5.0 / 3.0)).abs() < 1e-6);
    // Train mode normalises with the batch: x̂ of 4 is 1.5/√1.25; a negative x̂ is scaled by 0.2.
    assert!((a[[0, 3]] - 1.5 / (1.25f32 + 1e-5).sqrt()).abs() < 1e-5);
    assert!((a[[0, 0]] - 0.2 * -1.5 / (1.25f32 + 1e-5).sqrt()).abs() < 1e-5);
    // Eval mode uses the running statistics instead.
    let input = Array2::from_shape_vec((1, 2), vec![0.25, 3.0]).expect("shape");
    let mut out = Array2::zeros((1, 2));
    bn.forward_eval(input.view(), out.view_mut());
    let sd = (bn.running_var[0] + 1e-5).sqrt();
    assert!(out[[0, 0]].abs() < 1e-6);
    assert!((out[[0, 1]] - (3.0 - 0.25) / sd).abs() < 1e-5);
    assert_eq!(bn.batches_tracked, 1);
}

#[test]
fn linear_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let mut lin = Linear::new(4, 3, true, &mut rng);
    let x = random((4, 5), &mut rng);
    let r = random((3, 5), &mut rng);
    let mut dx = Array2::zeros(x.dim());
    lin.backward(x.view(), r.view(), Some(dx.view_mut()));
    let loss = |lin: &Linear, x: &Array2<f32>| {
        let mut y = Array2::zeros(r.dim());
        lin.forward(x.view(), y.view_mut());
        dot(&y, &r)
    };
    let eps = 1e-2;
    let dir = random(x.dim(), &mut rng);
    let (lp, lm) = (
        loss(&lin, &(&x + &(&dir * eps as f32))),
        loss(&lin, &(&x - &(&dir * eps as f32))),
    );
    assert_close("linear dx", dot(&dx, &dir), lp, lm, eps);
    let dirw = random(lin.weight.value.dim(), &mut rng);
    let w0 = lin.weight.value.clone();
    lin.weight.value = &w0 + &(&dirw * eps as f32);
    let lp = loss(&lin, &x);
    lin.weight.value = &w0 - &(&dirw * eps as f32);
    let lm = loss(&lin, &x);
    assert_close("linear dW", dot(&lin.weight.grad, &dirw), lp, lm, eps);
}

#[test]
fn whole_network_gradient_matches_finite_differences() {
    network_gradient_check(None, false);
}

#[test]
fn coordinate_planes_gradient_matches_finite_differences() {
    network_gradient_check(None, true);
}

#[test]
fn foreground_weighted_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let background = Array3::from_shape_fn((3, 8, 8), |_| rng.random_range(0.0..1.0f32));
    network_gradient_check(
        Some(LossWeighting {
            background,
            foreground_weight: 20.0,
            part: WeightedPart::Network,
        }),
        false,
    );
}

/// The small keypoint network of the gradient checks, its background set, and the generator that drew it.
fn small_keypoint_model(foreground_softmax: bool) -> (Autoencoder, Array3<f32>, ChaCha8Rng) {
    small_keypoint_model_with(foreground_softmax, false)
}

fn small_keypoint_model_with(
    foreground_softmax: bool,
    links: bool,
) -> (Autoencoder, Array3<f32>, ChaCha8Rng) {
    let config = ModelConfig {
        image_size: 16,
        widths: vec![3, 4],
        latent: 3,
        coord_channels: false,
        keypoints: Some(KeypointConfig {
            count: 2,
            sigma: 0.3,
            temperature: 2.0,
            decoder_layers: 2,
            foreground_softmax,
            links,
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
    };
    let mut model = Autoencoder::new(&config, 3).expect("valid config");
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let background = Array3::from_shape_fn((3, 16, 16), |_| rng.random_range(0.2..0.8f32));
    model.init_background(&background);
    (model, background, rng)
}

#[test]
fn keypoint_network_gradient_matches_finite_differences() {
    let (model, _, _) = small_keypoint_model(false);
    // The Gaussian blobs curve faster than the convolutions: a smaller step keeps the central difference in
    // its quadratic regime.
    model_gradient_check(model, 1e-3);
}

#[test]
fn keypoint_network_with_coordinate_planes_gradient_matches_finite_differences() {
    // The keypoint encoder reads the colours minus the background and the two coordinate planes (this
    // combination once panicked on the input's channel count).
    let (model, background, _) = small_keypoint_model(true);
    let config = ModelConfig {
        coord_channels: true,
        ..model.config.clone()
    };
    let mut model = Autoencoder::new(&config, 3).expect("valid config");
    model.init_background(&background);
    model_gradient_check(model, 1e-3);
}

#[test]
fn keypoint_network_with_links_gradient_matches_finite_differences() {
    let (mut model, _, _) = small_keypoint_model_with(false, true);
    // Give the links a colour and a width of two pixels, so that their map reaches the loss and its
    // gradients are not zero.
    for (name, value) in [
        ("decoder.links.colour", vec![0.15f32, -0.1, 0.05]),
        ("decoder.links.log_width", vec![0.25f32.ln()]),
    ] {
        assert!(model.set_tensor(name, &value), "{name}");
    }
    model_gradient_check(model, 1e-3);
}

#[test]
fn keypoint_network_with_a_kinematic_chain_and_links_gradient_matches_finite_differences() {
    // The centred chain differs only inside train::kinematic, whose own test checks it; here its
    // single-coordinate differences land on a LeakyReLU kink of the encoder (tensor 7 is off by 60 % at
    // eps 1e-3 and within 5 % at 3e-3, where the segment length's second-order term is 11 %).
    let (model, background, _) = small_keypoint_model_with(false, true);
    let mut config = model.config.clone();
    let kp = config.keypoints.as_mut().expect("keypoints");
    (kp.positions, kp.chain) = (DecoderPositions::Kinematic, true);
    let mut model = Autoencoder::new(&config, 3).expect("valid config");
    model.init_background(&background);
    for (name, value) in [
        ("decoder.links.colour", vec![0.15f32, -0.1, 0.05]),
        ("decoder.links.log_width", vec![0.25f32.ln()]),
        ("decoder.kinematic.log_length", vec![0.4f32.ln()]),
    ] {
        assert!(model.set_tensor(name, &value), "{name}");
    }
    model_gradient_check(model, 1e-3);
}

#[test]
fn keypoint_network_with_foreground_softmax_gradient_matches_finite_differences() {
    let (model, background, mut rng) = small_keypoint_model(true);
    // The background with a small "robot" of random pixels somewhere different in each frame, so that each
    // softmax runs over part of the grid only; the last frame is the empty scene (the whole grid).
    let mut images = Array4::zeros((4, 3, 16, 16));
    for (b, mut frame) in images.outer_iter_mut().enumerate() {
        frame.assign(&background);
        if b < 3 {
            let (r0, c0) = (rng.random_range(0..12), rng.random_range(0..12));
            for r in r0..r0 + 4 {
                for c in c0..c0 + 3 {
                    for ch in 0..3 {
                        frame[[ch, r, c]] = rng.random_range(0.0..1.0f32);
                    }
                }
            }
        }
    }
    model_gradient_check_on(model, 1e-3, &images);
}

fn network_gradient_check(weighting: Option<LossWeighting>, coord_channels: bool) {
    let config = ModelConfig {
        image_size: 8,
        widths: vec![3, 4, 2],
        latent: 3,
        coord_channels,
        keypoints: None,
    };
    let mut model = // The single-coordinate differences are sensitive to where LeakyReLU kinks fall: with other seeds a
    // kink can sit inside ±eps (smaller eps drowns near-zero gradients in f32 noise instead).
    Autoencoder::new(&config, if coord_channels { 4 } else { 3 }).expect("valid config");
    model.set_loss_weighting(weighting);
    model_gradient_check(model, 1e-2);
}

fn model_gradient_check(model: Autoencoder, eps: f32) {
    let size = model.config.image_size;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let images = Array4::from_shape_fn((4, 3, size, size), |_| rng.random_range(0.0..1.0f32));
    model_gradient_check_on(model, eps, &images);
}

fn model_gradient_check_on(mut model: Autoencoder, eps: f32, images: &Array4<f32>) {
    let objective = |model: &mut Autoencoder| {
        model.train_step(&images.view());
        model.last_objective()
    };
    model.train_step(&images.view());
    let grads: Vec<Array2<f32>> = model.params_mut().iter().map(|p| p.grad.clone()).collect();
    // Along the normalised gradient the directional derivative is ‖∇L‖, with no cancellation between tensors
    // (a random direction sums terms of both signs, and the kinks of LeakyReLU then dominate the difference).
    let norm = grads.iter().map(|g| dot(g, g)).sum::<f64>().sqrt();
    let dirs: Vec<Array2<f32>> = grads.iter().map(|g| g / norm as f32).collect();
    let analytic = norm;
    let small = 1e-3f32;
    let values: Vec<Array2<f32>> = model.params_mut().iter().map(|p| p.value.clone()).collect();
    let at = |sign: f32, model: &mut Autoencoder| {
        for ((p, v), d) in model.params_mut().into_iter().zip(&values).zip(&dirs) {
            p.value = v + &(d * (sign * small));
        }
        objective(model)
    };
    let (lp, lm) = (at(1.0, &mut model), at(-1.0, &mut model));
    let directional = (analytic, lp, lm);
    // And one coordinate per parameter tensor, so a wrong tensor cannot hide behind the others.
    for (k, (v, g)) in values.iter().zip(&grads).enumerate() {
        let flat = v.len() / 2;
        let (r, c) = (flat / v.ncols(), flat % v.ncols());
        let eval = |delta: f32, model: &mut Autoencoder| {
            for (j, (p, v0)) in model.params_mut().into_iter().zip(&values).enumerate() {
                p.value.assign(v0);
                if j == k {
                    p.value[[r, c]] += delta;
                }
            }
            objective(model)
        };
        let (lp, lm) = (eval(eps, &mut model), eval(-eps, &mut model));
        let numeric = (lp - lm) / (2.0 * f64::from(eps));
        let analytic = f64::from(g[[r, c]]);
        // The absolute term covers f32 noise on coordinates whose gradient is ≈ 0.
        let tol = 5e-2 * numeric.abs().max(analytic.abs()) + 1e-6;
        assert!(
            (numeric - analytic).abs() <= tol,
            "tensor {k}: analytic {analytic} vs numeric {numeric}"
        );
    }
    assert_close(
        "network",
        directional.0,
        directional.1,
        directional.2,
        f64::from(small),
    );
}

#[test]
fn paper_and_small_networks_have_the_peers_parameter_counts() {
    let mut paper = Autoencoder::new(&ModelConfig::paper(25), 0).expect("valid");
    assert_eq!(paper.param_count(), 1_042_012);
    assert_eq!(paper.macs_per_sample(), 39_321_600 + 2 * 128 * 25);
    let mut small = Autoencoder::new(&ModelConfig::small(25), 0).expect("valid");
    assert_eq!(small.param_count(), 517_212);
}

#[test]
fn lstm_backpropagation_through_time_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (inputs, hidden, outputs, steps, batch) = (3, 4, 2, 5, 3);
    let mut net = LstmNet::new(inputs, hidden, outputs, &mut rng);
    let xs: Vec<Array2<f32>> = (0..steps)
        .map(|_| random((inputs, batch), &mut rng))
        .collect();
    let r = random((outputs, batch), &mut rng);
    let loss = |net: &LstmNet, xs: &[Array2<f32>]| dot(&net.forward(xs).0, &r);
    let (_, tape) = net.forward(&xs);
    let dxs = net.backward(&tape, r.view());
    let eps = 1e-2;
    // Each step's input, the first one through every later step's recurrence.
    for t in [0, steps - 1] {
        let dir = random((inputs, batch), &mut rng);
        let shifted = |sign: f32| {
            let mut xs = xs.clone();
            xs[t] = &xs[t] + &(&dir * (sign * eps as f32));
            loss(&net, &xs)
        };
        assert_close(
            &format!("lstm dx[{t}]"),
            dot(&dxs[t], &dir),
            shifted(1.0),
            shifted(-1.0),
            eps,
        );
    }
    // Every parameter tensor along a random direction.
    let grads: Vec<Array2<f32>> = net.params_mut().iter().map(|p| p.grad.clone()).collect();
    for (k, g) in grads.iter().enumerate() {
        let dir = random(g.dim(), &mut rng);
        let v0 = net.params_mut()[k].value.clone();
        let mut at = |sign: f32| {
            net.params_mut()[k].value = &v0 + &(&dir * (sign * eps as f32));
            loss(&net, &xs)
        };
        let (lp, lm) = (at(1.0), at(-1.0));
        net.params_mut()[k].value = v0;
        assert_close(&format!("lstm parameter {k}"), dot(g, &dir), lp, lm, eps);
    }
    // The forget gate starts open.
    assert!(
        net.bias
            .value
            .slice(ndarray::s![hidden..2 * hidden, ..])
            .iter()
            .all(|&b| (b - 1.0).abs() < f32::EPSILON)
    );
}
