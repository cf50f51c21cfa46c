//! Damaged inputs through every verb: `convert` reads them by the same salvage rules as `recover` (the frames
//! it keeps are the image messages `recover` keeps), nothing is lost silently, and no verb panics, aborts or
//! hangs on ≥ 40 damaged copies of a small episode (the sweep).

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::{bin, run, run_ok, scratch};

const IMAGE_TOPIC: &str = "/camera/image";
const FRAMES: u64 = 120;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp paths")
}

/// One generated episode (32×32 raw images, 8 KiB chunks: about 60 chunks), made once per test run.
pub fn episode() -> &'static Path {
    static FILE: OnceLock<PathBuf> = OnceLock::new();
    FILE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("damage-fixture");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
        std::fs::create_dir_all(&dir).unwrap();
        let config = dir.join("small.toml");
        std::fs::write(&config, "[mcap]\nchunk_size_bytes = 8192\n").unwrap();
        let out = dir.join("g");
        run_ok([
            "generate",
            "--out",
            s(&out),
            "--config",
            s(&config),
            "--episodes",
            "1",
            "--frames-per-episode",
            &FRAMES.to_string(),
            "--width",
            "32",
            "--height",
            "32",
            "--seed",
            "1",
            "--jobs",
            "1",
            "-q",
        ]);
        out.join("episode-000000.mcap")
    })
}

/// Where the records of a file are.
pub struct Layout {
    pub len: usize,
    /// (offset, length) of every chunk record, in file order.
    pub chunks: Vec<(usize, usize)>,
    pub summary_start: usize,
    pub footer_at: usize,
    pub data_end_at: usize,
}

pub fn layout(bytes: &[u8]) -> Layout {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let mut chunks: Vec<(usize, usize)> = summary
        .chunk_indexes
        .iter()
        .map(|c| {
            (
                usize::try_from(c.chunk_start_offset).unwrap(),
                usize::try_from(c.chunk_length).unwrap(),
            )
        })
        .collect();
    chunks.sort_unstable();
    let footer_at = bytes.len() - 8 - 29;
    let summary_start = usize::try_from(u64::from_le_bytes(
        bytes[footer_at + 9..footer_at + 17].try_into().unwrap(),
    ))
    .unwrap();
    // The data end record (opcode, length 4, CRC) sits right before the summary.
    let data_end_at = summary_start - 13;
    assert_eq!(bytes[data_end_at], mcap::records::op::DATA_END);
    Layout {
        len: bytes.len(),
        chunks,
        summary_start,
        footer_at,
        data_end_at,
    }
}

