//! Inspect, doctor, recover and cat on fixtures written here with the `mcap` writer (zstd, lz4, uncompressed,
//! many chunks, no summary), and on damaged copies: truncated, a flipped byte in a chunk, a missing or
//! conflicting channel. Each test asserts what the verbs report; recover's output must hold every intact
//! message. The corruption sweep truncates and flips bytes of a real multi-chunk file.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use mcap::records::{MessageHeader, Record};
use prost::Message as _;
use rand::{Rng as _, SeedableRng as _};
use snakefarm::inspect::{
    CatConfig, DoctorConfig, InspectConfig, RecoverConfig, cat_file, doctor_file, inspect_file,
    recover_file,
};
use snakefarm::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, McapFile, ScanOptions, ScanVisitor,
};
use snakefarm::schema::messages::{PoseInFrame, foxglove_schema};

/// Messages per channel in a fixture.
const MESSAGES_PER_CHANNEL: u64 = 300;

#[derive(Clone, Copy)]
pub(crate) struct Fixture {
    compression: Option<mcap::Compression>,
    chunk_size: Option<u64>,
    summary: bool,
}

/// Two channels (protobuf `foxglove.PoseInFrame` and schemaless JSON), an attachment and a metadata record.
pub(crate) fn write_fixture(f: Fixture) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .compression(f.compression)
        .compression_threads(0)
        .chunk_size(f.chunk_size)
        .use_chunks(f.chunk_size.is_some())
        .emit_summary_records(f.summary)
        .emit_summary_offsets(f.summary)
        .emit_statistics(f.summary)
        .emit_chunk_indexes(f.summary)
        .emit_attachment_indexes(f.summary)
        .emit_metadata_indexes(f.summary)
        .emit_message_indexes(f.summary)
        .library("fixture")
        .create(&mut out)
        .unwrap();
    let schema = foxglove_schema::<PoseInFrame>();
    let sid = w
        .add_schema(&schema.name, &schema.encoding, &schema.data)
        .unwrap();
    let pose = w
        .add_channel(sid, "/pose", "protobuf", &BTreeMap::new())
        .unwrap();
    let json = w.add_channel(0, "/json", "json", &BTreeMap::new()).unwrap();
    w.write_metadata(&mcap::records::Metadata {
        name: "snakefarm.episode".into(),
        metadata: [
            ("episode_uid".to_owned(), "seed7-ep000003".to_owned()),
            ("run_seed".to_owned(), "7".to_owned()),
        ]
        .into_iter()
        .collect(),
    })
    .unwrap();
    for i in 0..MESSAGES_PER_CHANNEL {
        let t = 1_000_000_000 + i * 10_000_000;
        let msg = PoseInFrame {
            frame_id: format!("world-{i}"),
            ..PoseInFrame::default()
        };
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: pose,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &msg.encode_to_vec(),
        )
        .unwrap();
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: json,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            format!(r#"{{"i":{i},"pad":"{}"}}"#, "x".repeat((i % 17) as usize)).as_bytes(),
        )
        .unwrap();
    }
    w.attach(&mcap::Attachment {
        log_time: 5,
        create_time: 6,
        name: "notes.txt".into(),
        media_type: "text/plain".into(),
        data: b"hello".as_slice().into(),
    })
    .unwrap();
    w.finish().unwrap();
    drop(w);
    out.into_inner()
}

pub(crate) const ZSTD_MANY: Fixture = Fixture {
    compression: Some(mcap::Compression::Zstd),
    chunk_size: Some(4096),
    summary: true,
};
const LZ4_MANY: Fixture = Fixture {
    compression: Some(mcap::Compression::Lz4),
    chunk_size: Some(4096),
    summary: true,
};
const PLAIN_MANY: Fixture = Fixture {
    compression: None,
    chunk_size: Some(4096),
    summary: true,
};
pub(crate) const NO_SUMMARY: Fixture = Fixture {
    compression: Some(mcap::Compression::Zstd),
    chunk_size: Some(4096),
    summary: false,
};

