//! Generation benchmarks, one core: the bare per-frame floor (physics, render, fast PNG) next to the full
//! farm writing MCAP files, so that their ratio comes from one run. Ids are `stage/variant/size`; throughput is
//! in frames. `benches/generate.sh` adds `--jobs` scaling, the paper preset and peak RSS with the release binary.

use std::hint::black_box;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use image::ImageEncoder as _;
use snakefarm::recording::writer::ImageEncoding;
use snakefarm::schema::frame::FrameState;
use snakefarm::sim::camera::Camera;
use snakefarm::sim::episode::Episode;
use snakefarm::sim::farm::{self, GenerateConfig, Shard};

const FRAMES: u64 = 600;

fn config(width_px: u32) -> GenerateConfig {
    let mut config = GenerateConfig {
        episodes: 1,
        frames_per_episode: FRAMES,
        ..GenerateConfig::default()
    };
    config.sim.camera.width_px = width_px;
    config.sim.camera.height_px = width_px;
    config
}

/// The floor: physics + render (+ fast PNG) per frame, no MCAP.
fn floor(c: &mut Criterion) {
    let mut group = c.benchmark_group("floor");
    group.throughput(Throughput::Elements(FRAMES));
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    let cfg = config(128);
    group.bench_function("physics/128", |b| {
        b.iter(|| {
            let mut episode = Episode::new(&cfg.sim, 1).unwrap();
            for _ in 1..FRAMES {
                episode.advance_frame();
            }
            black_box(episode.state());
        });
    });
    group.bench_function("physics+render/128", |b| {
        let mut camera = Camera::new(&cfg.sim).unwrap();
        let mut state = FrameState::default();
        b.iter(|| {
            let mut episode = Episode::new(&cfg.sim, 1).unwrap();
            for frame in 0..FRAMES {
                if frame > 0 {
                    episode.advance_frame();
                }
                episode.state_into(&mut state);
                black_box(camera.render(&state));
            }
        });
    });
    group.bench_function("physics+render+png/128", |b| {
        let mut camera = Camera::new(&cfg.sim).unwrap();
        let mut state = FrameState::default();
        let mut png = Vec::new();
        b.iter(|| {
            let mut episode = Episode::new(&cfg.sim, 1).unwrap();
            for frame in 0..FRAMES {
                if frame > 0 {
                    episode.advance_frame();
                }
                episode.state_into(&mut state);
                let rgb = camera.render(&state);
                png.clear();
                image::codecs::png::PngEncoder::new(&mut png)
                    .write_image(rgb, 128, 128, image::ExtendedColorType::Rgb8)
                    .unwrap();
                black_box(&png);
            }
        });
    });
    group.finish();
}

/// The full farm on one thread: simulate, render, encode, write and sync an MCAP file, digest it.
fn generate(c: &mut Criterion) {
    let mut group = c.benchmark_group("generate");
    group.throughput(Throughput::Elements(FRAMES));
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    for (name, encoding) in [("raw", ImageEncoding::Raw), ("png", ImageEncoding::Png)] {
        let mut cfg = config(128);
        cfg.mcap.image_encoding = encoding;
        group.bench_function(format!("{name}/128"), |b| {
            b.iter(|| {
                let dir = tempfile::tempdir().unwrap();
                let cancel = AtomicBool::new(false);
                pool.install(|| {
                    farm::generate(&cfg, Shard::default(), dir.path(), &|_| {}, &cancel).unwrap()
                })
            });
        });
    }
    group.finish();
}

criterion_group!(benches, floor, generate);
criterion_main!(benches);
