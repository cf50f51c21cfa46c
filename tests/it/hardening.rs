//! Nothing left behind, every number checked where it is parsed, one exit code per kind of failure in every
//! verb (the table of `docs/exit-codes.md`), and `doctor` on untouched rosbag2 recordings.

use std::path::Path;

use serde_json::Value;

use crate::common::{run, run_ok, scratch};
use crate::damage::episode;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp paths")
}

fn code(args: &[&str]) -> (Option<i32>, String) {
    let o = run(args);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A PID that no process has (above the kernel's largest).
const DEAD_PID: u32 = 99_999_999;

#[test]
fn generate_reruns_over_its_own_manifest_partial() {
    let dir = scratch();
    let out = dir.path().join("g");
    std::fs::create_dir(&out).unwrap();
    // What a full disk or a kill in the first milliseconds leaves: the manifest not yet renamed into place.
    std::fs::write(out.join("manifest.json.partial"), b"{\"snakef").unwrap();
    std::fs::write(out.join("episode-000000.mcap.partial"), b"\x89MCAP0").unwrap();
    let args = [
        "generate",
        "--out",
        s(&out),
        "--episodes",
        "1",
        "--frames-per-episode",
        "5",
        "--width",
        "16",
        "--height",
        "16",
        "-q",
    ];
    run_ok(args);
    assert_eq!(names(&out), ["episode-000000.mcap", "manifest.json"]);
    // A file of someone else's is still refused.
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), b"mine").unwrap();
    let mut foreign = args;
    foreign[2] = s(&other);
    assert_eq!(code(&foreign).0, Some(2));
}