fn save(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Every message of a file, as (channel, sequence), read by a strict scan.
/// A chunk's offset, the (channel, sequence) of its messages, and its record length.
type ChunkMessages = (u64, Vec<(u16, u32)>, u64);

#[derive(Default)]
struct Messages {
    ids: Vec<(u16, u32)>,
    chunks: Vec<ChunkMessages>,
    damage: usize,
}

impl ScanVisitor for Messages {
    fn record(&mut self, _o: u64, _l: u64, r: &Record<'_>) {
        if let Record::Message { header, .. } = r {
            self.ids.push((header.channel_id, header.sequence));
        }
    }
    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        let mut in_chunk = Vec::new();
        for i in items {
            if let Record::Message { header, .. } = &i.record {
                in_chunk.push((header.channel_id, header.sequence));
            }
        }
        if *status == ChunkStatus::Ok {
            self.ids.extend(&in_chunk);
        } else {
            self.damage += 1;
        }
        self.chunks.push((info.offset, in_chunk, info.record_len));
    }
    fn damage(&mut self, _d: &Damage) {
        self.damage += 1;
    }
}

fn messages_of(path: &Path) -> Messages {
    let mut m = Messages::default();
    McapFile::open(path)
        .unwrap()
        .scan(ScanOptions::STRICT, &mut m)
        .unwrap();
    m
}

/// The MCAP magic every file starts with.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

fn recover(input: &Path, output: &Path) -> snakefarm::inspect::RecoverReport {
    let _ = std::fs::remove_file(output);
    recover_file(&RecoverConfig {
        input: input.to_owned(),
        output: output.to_owned(),
        zstd_level: 1,
        chunk_size_bytes: 64 * 1024,
    })
    .unwrap_or_else(|e| panic!("recover {}: {e:#}", input.display()))
}

#[test]
fn zstd_lz4_and_plain_chunks_inspect_from_the_summary_and_pass_doctor() {
    let dir = tempfile::tempdir().unwrap();
    for (name, f, codec) in [
        ("zstd", ZSTD_MANY, "zstd"),
        ("lz4", LZ4_MANY, "lz4"),
        ("plain", PLAIN_MANY, "none"),
    ] {
        let path = save(dir.path(), &format!("{name}.mcap"), &write_fixture(f));
        let r = inspect_file(&path, &InspectConfig::default()).unwrap();
        assert_eq!(
            r.source,
            snakefarm::inspect::report::ReportSource::Summary,
            "{name}"
        );
        assert_eq!(r.message_count, Some(2 * MESSAGES_PER_CHANNEL));
        assert_eq!(r.library.as_deref(), Some("fixture"));
        assert_eq!(r.compression.len(), 1);
        assert_eq!(r.compression[0].compression, codec);
        let chunks = messages_of(&path).chunks.len() as u64;
        assert!(chunks > 5, "{name}: many chunks ({chunks})");
        assert_eq!(r.chunks.count, chunks);
        assert_eq!(r.compression[0].chunk_count, chunks);
        assert_eq!(r.chunks.overlapping, 0);
        let topics: Vec<(&str, Option<u64>)> = r
            .channels
            .iter()
            .map(|c| (c.topic.as_str(), c.message_count))
            .collect();
        assert_eq!(
            topics,
            [
                ("/pose", Some(MESSAGES_PER_CHANNEL)),
                ("/json", Some(MESSAGES_PER_CHANNEL))
            ]
        );
        // 300 messages from t = 1 s to 3.99 s.
        assert_eq!(r.duration_ns, Some((MESSAGES_PER_CHANNEL - 1) * 10_000_000));
        let rate = r.channels[0].rate_hz.unwrap();
        assert!((rate - 300.0 / 2.99).abs() < 1e-9, "{rate}");
        assert_eq!((r.attachment_count, r.metadata_count), (1, 1));
        assert_eq!(
            r.episode.as_ref().unwrap().episode_uid.as_deref(),
            Some("seed7-ep000003")
        );
        assert_eq!(r.episode.as_ref().unwrap().run_seed, Some(7));
        let scanned = inspect_file(&path, &InspectConfig { force_scan: true }).unwrap();
        assert_eq!(scanned.message_count, r.message_count);
        assert_eq!(scanned.channels, r.channels);
        assert_eq!(scanned.compression, r.compression);
        let d = doctor_file(&path, &DoctorConfig::default()).unwrap();
        assert!(d.problems.is_empty(), "{name}: {:?}", d.problems);
        assert_eq!(d.messages, 2 * MESSAGES_PER_CHANNEL);
    }
}

