//! The dataset contract, pinned: a tiny dataset's `meta/` files, its card, its manifest and `check --json`,
//! through the real binary (paths relative to the working directory, so nothing machine-specific is recorded).
//! A change to any of them is a change of the format users and loaders depend on (`docs/dataset-format.md`):
//! update deliberately with `INSTA_UPDATE=always` (or `cargo insta review`) and read the diff.

use std::path::Path;
use std::process::Command;

use parquet::file::reader::{FileReader, SerializedFileReader};

/// Runs the binary in `dir`, asserts it exits 0 and returns its stdout.
fn run_in(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_snakefarm"))
        .args(args)
        .current_dir(dir)
        .env("NO_COLOR", "1")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "snakefarm {args:?} exited {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Every row of a Parquet file, one per line, as the record API prints it.
fn parquet_rows(path: &Path) -> String {
    let reader = SerializedFileReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut out = String::new();
    for row in reader.get_row_iter(None).unwrap() {
        out.push_str(&row.unwrap().to_string());
        out.push('\n');
    }
    out
}

/// A dataset of four short episodes at 32×24 (one in validation), made once per test.
fn tiny_dataset(dir: &Path) {
    run_in(
        dir,
        &[
            "generate",
            "--out",
            "raw",
            "--episodes",
            "4",
            "--frames-per-episode",
            "30",
            "--width",
            "32",
            "--height",
            "24",
            "--seed",
            "11",
            "--jobs",
            "1",
            "-q",
        ],
    );
    run_in(
        dir,
        &[
            "convert",
            "raw",
            "--out",
            "ds",
            "--validation-fraction",
            "0.25",
            "--horizons",
            "3",
            "--jobs",
            "1",
            "-q",
        ],
    );
}

#[test]
fn the_dataset_contract() {
    let dir = tempfile::tempdir().unwrap();
    tiny_dataset(dir.path());
    let ds = dir.path().join("ds");
    let text = |rel: &str| std::fs::read_to_string(ds.join(rel)).unwrap();
    insta::assert_snapshot!("info_json", text("meta/info.json"));
    insta::assert_snapshot!("stats_json", text("meta/stats.json"));
    insta::assert_snapshot!("card", text("README.md"));
    insta::assert_snapshot!("manifest_json", text("manifest.json"));
    insta::assert_snapshot!("tasks", parquet_rows(&ds.join("meta/tasks.parquet")));
    insta::assert_snapshot!(
        "episodes",
        parquet_rows(&ds.join("meta/episodes/chunk-000/file-000.parquet"))
    );
    insta::assert_snapshot!("check_json", run_in(dir.path(), &["check", "ds", "--json"]));
}