/// Runs the binary with a time limit; (exit code, stdout). A signal (panic abort, SIGABRT) gives `None`.
fn run_timed(args: &[&str], limit: Duration) -> (Option<i32>, Vec<u8>, String) {
    let mut child = bin()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let stdout = child.stdout.take().unwrap();
    let stderr = child.stderr.take().unwrap();
    let out_reader = std::thread::spawn(move || {
        let mut buf = Vec::new();
        std::io::Read::read_to_end(&mut { stdout }, &mut buf).unwrap();
        buf
    });
    let err_reader = std::thread::spawn(move || {
        let mut buf = String::new();
        std::io::Read::read_to_string(&mut { stderr }, &mut buf).unwrap();
        buf
    });
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > limit {
            child.kill().unwrap();
            panic!("{args:?} hung for more than {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    (
        status.code(),
        out_reader.join().unwrap(),
        err_reader.join().unwrap(),
    )
}

fn with(bytes: &[u8], f: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut b = bytes.to_vec();
    f(&mut b);
    b
}

/// The damaged copies of the sweep: (name, bytes).
pub fn damaged_copies(bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
    let l = layout(bytes);
    let n = l.chunks.len();
    assert!(n >= 12, "the episode has many chunks, got {n}");
    let picks = [0, 1, n / 3, n / 2, n - 2, n - 1];
    let mut copies: Vec<(String, Vec<u8>)> = Vec::new();
    // Truncations: in the magic, the header, chunks, the data end, the summary, the footer, the end magic.
    for (name, at) in [
        ("cut-in-magic", 4),
        ("cut-in-header", 12),
        ("cut-after-header", l.chunks[0].0),
        ("cut-in-chunk-0", l.chunks[0].0 + l.chunks[0].1 / 2),
        ("cut-in-middle-chunk", l.chunks[n / 2].0 + 20),
        (
            "cut-in-last-chunk",
            l.chunks[n - 1].0 + l.chunks[n - 1].1 - 3,
        ),
        ("cut-at-data-end", l.data_end_at + 5),
        ("cut-in-summary", l.summary_start.midpoint(l.footer_at)),
        ("cut-in-footer", l.footer_at + 10),
        ("cut-in-end-magic", l.len - 3),
        ("empty", 0),
    ] {
        copies.push((name.to_owned(), bytes[..at].to_vec()));
    }
    for &i in &picks {
        let (at, len) = l.chunks[i];
        // Record length: too long, past the end, a little short.
        copies.push((
            format!("chunk-{i}-length-ff"),
            with(bytes, |b| b[at + 1..at + 9].fill(0xff)),
        ));
        copies.push((
            format!("chunk-{i}-length-minus-1"),
            with(bytes, |b| {
                let v = u64::from_le_bytes(b[at + 1..at + 9].try_into().unwrap()) - 1;
                b[at + 1..at + 9].copy_from_slice(&v.to_le_bytes());
            }),
        ));
        // Opcode: a private one and a reserved one.
        copies.push((
            format!("chunk-{i}-opcode-private"),
            with(bytes, |b| b[at] = 0x80),
        ));
        copies.push((
            format!("chunk-{i}-opcode-zero"),
            with(bytes, |b| b[at] = 0x00),
        ));
        // The stored CRC only (uncompressed CRC at body offset 24).
        copies.push((
            format!("chunk-{i}-crc"),
            with(bytes, |b| b[at + 9 + 24] ^= 0x5a),
        ));
        // Compressed data: one byte, five bytes.
        copies.push((
            format!("chunk-{i}-data"),
            with(bytes, |b| b[at + len - len / 3] ^= 0x5a),
        ));
        if i == n / 2 {
            copies.push((
                format!("chunk-{i}-data-x5"),
                with(bytes, |b| {
                    for k in 0..5 {
                        b[at + 60 + k * 37] ^= 0xa5;
                    }
                }),
            ));
            // The declared uncompressed size (body offset 16).
            copies.push((
                format!("chunk-{i}-uncompressed-size"),
                with(bytes, |b| b[at + 9 + 16 + 3] ^= 0x40),
            ));
        }
    }
    // The message index after a chunk, the data end CRC, the summary, the footer, the header.
    let (at, len) = l.chunks[2];
    copies.push((
        "message-index-length".to_owned(),
        with(bytes, |b| b[at + len + 1 + 7] = 0x7f),
    ));
    copies.push((
        "data-end-crc".to_owned(),
        with(bytes, |b| b[l.data_end_at + 9] ^= 0x01),
    ));
    copies.push((
        "summary-byte".to_owned(),
        with(bytes, |b| b[l.summary_start + 20] ^= 0x5a),
    ));
    copies.push((
        "summary-record-length".to_owned(),
        with(bytes, |b| {
            b[l.summary_start + 1..l.summary_start + 9].fill(0xee);
        }),
    ));
    copies.push((
        "footer-summary-start".to_owned(),
        with(bytes, |b| b[l.footer_at + 9 + 2] ^= 0x11),
    ));
    copies.push((
        "header-length".to_owned(),
        with(bytes, |b| b[8 + 1..8 + 9].fill(0xff)),
    ));
    copies.push(("start-magic".to_owned(), with(bytes, |b| b[1] = b'X')));
    copies
}

/// Image messages of an MCAP file by its summary (as `inspect --json` reports them).
fn image_messages(path: &Path) -> u64 {
    let out = run_ok(["inspect", s(path), "--json", "-q"]);
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["topic"] == IMAGE_TOPIC)
        .map(|c| c["message_count"].as_u64().unwrap_or(0))
        .sum()
}

/// What the verbs made of one damaged copy.
#[derive(Debug)]
struct Outcome {
    name: String,
    recover: Option<i32>,
    recovered_images: Option<u64>,
    convert: Option<i32>,
    frames_in: Option<u64>,
    slowest: Duration,
}

const LIMIT: Duration = Duration::from_secs(60);

