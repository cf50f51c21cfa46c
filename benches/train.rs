//! Trainer throughput: forward + backward + Adam step on preloaded batches of 64, for the paper's 128² network
//! and the small 64² one, on a 2-thread rayon pool — the quantities `../shared/peers/torch_ae.py --mode bench`
//! prints as "(a)". Besides the criterion groups (`train/step/default_b64`, `train/step/small_b64`, in
//! samples/s), each model gets a peer-style line: 5 warm-up batches, the median of 30 timed batches, and a
//! `RESULT {json}` line. Under `--test` every measurement runs a single step.
//!
//! `cargo bench --profile dev --bench train` (the dev profile is opt-level 3). `BENCH_THREADS` overrides the 2
//! threads, `BENCH_TIMED` the 30 timed batches. Each peer-style line also gives the CPU time per sample (all threads' on-CPU time from
//! `/proc/self/task/*/schedstat`), which a shared machine does not inflate the way it inflates wall time.
//! `BENCH_PEER_ONLY=1` stops after the peer-style lines (no criterion groups).

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput};
use ndarray::{Array4, s};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use snakefarm::train::adam::{Adam, AdamConfig};
use snakefarm::train::model::{Autoencoder, ModelConfig};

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
    let mut setups = pool.install(|| {
        vec![
            Setup::new("default_b64", &ModelConfig::paper(25), preload),
            Setup::new("small_b64", &ModelConfig::small(25), preload),
        ]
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
