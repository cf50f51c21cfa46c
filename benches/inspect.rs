//! Benchmarks of the inspect stage: `inspect` from the summary on a 10 MB and a large file (constant time),
//! and `doctor`, `recover`, `cat` throughput against merely decompressing the same zstd chunks.
//!
//! The large size is `SNAKEFARM_BENCH_LARGE_MB` (default 1024). With `SNAKEFARM_BENCH_KEEP_DIR=DIR` the
//! generated files are written there and kept, so the Python peer can be timed on the same bytes:
//! `python ../shared/peers/raw_floor.py DIR/bench-10MB.mcap`.
//! Ids: `inspect/summary/10MB`, `inspect/summary/1024MB`, `doctor/10MB`, `recover/10MB`, `cat/ndjson/10MB`,
//! `decompress/zstd/10MB`.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mcap::records::{MessageHeader, Record};
use prost::Message as _;
use snakefarm::inspect::{
    CatConfig, DoctorConfig, InspectConfig, RecoverConfig, cat_file, doctor_file, inspect_file,
    recover_file,
};
use snakefarm::recording::reader::{McapFile, ScanOptions};
use snakefarm::schema::messages::{
    CompressedImage, PoseInFrame, foxglove_schema, timestamp_from_ns,
};

/// A file of about `size_mb` MB: `/camera` compressed images (4 KiB payloads) at 30 Hz and `/pose` at 300 Hz,
/// zstd chunks of 1 MiB. Returns the path and the message count.
fn generate(dir: &Path, size_mb: u64) -> (PathBuf, u64) {
    let path = dir.join(format!("bench-{size_mb}MB.mcap"));
    let out = BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .create(out)
        .unwrap();
    let cam_schema = foxglove_schema::<CompressedImage>();
    let pose_schema = foxglove_schema::<PoseInFrame>();
    let cs = w
        .add_schema(&cam_schema.name, &cam_schema.encoding, &cam_schema.data)
        .unwrap();
    let ps = w
        .add_schema(&pose_schema.name, &pose_schema.encoding, &pose_schema.data)
        .unwrap();
    let cam = w
        .add_channel(cs, "/camera", "protobuf", &BTreeMap::new())
        .unwrap();
    let pose = w
        .add_channel(ps, "/pose", "protobuf", &BTreeMap::new())
        .unwrap();
    // Pseudo-random payload bytes so that zstd does not shrink them to nothing (xorshift).
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut noise = |n: usize| -> Vec<u8> {
        (0..n)
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                if i % 4 == 0 { (state & 0xff) as u8 } else { 0 }
            })
            .collect()
    };
    let target = size_mb * 1_000_000;
    let (mut written, mut count, mut i) = (0u64, 0u64, 0u64);
    while written < target {
        let t = i * 3_333_333;
        let p = PoseInFrame {
            timestamp: Some(timestamp_from_ns(t)),
            frame_id: "world".into(),
            ..PoseInFrame::default()
        }
        .encode_to_vec();
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: pose,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &p,
        )
        .unwrap();
        written += p.len() as u64 / 3;
        count += 1;
        if i % 10 == 0 {
            let img = CompressedImage {
                timestamp: Some(timestamp_from_ns(t)),
                frame_id: "camera".into(),
                data: noise(4096).into(),
                format: "png".into(),
            }
            .encode_to_vec();
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: cam,
                    sequence: i as u32,
                    log_time: t,
                    publish_time: t,
                },
                &img,
            )
            .unwrap();
            written += img.len() as u64 / 3;
            count += 1;
        }
        i += 1;
    }
    w.finish().unwrap();
    (path, count)
}

/// The compressed chunk payloads and their uncompressed sizes.
fn chunk_payloads(path: &Path) -> Vec<(Vec<u8>, usize)> {
    // Read the chunk records through the summary's chunk indexes.
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            let start = ci.chunk_start_offset as usize;
            let body = &bytes[start + 9..start + ci.chunk_length as usize];
            match mcap::parse_record(mcap::records::op::CHUNK, body).unwrap() {
                Record::Chunk { header, data } => {
                    (data.into_owned(), header.uncompressed_size as usize)
                }
                _ => unreachable!("a chunk index points to a chunk"),
            }
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let keep = std::env::var_os("SNAKEFARM_BENCH_KEEP_DIR").map(PathBuf::from);
    let tmp = tempfile::tempdir().unwrap();
    let dir = keep.clone().unwrap_or_else(|| tmp.path().to_owned());
    std::fs::create_dir_all(&dir).unwrap();
    let large_mb: u64 = std::env::var("SNAKEFARM_BENCH_LARGE_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1024);
    let (small, small_count) = generate(&dir, 10);
    let (large, _) = generate(&dir, large_mb);

    let mut g = c.benchmark_group("inspect");
    g.sample_size(20);
    g.bench_function("summary/10MB", |b| {
        b.iter(|| black_box(inspect_file(&small, &InspectConfig::default()).unwrap()));
    });
    g.bench_function(format!("summary/{large_mb}MB"), |b| {
        b.iter(|| black_box(inspect_file(&large, &InspectConfig::default()).unwrap()));
    });
    g.throughput(Throughput::Elements(small_count));
    g.bench_function("scan/10MB", |b| {
        b.iter(|| black_box(inspect_file(&small, &InspectConfig { force_scan: true }).unwrap()));
    });
    g.finish();

    let mut g = c.benchmark_group("read");
    g.sample_size(10);
    g.throughput(Throughput::Elements(small_count));
    let payloads = chunk_payloads(&small);
    g.bench_function("decompress/zstd/10MB", |b| {
        b.iter(|| {
            for (p, n) in &payloads {
                black_box(zstd::bulk::decompress(p, *n).unwrap());
            }
        });
    });
    g.bench_function("doctor/10MB", |b| {
        b.iter(|| black_box(doctor_file(&small, &DoctorConfig::default()).unwrap()));
    });
    g.bench_function("cat/ndjson/10MB", |b| {
        b.iter(|| {
            black_box(cat_file(&small, &CatConfig::default(), &mut std::io::sink()).unwrap())
        });
    });
    let out = dir.join("bench-recovered.mcap");
    g.bench_function("recover/10MB", |b| {
        b.iter(|| {
            let _ = std::fs::remove_file(&out);
            black_box(
                recover_file(&RecoverConfig {
                    input: small.clone(),
                    output: out.clone(),
                    zstd_level: 1,
                    chunk_size_bytes: 1 << 20,
                })
                .unwrap(),
            )
        });
    });
    g.bench_function("scan/10MB", |b| {
        b.iter(|| {
            let mut census = snakefarm::inspect::census::Census::default();
            McapFile::open(&small)
                .unwrap()
                .scan(ScanOptions::STRICT, &mut census)
                .unwrap();
            black_box(census.message_count)
        });
    });
    g.finish();
    if keep.is_none() {
        drop(tmp);
    }
}

criterion_group!(inspect_benches, benches);
criterion_main!(inspect_benches);
