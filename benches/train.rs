//! Trainer throughput: forward + backward + Adam step on preloaded batches of 64, for the paper's 128² network
//! and the small 64² one, on a 2-thread rayon pool — the quantities `../shared/peers/torch_ae.py --mode bench`
//! prints as "(a)". Besides the criterion groups (`train/step/default_b64`, `train/step/small_b64`, in
//! samples/s), each model gets a peer-style line: 5 warm-up batches, the median of 30 timed batches, and a
//! `RESULT {json}` line. Under `--test` every measurement runs a single step.
//!
//! `cargo bench --profile dev --bench train` (the dev profile is opt-level 3). `BENCH_THREADS` overrides the 2
//! threads, `BENCH_TIMED` the 30 timed batches. Each peer-style line also gives the CPU time per sample (all threads' on-CPU time from
//! `/proc/self/task/*/schedstat`), which a shared machine does not inflate the way it inflates wall time.
//! `BENCH_PEER_ONLY=1` stops after the peer-style lines (no criterion groups); `BENCH_MODEL=default` or
//! `small` measures one model only (what `benches/train_vs_torch.sh` runs). `BENCH_LAYERS=1` first prints a
//! per-layer profile of each model: forward, backward (weights + data) and BatchNorm + LeakyReLU of every
//! convolution at batch 64, the median of `BENCH_LAYER_REPS` (5) runs, plus im2col of the whole batch alone.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput};
use ndarray::Array2;
use ndarray::{Array4, s};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use snakefarm::train::adam::{Adam, AdamConfig};
use snakefarm::train::conv::{Conv2d, ConvTranspose2d};
use snakefarm::train::im2col::{TAPS, im2col};
use snakefarm::train::model::{Autoencoder, ModelConfig};
use snakefarm::train::norm::BnLeaky;

const BATCH: usize = 64;

/// `n` scenes like the peer's `--synthetic`: dark border, grey floor, a chain of 12 coloured discs.
#[allow(
    clippy::many_single_char_names,
    reason = "drawing code: x, y, k, r, b are the usual names"
)]
fn scenes(n: usize, size: usize, seed: u64) -> Array4<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Array4::zeros((n, 3, size, size));
    let k = size as f32 / 128.0;
    for b in 0..n {
        let mut img = out.slice_mut(s![b, .., .., ..]);
        img.fill(30.0 / 255.0);
        img.slice_mut(s![.., (20.0 * k) as usize..(108.0 * k) as usize, ..])
            .fill(0.5);
        let (mut x, mut y, mut yaw) = (
            rng.random_range(20.0..108.0) * k,
            rng.random_range(34.0..94.0) * k,
            rng.random_range(-3.1..3.1f32),
        );
        for link in 0..12 {
            let colour = [
                0.5 + 0.45 * (link as f32 * 0.5).cos(),
                0.5 + 0.45 * (link as f32 * 0.5 + 2.1).cos(),
                0.5 + 0.45 * (link as f32 * 0.5 + 4.2).cos(),
            ];
            let r = 3.5 * k;
            for py in 0..size {
                for px in 0..size {
                    if (px as f32 - x).powi(2) + (py as f32 - y).powi(2) <= r * r {
                        for c in 0..3 {
                            img[[c, py, px]] = colour[c];
                        }
                    }
                }
            }
            yaw += rng.random_range(-0.4..0.4);
            x = (x - 6.0 * k * yaw.cos()).clamp(6.0 * k, 122.0 * k);
            y = (y - 6.0 * k * yaw.sin()).clamp(26.0 * k, 102.0 * k);
        }
    }
    out
}

struct Setup {
    name: &'static str,
    model: Autoencoder,
    adam: Adam,
    data: Array4<f32>,
    next: usize,
}

impl Setup {
    fn new(name: &'static str, config: &ModelConfig, preload: usize) -> Self {
        let model = Autoencoder::new(config, 0).expect("valid config");
        Setup {
            name,
            model,
            adam: Adam::new(AdamConfig::default()),
            data: scenes(preload, config.image_size, 1),
            next: 0,
        }
    }

    fn step(&mut self) -> f64 {
        let batches = self.data.dim().0 / BATCH;
        let i = self.next % batches;
        self.next += 1;
        let x = self.data.slice(s![i * BATCH..(i + 1) * BATCH, .., .., ..]);
        let loss = self.model.train_step(&x);
        let mut params = self.model.params_mut();
        self.adam.step(&mut params);
        loss
    }
}

