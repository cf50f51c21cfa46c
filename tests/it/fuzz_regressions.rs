//! Inputs the fuzzer (`fuzz/`) found that once crashed a verb: every file in `tests/fixtures/fuzz/` goes through
//! `inspect` (summary and scan), `doctor`, `recover` and `cat`, which must end with one of our exit codes
//! (0–3), never a panic (101) or a signal.

use std::process::Command;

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
    for file in &files {
        let recovered = out.path().join("recovered.mcap");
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