fn sweep_one(dir: &Path, name: &str, bytes: &[u8]) -> Outcome {
    let input = dir.join(format!("{name}.mcap"));
    std::fs::write(&input, bytes).unwrap();
    let mut slowest = Duration::ZERO;
    let mut timed = |args: &[&str]| {
        let t = Instant::now();
        let r = run_timed(args, LIMIT);
        slowest = slowest.max(t.elapsed());
        let (code, _, stderr) = &r;
        assert!(
            matches!(code, Some(0..=3)),
            "{name}: {args:?} exited {code:?} (101 is a panic, None a signal such as an abort)\n{stderr}"
        );
        r
    };
    timed(&["inspect", s(&input), "-q"]);
    timed(&["inspect", s(&input), "--json", "--scan", "-q"]);
    timed(&["doctor", s(&input), "-q"]);
    timed(&["cat", s(&input), "-q"]);
    let recovered = dir.join(format!("{name}.recovered.mcap"));
    let (recover, _, _) = timed(&["recover", s(&input), "-o", s(&recovered), "-q"]);
    let recovered_images = matches!(recover, Some(0 | 3)).then(|| image_messages(&recovered));
    let ds = dir.join(format!("{name}.ds"));
    let (convert, stdout, stderr) = timed(&["convert", s(&input), "--out", s(&ds), "-q"]);
    let mut frames_in = None;
    if matches!(convert, Some(0 | 3)) {
        let report: Value = serde_json::from_slice(&stdout).unwrap();
        frames_in = report["counts"]["frames_in"].as_u64();
        let (check, _, check_err) = timed(&["check", s(&ds), "-q"]);
        assert_eq!(
            check,
            Some(0),
            "{name}: check of what convert wrote\n{check_err}"
        );
    } else {
        assert!(
            stderr.contains(&*input.to_string_lossy()),
            "{name}: the error names the file\n{stderr}"
        );
    }
    Outcome {
        name: name.to_owned(),
        recover,
        recovered_images,
        convert,
        frames_in,
        slowest,
    }
}

#[test]
fn damaged_copies_sweep_through_every_verb() {
    let bytes = std::fs::read(episode()).unwrap();
    let copies = damaged_copies(&bytes);
    assert!(copies.len() >= 40, "{} copies", copies.len());
    let dir = scratch();
    let started = Instant::now();
    let queue = std::sync::Mutex::new(copies.iter());
    let outcomes = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                loop {
                    let next = queue.lock().unwrap().next();
                    let Some((name, b)) = next else { break };
                    let o = sweep_one(dir.path(), name, b);
                    outcomes.lock().unwrap().push(o);
                }
            });
        }
    });
    let mut outcomes = outcomes.into_inner().unwrap();
    outcomes.sort_by(|a, b| a.name.cmp(&b.name));
    let mut failures = Vec::new();
    for o in &outcomes {
        // The frames convert keeps are the image messages recover keeps.
        if let (Some(images), Some(frames)) = (o.recovered_images, o.frames_in)
            && images != frames
        {
            failures.push(format!(
                "{}: recover kept {images} images, convert {frames} frames",
                o.name
            ));
        }
        // Whatever recover had to drop, convert says so too (3, or 1 when no frame could be read at all).
        if o.recover == Some(3) && !matches!(o.convert, Some(3 | 1)) {
            failures.push(format!(
                "{}: recover exited 3, convert {:?}",
                o.name, o.convert
            ));
        }
        if o.convert == Some(1) && o.recovered_images.is_some_and(|n| n > 0) {
            failures.push(format!(
                "{}: convert failed though recover kept {:?} images",
                o.name, o.recovered_images
            ));
        }
    }
    let slowest = outcomes.iter().map(|o| o.slowest).max().unwrap();
    eprintln!(
        "sweep: {} damaged copies through 7 commands each in {:.1?}; slowest command {slowest:.1?}",
        outcomes.len(),
        started.elapsed()
    );
    for o in &outcomes {
        eprintln!(
            "  {:<28} recover {:?} images {:?} | convert {:?} frames {:?}",
            o.name, o.recover, o.recovered_images, o.convert, o.frames_in
        );
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // Most copies keep most of the episode: damage costs the damaged part only.
    let mostly_kept = outcomes
        .iter()
        .filter(|o| o.frames_in.is_some_and(|f| f >= FRAMES * 3 / 4))
        .count();
    assert!(mostly_kept * 2 > outcomes.len(), "{outcomes:#?}");
}