#[test]
fn convert_removes_leftovers_of_dead_runs_and_losers_clean_up() {
    let dir = scratch();
    let out = dir.path().join("ds");
    let dead = dir.path().join(format!(".ds.partial-{DEAD_PID}"));
    let live = dir.path().join(".ds.partial-1");
    for d in [&dead, &live] {
        std::fs::create_dir_all(d.join(".work")).unwrap();
    }
    run_ok(["convert", s(episode()), "--out", s(&out), "-q"]);
    assert!(
        !dead.exists(),
        "the dead run's partial directory is removed"
    );
    assert!(live.exists(), "a live process's is not");
    std::fs::remove_dir_all(&live).unwrap();
    assert_eq!(names(dir.path()), ["ds"]);
    // Two conversions into one --out at once: one wins, the other fails and removes its own partial.
    let race = dir.path().join("race");
    let spawn = || {
        crate::common::bin()
            .args(["convert", s(episode()), "--out", s(&race), "-q"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let (mut a, mut b) = (spawn(), spawn());
    let codes = [a.wait().unwrap().code(), b.wait().unwrap().code()];
    assert!(codes.contains(&Some(0)), "{codes:?}");
    assert_eq!(names(dir.path()), ["ds", "race"], "{codes:?}");
}

#[test]
fn recover_force_leaves_no_temporary_file() {
    let dir = scratch();
    let out = dir.path().join("out.mcap");
    std::fs::write(&out, b"old").unwrap();
    let dead = dir.path().join(format!(".out.mcap.recover-{DEAD_PID}.tmp"));
    std::fs::write(&dead, b"leftover").unwrap();
    run_ok(["recover", s(episode()), "-o", s(&out), "--force", "-q"]);
    assert_eq!(names(dir.path()), ["out.mcap"]);
    // A directory as the output is refused before anything is written.
    let target = dir.path().join("adir");
    std::fs::create_dir(&target).unwrap();
    let (c, err) = code(&["recover", s(episode()), "-o", s(&target), "--force", "-q"]);
    assert_eq!(c, Some(2), "{err}");
    assert!(err.contains("is a directory"), "{err}");
    assert_eq!(names(dir.path()), ["adir", "out.mcap"]);
}

#[test]
fn numbers_are_range_checked_where_they_are_parsed() {
    let dir = scratch();
    let ds = dir.path().join("nowhere");
    let ep = s(episode());
    let cases: Vec<Vec<&str>> = vec![
        vec!["train", s(&ds), "--out", "x", "--lr", "nan"],
        vec!["train", s(&ds), "--out", "x", "--lr", "-1"],
        vec!["train", s(&ds), "--out", "x", "--lr", "0"],
        vec!["train", s(&ds), "--out", "x", "--foreground-weight", "nan"],
        vec!["train", s(&ds), "--out", "x", "--foreground-weight", "-1"],
        vec![
            "train",
            s(&ds),
            "--out",
            "x",
            "--decoder-foreground-weight",
            "nan",
        ],
        vec![
            "train",
            s(&ds),
            "--out",
            "x",
            "--decoder-foreground-weight",
            "-1",
        ],
        vec!["train", s(&ds), "--out", "x", "--batch-size", "0"],
        vec!["generate", "--out", "x", "--episodes", "1000000000000"],
        vec![
            "generate",
            "--out",
            "x",
            "--frames-per-episode",
            "1000000000000",
        ],
        vec!["generate", "--out", "x", "--episodes", "0"],
        vec!["generate", "--out", "x", "--jobs", "0"],
        vec!["convert", ep, "--out", "x", "--jobs", "0"],
        vec!["convert", ep, "--out", "x", "--tolerance-ms", "-1"],
        vec!["convert", ep, "--out", "x", "--tolerance-ms", "nan"],
        vec!["convert", ep, "--out", "x", "--zstd-level", "0"],
        vec!["convert", ep, "--out", "x", "--zstd-level", "99"],
        vec!["convert", ep, "--out", "x", "--image-zstd-level", "23"],
        vec!["convert", ep, "--out", "x", "--fps", "0"],
        vec!["convert", ep, "--out", "x", "--episode-seconds", "inf"],
        vec!["convert", ep, "--out", "x", "--validation-fraction", "1"],
        vec!["convert", ep, "--out", "x", "--max-file-mb", "0"],
        vec!["recover", ep, "-o", "x", "--zstd-level", "0"],
        vec!["recover", ep, "-o", "x", "--chunk-size-bytes", "0"],
        vec!["merge", "a", "--out", "x", "--max-file-mb", "0"],
        vec!["run", "--out", "x", "--jobs", "0"],
    ];
    for args in &cases {
        let mut full = args.clone();
        full.push("-q");
        let o = crate::common::bin()
            .args(&full)
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(2),
            "{args:?}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        // Refused before anything was written.
        assert!(!dir.path().join("x").exists(), "{args:?} wrote its output");
    }
}

#[test]
fn exit_codes_hold_for_every_verb() {
    let dir = scratch();
    let missing = dir.path().join("missing.mcap");
    let missing_dir = dir.path().join("missing-dataset");
    let text = dir.path().join("text.mcap");
    std::fs::write(&text, b"this is not an MCAP file\n").unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let not_dataset = dir.path().join("not-a-dataset");
    std::fs::create_dir(&not_dataset).unwrap();
    std::fs::write(not_dataset.join("x.txt"), b"x").unwrap();
    let out = |n: &str| dir.path().join(n).to_string_lossy().into_owned();
    // Missing input: 2 (usage) in every verb, with one wording.
    let missing_cases: Vec<Vec<String>> = vec![
        vec!["inspect".into(), s(&missing).into()],
        vec!["doctor".into(), s(&missing).into()],
        vec!["cat".into(), s(&missing).into()],
        vec![
            "recover".into(),
            s(&missing).into(),
            "-o".into(),
            out("r.mcap"),
        ],
        vec![
            "convert".into(),
            s(&missing).into(),
            "--out".into(),
            out("ds"),
        ],
        vec!["check".into(), s(&missing_dir).into()],
        vec![
            "merge".into(),
            s(&missing_dir).into(),
            "--out".into(),
            out("m"),
        ],
        vec![
            "train".into(),
            s(&missing_dir).into(),
            "--out".into(),
            out("t"),
        ],
    ];
    for args in &missing_cases {
        let (c, err) = code(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert_eq!(c, Some(2), "{args:?}\n{err}");
        assert!(
            err.contains("cannot read") && err.contains("no such file or directory"),
            "{args:?}\n{err}"
        );
    }
    // Bad input: 1 (failure) in every verb that reads it.
    for bad in [&text, &empty] {
        let bad_cases: Vec<Vec<String>> = vec![
            vec!["inspect".into(), s(bad).into()],
            vec!["doctor".into(), s(bad).into()],
            vec!["cat".into(), s(bad).into()],
            vec!["recover".into(), s(bad).into(), "-o".into(), out("r.mcap")],
            vec!["convert".into(), s(bad).into(), "--out".into(), out("ds")],
        ];
        for args in &bad_cases {
            let (c, err) = code(&args.iter().map(String::as_str).collect::<Vec<_>>());
            assert_eq!(c, Some(1), "{args:?}\n{err}");
            if args[0] != "doctor" && args[0] != "convert" {
                let why = if bad == &empty {
                    "is not an MCAP file: the file is empty (0 bytes)"
                } else {
                    "is not an MCAP file: it does not start with the MCAP magic"
                };
                assert!(err.contains(why), "{args:?}\n{err}");
            }
        }
        // `recover` leaves nothing behind, neither the output nor its temporary sibling.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("r.mcap") || n.starts_with(".r.mcap"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }
    let (c, err) = code(&["doctor", s(&empty)]);
    assert_eq!(c, Some(1));
    let doctor = String::from_utf8(run(["doctor", s(&empty)]).stdout).unwrap();
    assert!(
        doctor.contains("the file is empty (0 bytes)"),
        "{doctor}\n{err}"
    );
    for args in [
        vec!["check", s(&not_dataset)],
        vec!["train", s(&not_dataset), "--out", &out("t2")],
    ] {
        let (c, err) = code(&args);
        assert_eq!(c, Some(1), "{args:?}\n{err}");
    }
    // A read-only --out: 1 in every verb that writes.
    let ro = dir.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    let mut perms = std::fs::metadata(&ro).unwrap().permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut perms, 0o555);
    std::fs::set_permissions(&ro, perms).unwrap();
    let probe = ro.join("probe");
    if std::fs::write(&probe, b"").is_ok() {
        // Running as root: permissions do not stop writes; nothing to check here.
        return;
    }
    let ro_out = |n: &str| ro.join(n).to_string_lossy().into_owned();
    for args in [
        vec![
            "generate".to_owned(),
            "--out".into(),
            ro_out("g"),
            "--episodes".into(),
            "1".into(),
            "--frames-per-episode".into(),
            "2".into(),
        ],
        vec![
            "convert".into(),
            s(episode()).into(),
            "--out".into(),
            ro_out("ds"),
        ],
        vec![
            "recover".into(),
            s(episode()).into(),
            "-o".into(),
            ro_out("r.mcap"),
        ],
    ] {
        let (c, err) = code(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert_eq!(c, Some(1), "{args:?}\n{err}");
    }
}

#[test]
fn convert_descends_into_subdirectories_as_inspect_does() {
    let dir = scratch();
    let nested = dir.path().join("in").join("day1");
    std::fs::create_dir_all(&nested).unwrap();
    std::fs::copy(episode(), nested.join("a.mcap")).unwrap();
    let report: Value = serde_json::from_slice(
        &run_ok([
            "convert",
            s(&dir.path().join("in")),
            "--out",
            s(&dir.path().join("ds")),
            "-q",
        ])
        .stdout,
    )
    .unwrap();
    assert_eq!(report["inputs"].as_u64(), Some(1));
}

#[test]
fn train_out_refuses_the_dataset_and_unrelated_directories() {
    let dir = scratch();
    let ds = dir.path().join("ds");
    run_ok(["convert", s(episode()), "--out", s(&ds), "-q"]);
    let (c, err) = code(&["train", s(&ds), "--out", s(&ds), "-q"]);
    assert_eq!(c, Some(2), "{err}");
    let (c, err) = code(&["train", s(&ds), "--out", s(&ds.join("model")), "-q"]);
    assert_eq!(c, Some(2), "{err}");
    let other = dir.path().join("photos");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("cat.jpg"), b"jpeg").unwrap();
    let (c, err) = code(&["train", s(&ds), "--out", s(&other), "-q"]);
    assert_eq!(c, Some(2), "{err}");
    assert!(err.contains("holds no earlier training run"), "{err}");
    assert_eq!(names(&other), ["cat.jpg"]);
}

#[test]
fn doctor_accepts_a_schema_only_in_the_summary_of_rosbag2() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join(
        "tests/fixtures/ros2/bag_with_topics_and_service_events/bag_with_topics_and_service_events.mcap",
    );
    let o = run(["doctor", s(&bag), "--json"]);
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    let text = String::from_utf8(run(["doctor", s(&bag)]).stdout).unwrap();
    assert_eq!(o.status.code(), Some(0), "{text}");
    assert!(!text.contains("differs from the data section"), "{text}");
    assert!(
        text.contains("schema 3") && text.contains("in the summary only"),
        "{text}"
    );
    assert!(
        report
            .to_string()
            .contains("no channel of the data section uses it")
    );
}

#[test]
fn a_failed_create_says_cannot_create_not_cannot_read() {
    let dir = scratch();
    // `--out` under a regular file: the output directory cannot be created (ENOTDIR), whoever runs the test.
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let out = file.join("ds");
    let (c, err) = code(&["convert", s(episode()), "--out", s(&out)]);
    assert_eq!(c, Some(1), "{err}");
    assert!(err.contains("cannot create"), "{err}");
    assert!(!err.contains("cannot read"), "{err}");
}
