//! Helpers shared by the integration tests: run the real binary, make scratch directories.

use std::path::Path;
use std::process::{Command, Output};

/// The `snakefarm` binary under test.
pub fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_snakefarm"));
    cmd.env("NO_COLOR", "1").env_remove("RUST_LOG");
    cmd
}

/// Runs the binary with `args` and returns its output (whatever the exit code).
pub fn run<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    bin().args(args).output().expect("the binary runs")
}

/// Runs the binary and panics with its stderr unless it exits 0.
pub fn run_ok<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let out = run(args);
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A fresh scratch directory, removed when dropped.
pub fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("snakefarm-it-")
        .tempdir()
        .expect("a temp dir")
}

/// Every regular file in `dir` (not recursive) with its bytes, sorted by name.
pub fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("readable dir")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).expect("readable file"),
            )
        })
        .collect();
    out.sort();
    out
}

/// The data files of a dataset (every file under `root/data`), sorted.
pub fn data_files(root: &Path) -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![root.join("data")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

/// `snakefarm check` passes on the dataset at `root` (its output in the failure message).
pub fn check_passes(root: &Path) {
    let out = run(["check".as_ref(), root.as_os_str(), "-q".as_ref()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "check {}: {}{}",
        root.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Copies the tree `from` to `to` (created), files and directories.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}

/// A dataset's `meta/info.json`.
pub fn info(root: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(root.join("meta/info.json")).unwrap()).unwrap()
}

/// The `names` of `feature` in an `info.json`.
pub fn names(info: &serde_json::Value, feature: &str) -> Vec<String> {
    info["features"][feature]["names"]
        .as_array()
        .unwrap_or_else(|| panic!("{feature} has names"))
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect()
}

/// A `geometry_msgs/Twist` flattened: its field paths, in message order.
pub const TWIST_FIELDS: [&str; 6] = [
    "linear.x",
    "linear.y",
    "linear.z",
    "angular.x",
    "angular.y",
    "angular.z",
];