#[test]
fn a_file_without_summary_is_scanned_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let path = save(dir.path(), "nosum.mcap", &write_fixture(NO_SUMMARY));
    let r = inspect_file(&path, &InspectConfig::default()).unwrap();
    assert!(
        matches!(r.source, snakefarm::inspect::report::ReportSource::Scan { ref reason } if reason == "no summary section"),
        "{:?}",
        r.source
    );
    assert_eq!(r.message_count, Some(2 * MESSAGES_PER_CHANNEL));
    assert_eq!(
        r.episode.unwrap().episode_uid.as_deref(),
        Some("seed7-ep000003")
    );
    assert!(
        doctor_file(&path, &DoctorConfig::default())
            .unwrap()
            .is_healthy()
    );
    let rec = recover(&path, &dir.path().join("out.mcap"));
    assert!(!rec.dropped.any());
    assert_eq!(rec.kept.messages, 2 * MESSAGES_PER_CHANNEL);
}

#[test]
fn cat_decodes_protobuf_and_json_and_filters() {
    let dir = tempfile::tempdir().unwrap();
    let path = save(dir.path(), "zstd.mcap", &write_fixture(ZSTD_MANY));
    let mut out = Vec::new();
    let config = CatConfig {
        topics: Some(
            ["/pose".to_owned(), "/json".to_owned()]
                .into_iter()
                .collect(),
        ),
        start_ns: Some(1_000_000_000),
        end_ns: Some(1_020_000_000),
        ..CatConfig::default()
    };
    let s = cat_file(&path, &config, &mut out).unwrap();
    assert_eq!(s.messages_written, 4);
    let lines: Vec<serde_json::Value> = out
        .split(|b| *b == b'\n')
        .filter(|l| !l.is_empty())
        .map(|l| serde_json::from_slice(l).unwrap())
        .collect();
    assert_eq!(lines[0]["topic"], "/pose");
    assert_eq!(lines[0]["schema"], "foxglove.PoseInFrame");
    assert_eq!(lines[0]["message"]["frameId"], "world-0");
    assert_eq!(lines[1]["message"]["i"], 0);
    assert_eq!(lines[1]["schema"], serde_json::Value::Null);
    assert_eq!(lines[3]["log_time_ns"], 1_010_000_000u64);
    assert_eq!(lines[3]["sequence"], 1);
}

#[test]
fn a_flipped_byte_in_a_chunk_drops_exactly_that_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_fixture(ZSTD_MANY);
    let good = save(dir.path(), "good.mcap", &bytes);
    let all = messages_of(&good);
    let (offset, lost, len) = all.chunks[3].clone();
    let mut bad = bytes.clone();
    bad[(offset + len / 2) as usize] ^= 0x55;
    let path = save(dir.path(), "flipped.mcap", &bad);
    let d = doctor_file(&path, &DoctorConfig::default()).unwrap();
    assert!(!d.is_healthy());
    assert!(
        d.problems
            .iter()
            .any(|p| p.check == snakefarm::inspect::doctor::Check::Chunk
                && p.at.is_some_and(|a| a.offset == offset)),
        "{:?}",
        d.problems
    );
    let out = dir.path().join("recovered.mcap");
    let r = recover(&path, &out);
    assert_eq!(r.dropped.chunks, 1);
    assert_eq!(r.dropped.messages, lost.len() as u64);
    assert_eq!(
        r.kept.messages,
        2 * MESSAGES_PER_CHANNEL - lost.len() as u64
    );
    let kept = messages_of(&out);
    assert_eq!(kept.damage, 0);
    let expected: Vec<(u16, u32)> = all
        .ids
        .iter()
        .copied()
        .filter(|m| !lost.contains(m))
        .collect();
    assert_eq!(kept.ids, expected);
    assert!(
        doctor_file(&out, &DoctorConfig::default())
            .unwrap()
            .is_healthy()
    );
}

