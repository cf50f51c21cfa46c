//! Inputs the fuzzers (`fuzz/`, `.ci/fuzz`) found that once crashed a verb or broke a harness's property: every
//! file in `tests/fixtures/fuzz/` goes through `inspect` (summary and scan), `doctor`, `recover`, `cat` and
//! `convert`, which must end with one of our exit codes (0–3), never a panic (101) or a signal.

use std::process::Command;

use serde_json::Value;

use crate::common::{run, run_ok};

#[test]
fn fuzz_found_inputs_never_crash_a_verb() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz");
    let out = tempfile::tempdir().expect("tempdir");
    let mut files: Vec<_> = fs_err::read_dir(&dir)
        .expect("fixtures")
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no fixture in {}", dir.display());
    for (i, file) in files.iter().enumerate() {
        let recovered = out.path().join("recovered.mcap");
        let dataset = out.path().join(format!("ds-{i}"));
        let runs: Vec<Vec<std::ffi::OsString>> = vec![
            vec!["inspect".into(), file.into()],
            vec!["inspect".into(), "--scan".into(), file.into()],
            vec!["doctor".into(), file.into()],
            vec![
                "recover".into(),
                file.into(),
                "-o".into(),
                recovered.clone().into(),
            ],
            vec!["cat".into(), file.into()],
            vec![
                "convert".into(),
                file.into(),
                "--out".into(),
                dataset.clone().into(),
            ],
        ];
        for args in runs {
            let output = Command::new(env!("CARGO_BIN_EXE_snakefarm"))
                .arg("-q")
                .args(&args)
                .output()
                .expect("run snakefarm");
            let code = output.status.code();
            assert!(
                matches!(code, Some(0..=3)),
                "{args:?} on {}: exit {code:?}\n{}",
                file.display(),
                String::from_utf8_lossy(&output.stderr)
            );
        }
    }
}

/// The fuzz fixture `name`.
fn fixture(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz")
        .join(name)
}

/// `recover` of the fuzz fixture `name` into `out`: its exit code.
fn recover_fixture(name: &str, out: &std::path::Path) -> Option<i32> {
    let file = fixture(name);
    run([
        "-q".as_ref(),
        "recover".as_ref(),
        file.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ])
    .status
    .code()
}

/// `convert` of the fuzz fixture `name` into `out`.
fn convert_run(name: &str, out: &std::path::Path) -> std::process::Output {
    let file = fixture(name);
    run([
        "-q".as_ref(),
        "convert".as_ref(),
        file.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ])
}

/// `convert` of the fuzz fixture `name` into `out`: its exit code and its JSON report.
fn convert_fixture(name: &str, out: &std::path::Path) -> (Option<i32>, Value) {
    let o = convert_run(name, out);
    let report = serde_json::from_slice(&o.stdout).expect("convert's JSON report");
    (o.status.code(), report)
}

/// `cat --topics topic` of `file`.
fn cat_topic(file: &std::path::Path, topic: &str) -> std::process::Output {
    run([
        "-q".as_ref(),
        "cat".as_ref(),
        file.as_os_str(),
        "--topics".as_ref(),
        topic.as_ref(),
    ])
}