/// `convert` on one damaged copy: (exit code, report or `Null`, stderr).
fn convert_one(input: &Path, out: &Path) -> (Option<i32>, Value, String) {
    let o = run(["convert", s(input), "--out", s(out), "-q"]);
    let report = serde_json::from_slice(&o.stdout).unwrap_or(Value::Null);
    (
        o.status.code(),
        report,
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `recover --json` on one file: (exit code, report).
fn recover_one(input: &Path, out: &Path) -> (Option<i32>, Value) {
    let o = run(["recover", s(input), "-o", s(out), "--json", "-q"]);
    (
        o.status.code(),
        serde_json::from_slice(&o.stdout).unwrap_or(Value::Null),
    )
}

#[test]
fn convert_survives_damaged_record_length() {
    let bytes = std::fs::read(episode()).unwrap();
    let l = layout(&bytes);
    let (at, _) = l.chunks[l.chunks.len() / 2];
    let dir = scratch();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, with(&bytes, |b| b[at + 1..at + 9].fill(0xff))).unwrap();
    let (code, report, stderr) = convert_one(&bad, &dir.path().join("ds"));
    assert_eq!(code, Some(3), "{stderr}");
    let damaged = report["damaged_inputs"].as_array().unwrap();
    assert_eq!(damaged.len(), 1);
    let spans = damaged[0][1]["spans"].as_array().unwrap();
    assert!(!spans.is_empty());
    // The span starts at the damaged record and is a byte range.
    assert_eq!(spans[0]["start"].as_u64().unwrap(), at as u64);
    assert!(spans[0]["end"].as_u64().unwrap() > at as u64);
    // Everything after the damaged chunk was read again (resync), not only what came before it.
    let (_, recovered) = recover_one(&bad, &dir.path().join("r.mcap"));
    let frames = report["counts"]["frames_in"].as_u64().unwrap();
    assert_eq!(frames, image_messages(&dir.path().join("r.mcap")));
    assert!(frames > FRAMES * 3 / 4, "{frames}");
    assert_eq!(recovered["dropped"]["chunks"].as_u64(), Some(1));
}

#[test]
fn convert_skips_a_damaged_input_among_many() {
    let bytes = std::fs::read(episode()).unwrap();
    let dir = scratch();
    let inputs = dir.path().join("in");
    std::fs::create_dir(&inputs).unwrap();
    // A good episode, a file that is not MCAP at all, and one cut inside its header.
    std::fs::write(inputs.join("a.mcap"), &bytes).unwrap();
    std::fs::write(inputs.join("b.mcap"), b"{\"not\": \"mcap\"}").unwrap();
    std::fs::write(inputs.join("c.mcap"), &bytes[..12]).unwrap();
    let out = dir.path().join("ds");
    let (code, report, stderr) = convert_one(&inputs, &out);
    assert_eq!(code, Some(3), "{stderr}");
    let damaged: Vec<&str> = report["damaged_inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d[0].as_str().unwrap())
        .collect();
    assert_eq!(damaged.len(), 2, "{damaged:?}");
    assert!(damaged[0].ends_with("b.mcap") && damaged[1].ends_with("c.mcap"));
    assert_eq!(report["counts"]["frames_in"].as_u64(), Some(FRAMES));
    assert_eq!(report["inputs"].as_u64(), Some(3));
    // No temporary directory is left beside the output.
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("partial"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn convert_keeps_every_chunk_recover_keeps() {
    // One flipped byte in the compressed data of an early chunk, and five in a later one: each damaged chunk
    // costs its own frames only.
    let bytes = std::fs::read(episode()).unwrap();
    let l = layout(&bytes);
    let (a, alen) = l.chunks[2];
    let (b, _) = l.chunks[l.chunks.len() * 2 / 3];
    let damaged = with(&bytes, |x| {
        x[a + alen - 30] ^= 0x5a;
        for k in 0..5 {
            x[b + 60 + k * 37] ^= 0xa5;
        }
    });
    let dir = scratch();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, damaged).unwrap();
    let (code, report, stderr) = convert_one(&bad, &dir.path().join("ds"));
    assert_eq!(code, Some(3), "{stderr}");
    let recovered = dir.path().join("r.mcap");
    let (rcode, _) = recover_one(&bad, &recovered);
    assert_eq!(rcode, Some(3));
    let frames = report["counts"]["frames_in"].as_u64().unwrap();
    assert_eq!(frames, image_messages(&recovered));
    assert!(
        frames >= FRAMES - 8,
        "two chunks of a few frames each, kept {frames}"
    );
    let spans = report["damaged_inputs"][0][1]["spans"].as_array().unwrap();
    // The data section CRC fails too (a span of no bytes after the chunks): only the chunks cost frames.
    let starts: Vec<u64> = spans
        .iter()
        .filter(|s| s["kind"] != "bad_data_crc")
        .map(|s| s["start"].as_u64().unwrap())
        .collect();
    assert_eq!(starts, vec![a as u64, b as u64], "{spans:#?}");
}

#[test]
fn recover_keeps_a_chunk_whose_only_fault_is_its_crc() {
    let bytes = std::fs::read(episode()).unwrap();
    let l = layout(&bytes);
    let (at, len) = l.chunks[3];
    let dir = scratch();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, with(&bytes, |b| b[at + 9 + 24] ^= 0x5a)).unwrap();
    let recovered = dir.path().join("r.mcap");
    let (code, report) = recover_one(&bad, &recovered);
    // Nothing was dropped; the CRC fault is reported with the chunk's byte range.
    assert_eq!(code, Some(0), "{report:#}");
    assert_eq!(report["kept"]["messages"].as_u64(), Some(FRAMES * 5));
    let spans: Vec<&Value> = report["damaged_spans"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["kind"] != "bad_data_crc")
        .collect();
    assert_eq!(spans.len(), 1, "{spans:#?}");
    assert_eq!(spans[0]["kind"], "bad_chunk_crc");
    assert_eq!(spans[0]["start"].as_u64(), Some(at as u64));
    assert_eq!(spans[0]["end"].as_u64(), Some((at + len) as u64));
    assert!(spans[0]["messages_kept"].as_u64().unwrap() > 0);
    assert_eq!(spans[0]["messages_dropped"].as_u64(), Some(0));
    let (ccode, creport, stderr) = convert_one(&bad, &dir.path().join("ds"));
    assert_eq!(ccode, Some(0), "{stderr}");
    assert_eq!(creport["counts"]["frames_in"].as_u64(), Some(FRAMES));
    assert_eq!(
        creport["damaged_inputs"][0][1]["spans"][0]["kind"],
        "bad_chunk_crc"
    );
}

#[test]
fn recover_and_convert_report_silent_loss() {
    // A chunk's opcode byte damaged: read as a private record, the chunk's messages vanish without a trace
    // but for the message indexes after it and the statistics.
    let bytes = std::fs::read(episode()).unwrap();
    let l = layout(&bytes);
    let (at, len) = l.chunks[4];
    let dir = scratch();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, with(&bytes, |b| b[at] = 0x80)).unwrap();
    let recovered = dir.path().join("r.mcap");
    let (code, report) = recover_one(&bad, &recovered);
    assert_eq!(code, Some(3), "{report:#}");
    let kept = report["kept"]["messages"].as_u64().unwrap();
    let dropped = report["dropped"]["messages"].as_u64().unwrap();
    assert!(dropped > 0);
    assert_eq!(kept + dropped, FRAMES * 5, "{report:#}");
    let spans = report["damaged_spans"].as_array().unwrap();
    assert_eq!(spans[0]["start"].as_u64(), Some(at as u64));
    assert_eq!(spans[0]["end"].as_u64(), Some((at + len) as u64));
    let text =
        String::from_utf8(run(["recover", s(&bad), "-o", s(&recovered), "--force", "-q"]).stdout)
            .unwrap();
    assert!(!text.contains("dropped: nothing"), "{text}");
    let (ccode, creport, stderr) = convert_one(&bad, &dir.path().join("ds"));
    assert_eq!(ccode, Some(3), "{stderr}");
    assert_eq!(
        creport["counts"]["frames_in"].as_u64(),
        Some(image_messages(&recovered))
    );
    let d = &creport["damaged_inputs"][0][1];
    assert_eq!(d["messages_dropped"].as_u64(), Some(dropped));
    // A statistics record that lists more messages than there are: unaccounted, not "nothing".
    let mut more = bytes.clone();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.unwrap();
    let needle = stats.message_count.to_le_bytes();
    let stats_at = (l.summary_start..l.footer_at)
        .find(|&i| more[i] == mcap::records::op::STATISTICS && more[i + 9..i + 17] == needle)
        .expect("the statistics record");
    more[stats_at + 9..stats_at + 17].copy_from_slice(&(stats.message_count + 7).to_le_bytes());
    // The summary CRC no longer matches: zero it (a CRC of 0 is not checked).
    more[l.footer_at + 9 + 16..l.footer_at + 9 + 20].fill(0);
    let inflated = dir.path().join("inflated.mcap");
    std::fs::write(&inflated, more).unwrap();
    let (code, report) = recover_one(&inflated, &dir.path().join("r2.mcap"));
    assert_eq!(code, Some(3), "{report:#}");
    assert_eq!(report["dropped"]["messages_unaccounted"].as_u64(), Some(7));
    let (ccode, creport, stderr) = convert_one(&inflated, &dir.path().join("ds2"));
    assert_eq!(ccode, Some(3), "{stderr}");
    assert_eq!(
        creport["damaged_inputs"][0][1]["messages_unaccounted"].as_u64(),
        Some(7)
    );
    assert_eq!(creport["counts"]["frames_in"].as_u64(), Some(FRAMES));
}

/// The body of the `convert_path` fuzz target (`fuzz/fuzz_targets/convert_path.rs`) on seeded random damage
/// of the sweep's episode, in process: byte flips, runs of bytes set to 0xff, cuts.
#[test]
fn convert_read_path_survives_random_damage() {
    use snakefarm::convert::{ConvertConfig, Profile, TopicMap, convert};
    use snakefarm::inspect::{RecoverConfig, recover_file};
    let bytes = std::fs::read(episode()).unwrap();
    let dir = scratch();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let cases = 40;
    let mut converted = 0;
    for case in 0..cases {
        let mut b = bytes.clone();
        let len = b.len() as u64;
        match next() % 3 {
            0 => {
                for _ in 0..=next() % 4 {
                    let at = usize::try_from(next() % len).unwrap();
                    b[at] ^= u8::try_from(1 + next() % 255).unwrap();
                }
            }
            1 => {
                let at = usize::try_from(next() % (len - 8)).unwrap();
                b[at..at + 8].fill(0xff);
            }
            _ => b.truncate(usize::try_from(next() % len).unwrap()),
        }
        let input = dir.path().join(format!("case-{case}.mcap"));
        std::fs::write(&input, &b).unwrap();
        let cfg = ConvertConfig {
            inputs: vec![input.clone()],
            out: dir.path().join(format!("ds-{case}")),
            profile: Profile::Lerobot,
            topics: TopicMap::snakefarm(),
            fps: None,
            time_source: snakefarm::convert::TimeSource::LogTime,
            tolerance_ms: None,
            horizons: vec![],
            episode_seconds: None,
            validation_fraction: 0.1,
            max_file_bytes: 1 << 30,
            task: String::new(),
            zstd_level: 1,
            image_zstd_level: None,
            frame_provenance: false,
            row_group_bytes: None,
            mapping: None,
        };
        let Ok(report) = pool.install(|| convert(&cfg, &|_| {})) else {
            continue;
        };
        converted += 1;
        for (path, damage) in &report.damaged_inputs {
            assert!(
                !damage.spans.is_empty() || damage.messages_unaccounted > 0,
                "case {case}, {path}: damage without a span: {damage:?}"
            );
        }
        let recovered = dir.path().join(format!("r-{case}.mcap"));
        let r = recover_file(&RecoverConfig {
            input,
            output: recovered.clone(),
            zstd_level: 1,
            chunk_size_bytes: 64 * 1024,
        })
        .unwrap();
        let images =
            snakefarm::recording::salvage::count_messages_on(&recovered, IMAGE_TOPIC).unwrap();
        // Recover copies a chunk whose only fault is its CRC as it is; a message in it whose payload the damage
        // reached does not decode, and convert skips it (counted as undecodable).
        let undecodable: u64 = report
            .damaged_inputs
            .iter()
            .map(|(_, d)| d.messages_undecodable)
            .sum();
        assert!(
            report.counts.frames_in <= images && images <= report.counts.frames_in + undecodable,
            "case {case}: recover kept {images} images, convert {} frames, {undecodable} undecodable ({:?})",
            report.counts.frames_in,
            r.dropped
        );
    }
    assert!(converted * 2 > cases, "{converted}/{cases} converted");
}
