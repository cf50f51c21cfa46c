//! Trainer input path: training throughput with batches streamed from a dataset's shards (what `snakefarm
//! train` does: shuffle buffer, PNG decode on the pool, next batch prefetched) against the same steps on
//! batches already in memory, same model, batch 64, same 2-thread pool, interleaved runs, medians.
//!
//! ```text
//! cargo run --release -- run --out demo          # makes demo/dataset (or point BENCH_DATASET elsewhere)
//! cargo bench --bench train_stream               # BENCH_DATASET=demo/dataset BENCH_SIZE=64 BENCH_REPS=3
//! ```
//! Prints one line per run and a table: preloaded samples/s, streamed samples/s, ratio. The first 5 batches of
//! each run are warm-up; the next 30 are timed (`BENCH_TIMED`).

use std::time::Instant;

use ndarray::Array4;
use snakefarm::convert::Split;
use snakefarm::dataset::Dataset;
use snakefarm::train::adam::{Adam, AdamConfig};
use snakefarm::train::data::ImageSource;
use snakefarm::train::data::open_split;
use snakefarm::train::model::{Autoencoder, ModelConfig};

const BATCH: usize = 64;
const WARMUP: usize = 5;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Samples/s of `timed` steps after the warm-up, each batch taken from `next`.
fn run(
    model: &mut Autoencoder,
    adam: &mut Adam,
    timed: usize,
    mut next: impl FnMut() -> Array4<f32>,
) -> f64 {
    for _ in 0..WARMUP {
        let b = next();
        model.train_step(&b.view());
        adam.step(&mut model.params_mut());
    }
    let start = Instant::now();
    for _ in 0..timed {
        let b = next();
        model.train_step(&b.view());
        adam.step(&mut model.params_mut());
    }
    (timed * BATCH) as f64 / start.elapsed().as_secs_f64()
}

fn main() {
    if std::env::args().any(|a| a == "--test") {
        return; // `cargo test --benches`: nothing to check without a dataset
    }
    let root: String = env_or("BENCH_DATASET", "demo/dataset".to_string());
    let size: usize = env_or("BENCH_SIZE", 64);
    let reps: usize = env_or("BENCH_REPS", 3);
    let timed: usize = env_or("BENCH_TIMED", 30);
    let threads: usize = env_or("BENCH_THREADS", 2);
    let ds = Dataset::open(&root).unwrap_or_else(|e| {
        panic!("{root}: {e} (make it with `cargo run --release -- run --out demo` or set BENCH_DATASET)")
    });
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let config = ModelConfig::for_image_size(size, 25);
    let (mut pre, mut streamed) = (Vec::new(), Vec::new());
    pool.install(|| {
        let split = open_split(
            &ds,
            Split::Train,
            size,
            snakefarm::layout::columns::IMAGE,
            8192,
            &pool,
        )
        .expect("train split");
        // The preloaded batches: the first (WARMUP + timed) streamed ones, decoded once, cycled.
        let batches: Vec<Array4<f32>> = split
            .images
            .shuffled(BATCH, 1, 1)
            .take(WARMUP + timed)
            .collect::<Result<_, _>>()
            .expect("batches");
        for rep in 0..reps {
            let mut model = Autoencoder::new(&config, 0).expect("model");
            let mut adam = Adam::new(AdamConfig::default());
            let mut i = 0;
            let a = run(&mut model, &mut adam, timed, || {
                i += 1;
                batches[(i - 1) % batches.len()].clone()
            });
            let mut model = Autoencoder::new(&config, 0).expect("model");
            let mut adam = Adam::new(AdamConfig::default());
            let mut it = split.images.shuffled(BATCH, 7, rep + 1);
            let b = run(&mut model, &mut adam, timed, || {
                it.next().expect("enough batches").expect("readable")
            });
            println!(
                "rep {rep}: preloaded {a:.0} samples/s, streamed {b:.0} samples/s ({:.2})",
                b / a
            );
            pre.push(a);
            streamed.push(b);
        }
    });
    let ratios: Vec<f64> = pre.iter().zip(&streamed).map(|(a, b)| b / a).collect();
    println!(
        "\n| model | threads | preloaded samples/s | streamed from {root} | streamed / preloaded |"
    );
    println!("|---|---|---|---|---|");
    println!(
        "| {size}² | {threads} | {:.0} | {:.0} | {:.2} (median of {reps}) |",
        median(pre),
        median(streamed),
        median(ratios)
    );
}