/// `.ci/fuzz`'s first find: a damaged episode whose surviving bytes hold 4 image messages, one of them with
/// mangled protobuf. `recover` keeps all 4 (it does not decode); `convert` makes 3 frames, counts the fourth
/// as undecodable, fills its slot with the previous frame (`held`) and exits 3. The harness had asserted
/// frames == recovered images; the property is frames ≤ images ≤ frames + undecodable.
#[test]
fn undecodable_image_is_counted_not_a_frame() {
    let name = "convert-undecodable-image-held.mcap";
    let out = tempfile::tempdir().expect("tempdir");
    let (code, report) = convert_fixture(name, &out.path().join("ds"));
    assert_eq!(code, Some(3), "damage read past is exit 3");
    assert_eq!(report["counts"]["frames_in"], 3, "{:#}", report["counts"]);
    assert_eq!(report["counts"]["held"], 1);
    assert_eq!(report["counts"]["emitted"], 4);
    let damage = &report["damaged_inputs"][0][1];
    assert_eq!(damage["messages_undecodable"], 1, "{damage:#}");
    assert!(!damage["spans"].as_array().expect("spans").is_empty());
    let recovered = out.path().join("r.mcap");
    assert_eq!(recover_fixture(name, &recovered), Some(3));
    let inspect = run_ok([
        "-q".as_ref(),
        "inspect".as_ref(),
        recovered.as_os_str(),
        "--json".as_ref(),
    ]);
    let inspect: Value = serde_json::from_slice(&inspect.stdout).expect("inspect's JSON");
    let images: u64 = inspect["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .filter(|c| c["topic"] == "/camera/image")
        .map(|c| c["message_count"].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(images, 4);
}

/// `.ci/fuzz`'s find of 2026-12-24: a damaged episode that holds its first chunk twice, and whose second
/// chunk (offset 3115) has a schema record that does not parse after records that do. `recover` keeps both
/// copies of the first chunk, so 4 image messages at 3 log times (0 twice, 50 ms, and 100 ms, whose protobuf
/// is mangled), and drops the second chunk whole. `convert` reads the same: 3 images (the two at 0 ms are one
/// frame) and the mangled one counted as undecodable. It once read only one copy at 0 ms: its fast path had
/// handed on the second chunk's first records before the bad one, and the salvage path, which skips as many
/// records as the fast path handed on, then skipped that many of the records it kept.
#[test]
fn images_held_twice_by_a_damaged_file_are_read_as_recover_keeps_them() {
    let name = "convert-duplicate-chunk-images-once.mcap";
    let out = tempfile::tempdir().expect("tempdir");
    let (code, report) = convert_fixture(name, &out.path().join("ds"));
    assert_eq!(code, Some(3), "damage read past is exit 3");
    assert_eq!(report["counts"]["frames_in"], 3, "{:#}", report["counts"]);
    assert_eq!(report["counts"]["emitted"], 2, "{:#}", report["counts"]);
    let damage = &report["damaged_inputs"][0][1];
    assert_eq!(damage["messages_undecodable"], 1, "{damage:#}");
    let recovered = out.path().join("r.mcap");
    assert_eq!(recover_fixture(name, &recovered), Some(3));
    let cat = cat_topic(&recovered, "/camera/image");
    assert_eq!(
        cat.status.code(),
        Some(3),
        "the mangled image does not decode"
    );
    let times: Vec<u64> = String::from_utf8_lossy(&cat.stdout)
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("an NDJSON line");
            v["log_time_ns"].as_u64().expect("log_time_ns")
        })
        .collect();
    assert_eq!(times, vec![0, 0, 50_000_000, 100_000_000]);
}

/// `.ci/fuzz`'s second find: an uncompressed episode whose one `/snake/joint_states` message has a mangled
/// wire type. Nothing is wrong with the file's bytes as MCAP, so the damage has no byte span: it is the
/// message that did not decode, counted and named by topic and log time, and the run exits 3.
#[test]
fn an_undecodable_message_is_damage_without_a_span() {
    let out = tempfile::tempdir().expect("tempdir");
    let (code, report) = convert_fixture(
        "convert-undecodable-joint-state-no-span.mcap",
        &out.path().join("ds"),
    );
    assert_eq!(code, Some(3));
    let damage = &report["damaged_inputs"][0][1];
    assert_eq!(damage["messages_undecodable"], 1, "{damage:#}");
    assert_eq!(damage["spans"].as_array().map(Vec::len), Some(0));
    let error = damage["error"].as_str().expect("the first error");
    assert!(
        error.contains("/snake/joint_states") && error.contains("log time"),
        "{error}"
    );
}

/// `.ci/fuzz`'s find of 2026-12-24 (the run of eef00e8): the bug of the fixture above on another file. Its
/// second chunk's records up to a schema that does not parse had been handed on by `convert`'s fast path, so
/// its salvage path skipped the first records after the damage, among them the one decodable image at 0 ms
/// that `recover` keeps (a copy of the first chunk past the damage; the first chunk's own image is on a
/// channel that does not exist). Read as `recover` reads it, the damaged file's only schema 4 left is not a
/// valid descriptor, and `convert` says so (exit 1) instead of making frames from records `recover` drops.
#[test]
fn a_chunk_with_a_record_that_does_not_parse_hands_on_nothing() {
    let name = "convert-chunk-with-a-bad-record-handed-on-nothing.mcap";
    let out = tempfile::tempdir().expect("tempdir");
    let o = convert_run(name, &out.path().join("ds"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("bad protobuf descriptor") && stderr.contains("/snake/joint_states"),
        "{stderr}"
    );
    let recovered = out.path().join("r.mcap");
    assert_eq!(recover_fixture(name, &recovered), Some(3));
    let cat = cat_topic(&recovered, "/snake/joint_states");
    assert!(
        String::from_utf8_lossy(&cat.stderr).contains("not a valid FileDescriptorSet"),
        "recover keeps the same broken schema: {}",
        String::from_utf8_lossy(&cat.stderr)
    );
}