#[test]
fn recover_copies_intact_chunks_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    // A flipped byte in an uncompressed chunk only breaks its CRC: that chunk is kept, not dropped
    // (`damage::recover_keeps_a_chunk_whose_only_fault_is_its_crc`), so the compressed fixtures are the ones
    // where exactly one chunk is lost.
    for fixture in [ZSTD_MANY, LZ4_MANY] {
        let bytes = write_fixture(fixture);
        let good = save(dir.path(), "good.mcap", &bytes);
        let input = messages_of(&good);
        let damaged = 2;
        let (offset, lost, len) = input.chunks[damaged].clone();
        let mut bad = bytes.clone();
        bad[(offset + len / 2) as usize] ^= 0x55;
        let path = save(dir.path(), "flipped.mcap", &bad);
        let out = dir.path().join("recovered.mcap");
        let _ = std::fs::remove_file(&out);
        let r = recover(&path, &out);
        // The flip breaks the chunk's data (dropped, with its messages) or, where the codec still decodes it
        // (lz4 literals), only its CRC (kept, rebuilt from its records): either way it is not copied as it is.
        let dropped = usize::try_from(r.dropped.chunks).unwrap();
        assert!(dropped <= 1, "{:?}", r.dropped);
        assert_eq!(
            r.dropped.messages,
            if dropped == 1 { lost.len() as u64 } else { 0 }
        );
        let written = std::fs::read(&out).unwrap();
        let output = messages_of(&out);
        let copies: std::collections::HashSet<&[u8]> = output
            .chunks
            .iter()
            .map(|(o, _, l)| &written[*o as usize..(*o + *l) as usize])
            .collect();
        for (i, (o, _, l)) in input.chunks.iter().enumerate() {
            let chunk = &bytes[*o as usize..(*o + *l) as usize];
            assert_eq!(
                copies.contains(chunk),
                i != damaged,
                "input chunk {i} at {o}: copied as it is iff intact"
            );
        }
        // The damaged chunk's neighbours are intact, so nothing but the damaged chunk is dropped or rebuilt.
        assert_eq!(output.chunks.len(), input.chunks.len() - dropped);
        assert!(
            doctor_file(&out, &DoctorConfig::default())
                .unwrap()
                .is_healthy()
        );
    }
}

#[test]
fn truncation_at_many_offsets_keeps_every_complete_message() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_fixture(PLAIN_MANY);
    let good = save(dir.path(), "good.mcap", &bytes);
    let all = messages_of(&good);
    let data_end = all.chunks.last().map(|c| c.0 + c.2).unwrap();
    let step = (data_end / 23).max(1);
    let mut cut = 9;
    while cut < bytes.len() as u64 {
        let path = save(dir.path(), "cut.mcap", &bytes[..cut as usize]);
        let out = dir.path().join("cut-recovered.mcap");
        let r = recover(&path, &out);
        // Messages whose whole record lies before the cut: uncompressed chunks make this exact.
        let complete = all
            .chunks
            .iter()
            .filter(|c| c.0 < cut)
            .map(|c| {
                if c.0 + c.2 <= cut {
                    c.1.len()
                } else {
                    complete_prefix(&bytes, c.0, cut)
                }
            })
            .sum::<usize>() as u64;
        assert_eq!(r.kept.messages, complete, "cut at {cut}");
        assert_eq!(r.dropped.truncated, cut < data_end, "cut at {cut}");
        let kept = messages_of(&out);
        assert_eq!(
            kept.ids[..],
            all.ids[..complete as usize],
            "cut at {cut}: a prefix, in order"
        );
        let d = doctor_file(&path, &DoctorConfig::default()).unwrap();
        assert!(!d.is_healthy(), "cut at {cut} must be reported");
        cut += step;
    }
}

