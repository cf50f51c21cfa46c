//! Conversion benchmarks: MCAP → LeRobot dataset through the library (`convert::convert`), one worker thread and
//! two. Ids are `convert/<input>/<size>` (`size` = frames, `-j2` for two threads); throughput is in frames.
//! Inputs: our episodes (generated here, RawImage 128², 4 files) and, when a Python with the peer's packages is
//! available (`SNAKEFARM_PYTHON`, default `target/pyenv/bin/python`; peers in `SNAKEFARM_PEERS_DIR`, default
//! `../shared/peers`), the peer's one long recording (`write_mcap.py`, CompressedImage PNG 128²) cut into
//! 10 s episodes. `benches/convert_vs_peer.sh` compares against the peer's converter with the release binary.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use snakefarm::convert::{self, ConvertConfig, Profile, TopicMap, config};
use snakefarm::sim::farm::{self, GenerateConfig, Shard};

const OUR_EPISODES: u64 = 4;
const OUR_FRAMES: u64 = 300;
const PEER_FRAMES: u64 = 2000;

fn cfg(
    inputs: Vec<PathBuf>,
    out: PathBuf,
    topics: TopicMap,
    episode_seconds: Option<f64>,
) -> ConvertConfig {
    ConvertConfig {
        inputs,
        out,
        profile: Profile::Lerobot,
        topics,
        fps: None,
        time_source: snakefarm::convert::TimeSource::LogTime,
        tolerance_ms: None,
        horizons: vec![3, 20, 40],
        episode_seconds,
        validation_fraction: 0.1,
        max_file_bytes: config::DEFAULT_MAX_FILE_BYTES,
        task: config::DEFAULT_TASK.to_owned(),
        zstd_level: 1,
        image_zstd_level: None,
        frame_provenance: false,
        row_group_bytes: None,
        mapping: None,
    }
}

fn ours(dir: &Path) -> Vec<PathBuf> {
    let mut g = GenerateConfig {
        episodes: OUR_EPISODES,
        frames_per_episode: OUR_FRAMES,
        ..GenerateConfig::default()
    };
    g.sim.camera.width_px = 128;
    g.sim.camera.height_px = 128;
    farm::generate(&g, Shard::default(), dir, &|_| {}, &AtomicBool::new(false)).expect("generate");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files
}

/// The peer's recording, when its Python and script are available.
fn peer(dir: &Path) -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = std::env::var_os("SNAKEFARM_PYTHON")
        .map_or_else(|| root.join("target/pyenv/bin/python"), PathBuf::from);
    let peers = std::env::var_os("SNAKEFARM_PEERS_DIR")
        .map_or_else(|| root.join("../shared/peers"), PathBuf::from);
    let out = dir.join("peer.mcap");
    let ok = std::process::Command::new(&python)
        .arg(peers.join("write_mcap.py"))
        .arg(&out)
        .args(["--frames", &PEER_FRAMES.to_string()])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!(
            "convert/peer skipped: {} {} failed (set SNAKEFARM_PEERS_DIR to the project's shared/peers folder and SNAKEFARM_PYTHON to a Python with its requirements, e.g. the venv tests/run.sh makes)",
            python.display(),
            peers.join("write_mcap.py").display()
        );
    }
    ok.then_some(out)
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut cases: Vec<(String, u64, ConvertConfig)> = Vec::new();
    let our_files = ours(&dir.path().join("ours"));
    cases.push((
        "ours".into(),
        OUR_EPISODES * OUR_FRAMES,
        cfg(our_files, PathBuf::new(), TopicMap::snakefarm(), None),
    ));
    if let Some(p) = peer(dir.path()) {
        let topics = TopicMap {
            image: "/camera".into(),
            pose: "/snake/head".into(),
            pose_child_frame: None,
            link_poses: None,
            joint_states: None,
            joint_names: Vec::new(),
            command: None,
            numeric: Vec::new(),
            cameras: Vec::new(),
        };
        cases.push((
            "peer".into(),
            PEER_FRAMES,
            cfg(vec![p], PathBuf::new(), topics, Some(10.0)),
        ));
    }
    let mut group = c.benchmark_group("convert");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10));
    for (name, frames, base) in &cases {
        group.throughput(Throughput::Elements(*frames));
        for jobs in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(jobs)
                .build()
                .unwrap();
            let suffix = if jobs == 1 {
                String::new()
            } else {
                format!("-j{jobs}")
            };
            let mut run = 0u64;
            group.bench_function(format!("{name}/{frames}{suffix}"), |b| {
                b.iter(|| {
                    run += 1;
                    let mut c = base.clone();
                    c.out = dir.path().join(format!("out-{name}-{jobs}-{run}"));
                    let report = pool.install(|| convert::convert(&c, &|_| {})).unwrap();
                    std::fs::remove_dir_all(&c.out).unwrap();
                    report.frames
                });
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
