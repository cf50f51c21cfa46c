//! Domain randomisation benchmarks, one core: the full farm (simulate, render, encode, write an MCAP file) on
//! the fixed arena next to every randomisation group on with one camera, and with each added camera, plus
//! each camera's bare render and the bare encode of one image, so that the ratios come from one run. Ids are
//! `stage/variant/size`; throughput is in frames. `benches/randomise.sh` prints the table (medians).

use std::hint::black_box;
use std::io::Cursor;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use snakefarm::recording::writer::EpisodeWriter;
use snakefarm::sim::domain::RandomisationConfig;
use snakefarm::sim::draws::EpisodeDraws;
use snakefarm::sim::farm::{self, GenerateConfig, Shard};
use snakefarm::sim::rig::{CameraKind, CameraSpec, default_cameras};
use snakefarm::sim::views::EpisodeViews;

/// 4 episodes × 150 frames: several draws of the ranges per sample.
const EPISODES: u64 = 4;
const FRAMES: u64 = 150;

fn config(randomised: bool, extra: &[CameraKind]) -> GenerateConfig {
    config_with(randomised, true, extra)
}

/// `noise`: with the preset's sensor noise (without it the frames stay compressible).
fn config_with(randomised: bool, noise: bool, extra: &[CameraKind]) -> GenerateConfig {
    let mut config = GenerateConfig {
        episodes: EPISODES,
        frames_per_episode: FRAMES,
        ..GenerateConfig::default()
    };
    if randomised {
        config.randomisation = RandomisationConfig::randomised();
        if !noise {
            config.randomisation.appearance.noise_std = [0.0, 0.0];
        }
    }
    let mut cameras = default_cameras();
    for kind in extra {
        let name = match kind {
            CameraKind::Overhead => "overhead",
            CameraKind::Oblique => "oblique",
            CameraKind::Head => "head",
        };
        cameras.push(CameraSpec::of_kind(name, *kind));
    }
    config.cameras = cameras;
    config
}

/// The full farm on one thread.
fn generate(c: &mut Criterion) {
    let mut group = c.benchmark_group("generate");
    group.throughput(Throughput::Elements(EPISODES * FRAMES));
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let variants: [(&str, bool, bool, &[CameraKind]); 6] = [
        ("fixed", false, false, &[]),
        ("randomised", true, true, &[]),
        ("randomised-sensor-noise", true, false, &[]),
        ("randomised+oblique", true, true, &[CameraKind::Oblique]),
        ("randomised+head", true, true, &[CameraKind::Head]),
        (
            "randomised+oblique+head",
            true,
            true,
            &[CameraKind::Oblique, CameraKind::Head],
        ),
    ];
    for (name, randomised, noise, extra) in variants {
        let cfg = config_with(randomised, noise, extra);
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

/// One camera's bare render per frame (over the states of one episode), and the bare encode of one image.
fn camera(c: &mut Criterion) {
    let mut group = c.benchmark_group("camera");
    group.throughput(Throughput::Elements(FRAMES));
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    let cfg = config(true, &[CameraKind::Oblique, CameraKind::Head]);
    let seed = cfg.episode_seed(0);
    let draws = EpisodeDraws::draw(&cfg.sim, &cfg.randomisation, &cfg.cameras, seed);
    let mut views = EpisodeViews::new(&cfg.sim, &draws, seed).unwrap();
    let mut states = Vec::new();
    for frame in 0..FRAMES {
        if frame > 0 {
            views.episode.advance_frame();
        }
        states.push(views.episode.state());
    }
    for (index, name) in ["oblique", "head"].iter().enumerate() {
        group.bench_function(format!("render/{name}/128"), |b| {
            b.iter(|| {
                for state in &states {
                    black_box(views.render_extra(index, state));
                }
            });
        });
    }
    group.bench_function("render/overhead/128", |b| {
        b.iter(|| {
            for state in &states {
                black_box(views.render_overhead(state));
            }
        });
    });
    let images: Vec<Vec<u8>> = states
        .iter()
        .map(|s| views.render_extra(0, s).to_vec())
        .collect();
    group.bench_function("encode/oblique/128", |b| {
        b.iter(|| {
            let mut writer = EpisodeWriter::new(
                Cursor::new(Vec::with_capacity(8 << 20)),
                std::path::Path::new("bench.mcap"),
                &cfg.mcap,
                std::collections::BTreeMap::new(),
                128,
                128,
                8,
            )
            .unwrap();
            let camera = writer
                .add_camera("/camera/oblique/image", "camera_oblique")
                .unwrap();
            for (state, image) in states.iter().zip(&images) {
                writer
                    .write_camera_image(camera, state.frame_index, state.sim_time_ns, image)
                    .unwrap();
            }
            black_box(writer.finish().unwrap());
        });
    });
    group.finish();
}

criterion_group!(benches, generate, camera);
criterion_main!(benches);
