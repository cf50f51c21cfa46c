//! Dataset reader benchmarks on a real dataset (the farm at 128² → `convert`, lerobot profile): PNG → f32 NCHW
//! decode throughput on 1 and 2 threads (full and 2×2-downsampled), a whole shuffled epoch with tensors, and a
//! consumer with simulated compute with and without [`prefetch`]. Ids are `stage/variant/size`; throughput is
//! in frames. Run with `cargo bench --profile dev --bench dataset` (never a release build of the deps here).

use std::hint::black_box;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use snakefarm::convert::{ConvertConfig, Profile, Split, TopicMap};
use snakefarm::dataset::{
    Dataset, ImageScale, LoaderConfig, ShuffleLoader, TensorSpec, Tensors, images_nchw, prefetch,
};
use snakefarm::layout::columns as cols;
use snakefarm::sim::farm::{self, GenerateConfig, Shard};

const EPISODES: usize = 4;
const FRAMES: u64 = 300;
const BATCH: usize = 256;

/// Generates and converts a 128² dataset into `dir/ds`.
#[allow(
    clippy::field_reassign_with_default,
    reason = "nested settings; the config has no builder"
)]
fn dataset(dir: &std::path::Path) -> Dataset {
    let mut g = GenerateConfig::default();
    g.episodes = EPISODES as u64;
    g.frames_per_episode = FRAMES;
    g.sim.camera.width_px = 128;
    g.sim.camera.height_px = 128;
    let src = dir.join("src");
    farm::generate(&g, Shard::default(), &src, &|_| {}, &AtomicBool::new(false)).unwrap();
    let mut inputs: Vec<_> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    inputs.sort();
    let cfg = ConvertConfig {
        inputs,
        out: dir.join("ds"),
        profile: Profile::Lerobot,
        topics: TopicMap::snakefarm(),
        fps: None,
        time_source: snakefarm::convert::TimeSource::LogTime,
        tolerance_ms: None,
        horizons: vec![],
        episode_seconds: None,
        validation_fraction: 0.25,
        max_file_bytes: 100 << 20,
        task: "bench".into(),
        zstd_level: 1,
        image_zstd_level: None,
        frame_provenance: false,
        row_group_bytes: None,
        mapping: None,
    };
    snakefarm::convert::convert(&cfg, &|_| {}).unwrap();
    Dataset::open(dir.join("ds")).unwrap()
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

/// A stand-in for a training step: two passes over the images (about the cost of decoding them on one thread).
fn compute(t: &Tensors) -> f32 {
    let images = t.images.as_ref().unwrap();
    let mut acc = 0f32;
    for _ in 0..2 {
        acc += images.iter().map(|v| v * v).sum::<f32>();
    }
    acc
}

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let ep = ds.episodes()[0].episode_index;
    let batch = ds.episode(ep, &[cols::IMAGE]).unwrap().slice(0, BATCH);
    let images = batch.column(0).clone();

    let mut group = c.benchmark_group("decode");
    group.throughput(Throughput::Elements(BATCH as u64));
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    for threads in [1, 2] {
        let p = pool(threads);
        for (name, scale) in [
            ("png128", ImageScale::Full),
            ("png128-half", ImageScale::Half),
        ] {
            group.bench_function(format!("{name}/threads{threads}/{BATCH}"), |b| {
                b.iter(|| p.install(|| black_box(images_nchw(&images, scale, None).unwrap())));
            });
        }
    }
    group.finish();

    let spec = TensorSpec {
        image: Some(ImageScale::Full),
        image_column: None,
        floats: vec![cols::HEAD_POSE.into(), cols::ACTION.into()],
    };
    let loader = ShuffleLoader::new(
        &ds,
        Split::Train,
        LoaderConfig {
            batch_size: 64,
            buffer_rows: 512,
            seed: 1,
            drop_last: true,
            columns: spec.columns().into_iter().map(String::from).collect(),
        },
    )
    .unwrap();
    let frames = (loader.batches_per_epoch() * 64) as u64;
    let mut group = c.benchmark_group("epoch");
    group.throughput(Throughput::Elements(frames));
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    for threads in [1, 2] {
        let p = pool(threads);
        group.bench_function(format!("shuffle+tensors/threads{threads}/{frames}"), |b| {
            b.iter(|| {
                p.install(|| {
                    for batch in loader.epoch(0) {
                        black_box(spec.tensors(&batch.unwrap()).unwrap());
                    }
                });
            });
        });
    }
    // A consumer that computes on the calling thread while the pool (1 thread) decodes the next batch.
    let p = pool(1);
    group.bench_function(format!("compute/serial/{frames}"), |b| {
        b.iter(|| {
            for batch in loader.epoch(0) {
                let t = p.install(|| spec.tensors(&batch.unwrap()).unwrap());
                black_box(compute(&t));
            }
        });
    });
    group.bench_function(format!("compute/prefetch/{frames}"), |b| {
        b.iter(|| {
            let spec = spec.clone();
            let it = loader
                .epoch(0)
                .map(move |b| b.and_then(|b| spec.tensors(&b)));
            for t in prefetch(it, &p) {
                black_box(compute(&t.unwrap()));
            }
        });
    });
    group.finish();
}

criterion_group!(dataset_benches, benches);
criterion_main!(dataset_benches);
