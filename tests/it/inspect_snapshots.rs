//! Snapshots (insta) of what `inspect`, `doctor` and `recover` print, through the real binary, on fixtures
//! written here (deterministic bytes; files named relative to the working directory, so no absolute paths),
//! and of the `--help` of the four inspection verbs. Update deliberately with `INSTA_UPDATE=always` (or
//! `cargo insta review`) and read the diff.

use std::path::Path;
use std::process::Command;

use super::inspect::{NO_SUMMARY, ZSTD_MANY, write_fixture};

/// Runs the binary in `dir` and returns (exit code, stdout).
fn run(dir: &Path, args: &[&str]) -> (i32, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_snakefarm"))
        .args(args)
        .current_dir(dir)
        .env("COLUMNS", "100")
        .env("NO_COLOR", "1")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8(o.stdout).unwrap(),
    )
}

/// The fixture with one byte flipped in the middle of its fourth chunk (a CRC failure).
fn damaged(dir: &Path) {
    let mut bytes = write_fixture(ZSTD_MANY);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[3];
    let at = usize::try_from(chunk.chunk_start_offset + chunk.chunk_length / 2).unwrap();
    bytes[at] ^= 0x55;
    std::fs::write(dir.join("damaged.mcap"), bytes).unwrap();
}

#[test]
fn inspect_text_and_json() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("good.mcap"), write_fixture(ZSTD_MANY)).unwrap();
    std::fs::write(
        dir.path().join("no-summary.mcap"),
        write_fixture(NO_SUMMARY),
    )
    .unwrap();
    let (code, text) = run(dir.path(), &["inspect", "good.mcap"]);
    assert_eq!(code, 0);
    insta::assert_snapshot!("inspect_text", text);
    let (code, json) = run(dir.path(), &["inspect", "--json", "good.mcap"]);
    assert_eq!(code, 0);
    insta::assert_snapshot!("inspect_json", json);
    let (code, text) = run(dir.path(), &["inspect", "no-summary.mcap"]);
    assert_eq!(code, 0);
    insta::assert_snapshot!("inspect_text_scanned", text);
}

#[test]
fn doctor_and_recover_on_a_damaged_file() {
    let dir = tempfile::tempdir().unwrap();
    damaged(dir.path());
    let (code, text) = run(dir.path(), &["doctor", "damaged.mcap"]);
    assert_eq!(code, 1);
    insta::assert_snapshot!("doctor_damaged_text", text);
    let (code, json) = run(dir.path(), &["doctor", "--json", "damaged.mcap"]);
    assert_eq!(code, 1);
    insta::assert_snapshot!("doctor_damaged_json", json);
    let (code, text) = run(
        dir.path(),
        &["recover", "damaged.mcap", "-o", "recovered.mcap"],
    );
    assert_eq!(code, 3);
    insta::assert_snapshot!("recover_damaged_text", text);
}

#[test]
fn help_of_the_inspection_verbs() {
    let dir = tempfile::tempdir().unwrap();
    for verb in ["inspect", "doctor", "recover", "cat"] {
        let (code, text) = run(dir.path(), &[verb, "--help"]);
        assert_eq!(code, 0, "{verb} --help");
        insta::assert_snapshot!(format!("help_{verb}"), text);
    }
}