/// On-CPU time of every thread of this process so far, in seconds (Linux; `None` elsewhere).
fn process_cpu_s() -> Option<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        ns += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The peer's measurement: `warmup` untimed steps, then the median of `timed` steps.
fn peer_style(setup: &mut Setup, threads: usize, warmup: usize, timed: usize) {
    let params = setup.model.param_count();
    let macs = setup.model.macs_per_sample();
    println!(
        "model {}: input {0}x{0}x3 widths {} code {} | parameters: {params} | {:.1} M multiply-adds per sample forward | threads {threads}",
        setup.model.config.image_size,
        setup
            .model
            .config
            .widths
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("-"),
        setup.model.config.latent,
        macs as f64 / 1e6,
    );
    for _ in 0..warmup {
        black_box(setup.step());
    }
    let cpu0 = process_cpu_s();
    let mut times: Vec<f64> = (0..timed)
        .map(|_| {
            let t = Instant::now();
            black_box(setup.step());
            t.elapsed().as_secs_f64()
        })
        .collect();
    let cpu_per_sample_ms = cpu0
        .zip(process_cpu_s())
        .map_or(f64::NAN, |(a, b)| (b - a) * 1e3 / (timed * BATCH) as f64);
    let (min, max, sum) = (
        times.iter().copied().fold(f64::INFINITY, f64::min),
        times.iter().copied().fold(0.0, f64::max),
        times.iter().sum::<f64>(),
    );
    let med = median(&mut times);
    let rate = BATCH as f64 / med;
    println!(
        "(a) fwd+bwd+step, preloaded tensors [{}]: {rate:.1} samples/s (median of {timed} batches of {BATCH}: {:.1} ms; min {:.1} max {:.1} ms; mean rate {:.1} samples/s; {:.1} GFLOP/s)",
        setup.name,
        med * 1e3,
        min * 1e3,
        max * 1e3,
        BATCH as f64 * timed as f64 / sum,
        3.0 * 2.0 * macs as f64 * rate / 1e9,
    );
    println!(
        "    CPU time: {cpu_per_sample_ms:.3} ms per sample over all threads ({:.1} samples per CPU-second)",
        1e3 / cpu_per_sample_ms
    );
    println!(
        "RESULT {}",
        serde_json::json!({"model": setup.name, "threads": threads, "batch": BATCH, "params": params, "macs_fwd": macs,
            "a_preloaded": {"samples_per_s": rate, "median_batch_s": med, "batch_s_min": min, "batch_s_max": max,
            "samples_per_s_mean": BATCH as f64 * timed as f64 / sum, "cpu_ms_per_sample": cpu_per_sample_ms}})
    );
}

fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
    Array2::from_shape_fn((rows, cols), |_| rng.random_range(-1.0..1.0f32))
}

/// Median wall time of `reps` calls of `f`, in ms.
fn time_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    median(&mut t)
}

/// One convolution's row of the per-layer profile: forward, backward, BN + LeakyReLU forward and backward,
/// im2col of the whole batch (ms), and the GEMM rate of forward + backward.
fn layer_row(name: &str, shape: &str, macs: usize, reps: usize, times: [f64; 5]) -> f64 {
    let [fwd, bwd, bn_fwd, bn_bwd, cols] = times;
    println!(
        "  {name:<4} {shape:<22} fwd {fwd:7.2}  bwd {bwd:7.2}  bn fwd {bn_fwd:6.2}  bn bwd {bn_bwd:6.2}  im2col {cols:6.2} ms  ({:5.1} GFLOP/s conv fwd+bwd, median of {reps})",
        3.0 * 2.0 * macs as f64 / ((fwd + bwd) * 1e6),
    );
    fwd + bwd + bn_fwd + bn_bwd
}

/// BN + LeakyReLU forward and backward on `channels × n` values: (fwd ms, bwd ms).
fn bn_times(channels: usize, n: usize, reps: usize, rng: &mut ChaCha8Rng) -> (f64, f64) {
    let mut bn = BnLeaky::new(channels);
    let z0 = random(channels, n, rng);
    let (mut z, mut a, mut g) = (z0.clone(), Array2::zeros((channels, n)), z0.clone());
    let fwd = time_ms(reps, || {
        z.assign(&z0);
        bn.forward_train(z.view_mut(), a.view_mut());
    });
    let bwd = time_ms(reps, || {
        g.assign(&z0);
        bn.backward(z.view(), a.view(), g.view_mut());
    });
    (fwd, bwd)
}