/// Messages of the uncompressed chunk at `offset` whose records end before `cut`.
fn complete_prefix(bytes: &[u8], offset: u64, cut: u64) -> usize {
    let mut n = 0;
    let tail = &bytes[offset as usize..];
    let (items, _) = snakefarm::recording::reader::scan::expand_chunk(
        offset,
        &tail[..(cut - offset) as usize],
        true,
    );
    // Records start after the prefix (9) and the fixed header of an uncompressed chunk (40).
    let mut end = offset + 9 + 40;
    for i in items {
        end += 9 + i.len;
        if end <= cut && matches!(i.record, Record::Message { .. }) {
            n += 1;
        }
    }
    n
}

/// Offsets, lengths and ids of the channel records outside chunks.
#[derive(Default)]
struct Channels(Vec<(u64, u64, u16)>);
impl ScanVisitor for Channels {
    fn record(&mut self, o: u64, l: u64, r: &Record<'_>) {
        if let Record::Channel(c) = r {
            self.0.push((o, l, c.id));
        }
    }
    fn chunk(&mut self, _: &ChunkInfo, _: &[ChunkItem], _: &ChunkStatus) {}
    fn damage(&mut self, _: &Damage) {}
}

#[test]
fn a_missing_and_a_conflicting_channel_are_reported_and_recovered_around() {
    let dir = tempfile::tempdir().unwrap();
    let plain = Fixture {
        compression: None,
        chunk_size: None,
        summary: false,
    };
    let bytes = write_fixture(plain);
    // Find the channel records with our own scan.
    let path = save(dir.path(), "plain.mcap", &bytes);
    let mut ch = Channels::default();
    McapFile::open(&path)
        .unwrap()
        .scan(ScanOptions::STRICT, &mut ch)
        .unwrap();
    let (json_offset, json_len, json_id) = ch.0[1];
    // Missing: cut the `/json` channel record out.
    let mut missing = bytes[..json_offset as usize].to_vec();
    missing.extend_from_slice(&bytes[(json_offset + 9 + json_len) as usize..]);
    let missing_path = save(dir.path(), "missing.mcap", &missing);
    let d = doctor_file(&missing_path, &DoctorConfig::default()).unwrap();
    let unknown = d
        .problems
        .iter()
        .filter(|p| p.check == snakefarm::inspect::doctor::Check::MessageChannel)
        .count();
    assert_eq!(
        unknown as u64, MESSAGES_PER_CHANNEL,
        "one problem per orphan message"
    );
    let r = recover(&missing_path, &dir.path().join("missing-out.mcap"));
    assert_eq!(r.dropped.messages_without_channel, MESSAGES_PER_CHANNEL);
    assert_eq!(r.kept.messages, MESSAGES_PER_CHANNEL);
    assert!(r.dropped.any());
    // Conflicting: the `/json` channel record rewritten to redefine channel 1.
    let mut conflict = bytes.clone();
    let id_at = (json_offset + 9) as usize;
    conflict[id_at..id_at + 2].copy_from_slice(&1u16.to_le_bytes());
    assert_ne!(json_id, 1);
    let conflict_path = save(dir.path(), "conflict.mcap", &conflict);
    let d = doctor_file(&conflict_path, &DoctorConfig::default()).unwrap();
    assert!(
        d.problems
            .iter()
            .any(|p| p.check == snakefarm::inspect::doctor::Check::ChannelIds
                && p.at.is_some_and(|a| a.offset == json_offset)),
        "{:?}",
        &d.problems[..d.problems.len().min(3)]
    );
}

#[test]
fn corruption_sweep_never_panics_or_hangs_and_recover_output_is_valid() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_fixture(ZSTD_MANY);
    let k = (bytes.len() / 60).max(1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20_240_611);
    let mut cases: Vec<Vec<u8>> = (0..bytes.len())
        .step_by(k)
        .map(|cut| bytes[..cut].to_vec())
        .collect();
    for _ in 0..60 {
        let mut b = bytes.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(0..b.len());
            b[i] ^= 1 << rng.random_range(0..8);
        }
        cases.push(b);
    }
    for (n, case) in cases.iter().enumerate() {
        let started = Instant::now();
        let path = save(dir.path(), "case.mcap", case);
        let _ = inspect_file(&path, &InspectConfig::default());
        let _ = doctor_file(&path, &DoctorConfig::default()).unwrap();
        // Through the memory map and with pread: the same lines, the same summary (or both fail).
        let (mut mapped, mut read) = (Vec::new(), Vec::new());
        let by_map = cat_file(&path, &CatConfig::default(), &mut mapped);
        let unmapped = CatConfig {
            no_mmap: true,
            ..CatConfig::default()
        };
        let by_read = cat_file(&path, &unmapped, &mut read);
        assert_eq!(
            format!("{by_map:?}"),
            format!("{by_read:?}"),
            "case {n}: map and pread"
        );
        assert!(
            mapped == read,
            "case {n}: map and pread print the same bytes"
        );
        let out = dir.path().join("case-out.mcap");
        if case.is_empty() || !case.starts_with(MAGIC) {
            // Not MCAP at all (empty, or its magic is hit): recover refuses it and writes nothing.
            let _ = std::fs::remove_file(&out);
            let e = recover_file(&RecoverConfig {
                input: path.clone(),
                output: out.clone(),
                zstd_level: 1,
                chunk_size_bytes: 64 * 1024,
            });
            if let Err(e) = e {
                assert!(
                    e.to_string().contains("is not an MCAP file"),
                    "case {n}: {e}"
                );
                assert!(!out.exists(), "case {n}");
                continue;
            }
        }
        let r = recover(&path, &out);
        assert_eq!(r.verified, r.kept, "case {n}");
        assert!(
            doctor_file(&out, &DoctorConfig::default())
                .unwrap()
                .is_healthy(),
            "case {n}"
        );
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "case {n} took {:?}",
            started.elapsed()
        );
    }
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_snakefarm"))
}