/// The per-layer profile of one model at batch 64 on the current rayon pool (all times in ms; `bn` times
/// include one copy of the input, which the model does not make).
fn layer_profile(config: &ModelConfig, reps: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let b = BATCH;
    println!(
        "layers of the {0}² model, batch {b}, {1} threads:",
        config.image_size,
        rayon::current_num_threads()
    );
    let mut total = 0.0;
    let (mut cin, mut side) = (config.input_channels(), config.image_size);
    for (i, &cout) in config.widths.iter().enumerate() {
        let mut conv = Conv2d::new(cin, cout, side, side, &mut rng);
        let x = random(cin, b * side * side, &mut rng);
        let shw = (side / 2) * (side / 2);
        let mut y = Array2::zeros((cout, b * shw));
        let dy = random(cout, b * shw, &mut rng);
        let mut dx = Array2::zeros(x.dim());
        let fwd = time_ms(reps, || conv.forward(x.view(), b, y.view_mut()));
        let bwd = time_ms(reps, || {
            conv.backward(x.view(), dy.view(), b, (i > 0).then(|| dx.view_mut()));
        });
        let (bn_fwd, bn_bwd) = bn_times(cout, b * shw, reps, &mut rng);
        let mut cols = Array2::zeros((cin * TAPS, b * shw));
        let im = time_ms(reps, || {
            im2col(&x.view(), b, side, side, &mut cols.view_mut());
        });
        let macs = cout * cin * TAPS * shw * b;
        total += layer_row(
            &format!("E{}", i + 1),
            &format!("{cin}->{cout} {side}²->{}²", side / 2),
            macs,
            reps,
            [fwd, bwd, bn_fwd, bn_bwd, im],
        );
        cin = cout;
        side /= 2;
    }
    let mut outs: Vec<usize> = config.widths.iter().rev().skip(1).copied().collect();
    outs.push(3);
    for (j, &cout) in outs.iter().enumerate() {
        let last = j + 1 == outs.len();
        let mut conv = ConvTranspose2d::new(cin, cout, side, side, last, &mut rng);
        let big = 4 * side * side;
        let x = random(cin, b * side * side, &mut rng);
        let mut y = Array2::zeros((cout, b * big));
        let dy = random(cout, b * big, &mut rng);
        let mut dx = Array2::zeros(x.dim());
        let fwd = time_ms(reps, || conv.forward(x.view(), b, y.view_mut()));
        let bwd = time_ms(reps, || {
            conv.backward(x.view(), dy.view(), b, dx.view_mut());
        });
        let (bn_fwd, bn_bwd) = if last {
            (0.0, 0.0)
        } else {
            bn_times(cout, b * big, reps, &mut rng)
        };
        let mut cols = Array2::zeros((cout * TAPS, b * side * side));
        let im = time_ms(reps, || {
            im2col(&dy.view(), b, 2 * side, 2 * side, &mut cols.view_mut());
        });
        let macs = cout * cin * TAPS * side * side * b;
        total += layer_row(
            &format!("D{}", j + 2),
            &format!("{cin}->{cout} {side}²->{}²", 2 * side),
            macs,
            reps,
            [fwd, bwd, bn_fwd, bn_bwd, im],
        );
        cin = cout;
        side *= 2;
    }
    println!("  sum of conv + BN rows: {total:.1} ms per batch of {b}");
}

fn main() {
    let test_mode = std::env::args().any(|a| a == "--test");
    let threads: usize = std::env::var("BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let preload = if test_mode { BATCH } else { 1024 };
    let only = std::env::var("BENCH_MODEL").ok();
    let models: Vec<(&'static str, ModelConfig)> = [
        ("default_b64", ModelConfig::paper(25)),
        ("small_b64", ModelConfig::small(25)),
    ]
    .into_iter()
    .filter(|(name, _)| only.as_deref().is_none_or(|m| name.starts_with(m)))
    .collect();
    if std::env::var_os("BENCH_LAYERS").is_some() {
        let reps = std::env::var("BENCH_LAYER_REPS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(5);
        for (_, config) in &models {
            pool.install(|| layer_profile(config, if test_mode { 1 } else { reps }));
        }
    }
    let mut setups: Vec<Setup> = pool.install(|| {
        models
            .iter()
            .map(|(name, config)| Setup::new(name, config, preload))
            .collect()
    });
    for setup in &mut setups {
        let timed = std::env::var("BENCH_TIMED")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(30);
        let (warmup, timed) = if test_mode { (0, 1) } else { (5, timed) };
        pool.install(|| peer_style(setup, threads, warmup, timed));
    }
    if std::env::var_os("BENCH_PEER_ONLY").is_some() {
        return;
    }
    let mut criterion = Criterion::default().configure_from_args();
    if !test_mode {
        criterion = criterion.sample_size(10);
    }
    let mut group = criterion.benchmark_group("train/step");
    group.throughput(Throughput::Elements(BATCH as u64));
    for setup in &mut setups {
        let name = setup.name;
        group.bench_function(name, |b| {
            b.iter(|| pool.install(|| black_box(setup.step())));
        });
    }
    group.finish();
    criterion.final_summary();
}