#[test]
fn the_binary_maps_outcomes_to_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = write_fixture(ZSTD_MANY);
    let good = save(dir.path(), "good.mcap", &bytes);
    let cut = save(dir.path(), "cut.mcap", &bytes[..bytes.len() * 2 / 3]);
    let code = |args: &[&str]| bin().args(args).output().unwrap();
    let o = code(&["inspect", "--json", good.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["message_count"], 2 * MESSAGES_PER_CHANNEL);
    let o = code(&["inspect", "--json", dir.path().to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["total"]["file_count"], 2);
    assert_eq!(
        code(&["doctor", good.to_str().unwrap()]).status.code(),
        Some(0)
    );
    let o = code(&["doctor", "--json", cut.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["problems"][0]["at"]["offset"].as_u64().is_some());
    let out = dir.path().join("rec.mcap");
    let o = code(&[
        "recover",
        cut.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.is_file());
    let out2 = dir.path().join("rec2.mcap");
    assert_eq!(
        code(&[
            "recover",
            good.to_str().unwrap(),
            "-o",
            out2.to_str().unwrap()
        ])
        .status
        .code(),
        Some(0)
    );
    let o = code(&["cat", good.to_str().unwrap(), "--topics", "/json"]);
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(
        o.stdout
            .split(|b| *b == b'\n')
            .filter(|l| !l.is_empty())
            .count() as u64,
        MESSAGES_PER_CHANNEL
    );
    assert_eq!(
        code(&[
            "recover",
            good.to_str().unwrap(),
            "-o",
            good.to_str().unwrap()
        ])
        .status
        .code(),
        Some(2)
    );
}

/// The body of the cargo-fuzz target `fuzz/fuzz_targets/read_path.rs`, on stable.
fn read_path_case(dir: &Path, data: &[u8]) {
    let input = save(dir, "fuzz-in.mcap", data);
    let output = dir.join("fuzz-out.mcap");
    let _ = inspect_file(&input, &InspectConfig::default());
    let _ = inspect_file(&input, &InspectConfig { force_scan: true });
    let _ = doctor_file(&input, &DoctorConfig::default());
    let _ = cat_file(&input, &CatConfig::default(), &mut std::io::sink());
    let _ = std::fs::remove_file(&output);
    let config = RecoverConfig {
        input,
        output,
        zstd_level: 1,
        chunk_size_bytes: 64 * 1024,
    };
    match recover_file(&config) {
        Ok(report) => assert_eq!(report.verified, report.kept),
        Err(e @ snakefarm::inspect::InspectError::Verify { .. }) => {
            panic!("recover wrote an unreadable output: {e}")
        }
        Err(_) => {}
    }
}

/// Seeded mutations (flips, overwrites, insertions, deletions, splices) of real files: ours and the suite's.
/// `SNAKEFARM_FUZZ_ITERS` sets the number of cases (default 400) for long runs.
#[test]
fn fuzz_read_path_mutations() {
    let dir = tempfile::tempdir().unwrap();
    let mut seeds = vec![
        write_fixture(ZSTD_MANY),
        write_fixture(LZ4_MANY),
        write_fixture(PLAIN_MANY),
        write_fixture(NO_SUMMARY),
    ];
    let suite = std::env::var_os("SNAKEFARM_CONFORMANCE_DIR")
        .map_or_else(
            || Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mcap-conformance"),
            PathBuf::from,
        )
        .join("data/TenMessages");
    if let Ok(entries) = std::fs::read_dir(&suite) {
        let mut files: Vec<PathBuf> = entries
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        files.sort();
        seeds.extend(files.iter().step_by(7).map(|p| std::fs::read(p).unwrap()));
    }
    let iters: usize = std::env::var("SNAKEFARM_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let started = Instant::now();
    for _ in 0..iters {
        let mut b = seeds[rng.random_range(0..seeds.len())].clone();
        for _ in 0..rng.random_range(1..5) {
            if b.is_empty() {
                break;
            }
            let i = rng.random_range(0..b.len());
            match rng.random_range(0..6) {
                0 => b[i] ^= 1 << rng.random_range(0..8),
                1 => b[i] = [0, 0xff, 0x06, 0x05, 0x0f][rng.random_range(0..5)],
                2 => b.truncate(i),
                3 => {
                    let n = rng.random_range(1..64).min(b.len() - i);
                    b.drain(i..i + n);
                }
                4 => {
                    let junk: Vec<u8> =
                        (0..rng.random_range(1..32)).map(|_| rng.random()).collect();
                    b.splice(i..i, junk);
                }
                _ => {
                    // An 8-byte little-endian length overwritten with a large or small value.
                    let v: u64 = [u64::MAX, 1 << 40, 0, 1, 9][rng.random_range(0..5)];
                    let end = (i + 8).min(b.len());
                    b[i..end].copy_from_slice(&v.to_le_bytes()[..end - i]);
                }
            }
        }
        read_path_case(dir.path(), &b);
    }
    eprintln!(
        "fuzz_read_path_mutations: {iters} cases in {:?}",
        started.elapsed()
    );
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 64, ..Default::default() })]
    /// Arbitrary bytes after the MCAP magic never make a verb panic.
    #[test]
    fn fuzz_read_path_arbitrary_bytes(tail in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..2048)) {
        let dir = tempfile::tempdir().unwrap();
        let mut b = mcap::MAGIC.to_vec();
        b.extend_from_slice(&tail);
        read_path_case(dir.path(), &b);
    }
}
