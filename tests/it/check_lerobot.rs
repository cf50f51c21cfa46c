//! `snakefarm check` on a dataset LeRobot itself wrote (`tests/fixtures/lerobot/tiny`, see its README): no
//! `manifest.json`, snappy pages and LeRobot's conventions (an image under `observation.images.*`, a scalar
//! feature, two tasks, the image's file name in `path`, every feature in the `huggingface` metadata). It passes,
//! the rules that need our manifest are listed as skipped, and broken copies fail with the rule named.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::common::{run, scratch};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot/tiny")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// `check --json` of `root`: (exit code, report).
fn check(root: &Path) -> (Option<i32>, Value) {
    let out = run([
        "check".as_ref(),
        root.as_os_str(),
        "--json".as_ref(),
        "-q".as_ref(),
    ]);
    let report = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code(), report)
}

fn rules(report: &Value) -> Vec<String> {
    report["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["rule"].as_str().unwrap().to_owned())
        .collect()
}

#[test]
fn a_dataset_lerobot_wrote_passes_with_the_manifest_rules_skipped() {
    let (code, report) = check(&fixture());
    assert_eq!(report["problems"], serde_json::json!([]), "{report:#}");
    assert_eq!(code, Some(0));
    assert_eq!(report["manifest"], false);
    assert_eq!(
        (report["episodes"].as_u64(), report["frames"].as_u64()),
        (Some(2), Some(21))
    );
    let skipped: Vec<(&str, &str)> = report["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["rule"].as_str().unwrap(), s["reason"].as_str().unwrap()))
        .collect();
    assert_eq!(
        skipped.iter().map(|s| s.0).collect::<Vec<_>>(),
        ["manifest", "card", "split-alignment"]
    );
    assert!(
        skipped
            .iter()
            .all(|s| s.1.starts_with("skipped: no manifest.json"))
    );
    // The text report lists them too.
    let out = run(["check".as_ref(), fixture().as_os_str()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("[manifest] skipped: no manifest.json"),
        "{text}"
    );
}

fn edit_json(path: &Path, f: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn broken_copies_fail_with_the_rule_named() {
    let dir = scratch();
    // fps 20 where the frames were written at 10: every timestamp is off.
    let fps = dir.path().join("fps");
    copy_dir(&fixture(), &fps);
    edit_json(&fps.join("meta/info.json"), |v| v["fps"] = 20.into());
    let (code, report) = check(&fps);
    assert_eq!(code, Some(1));
    assert!(
        rules(&report).contains(&"timestamp".to_owned()),
        "{report:#}"
    );

    // A feature without statistics, a mean that is not the data's, and a wrong total.
    let stats = dir.path().join("stats");
    copy_dir(&fixture(), &stats);
    edit_json(&stats.join("meta/stats.json"), |v| {
        v.as_object_mut().unwrap().remove("action");
        v["observation.state"]["mean"][0] = 5.0.into();
    });
    edit_json(&stats.join("meta/info.json"), |v| {
        v["total_frames"] = 22.into();
    });
    let (code, report) = check(&stats);
    assert_eq!(code, Some(1));
    let details: Vec<&str> = report["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["detail"].as_str().unwrap())
        .collect();
    assert!(details.contains(&"no statistics of action"), "{details:?}");
    assert!(
        details
            .iter()
            .any(|d| d.starts_with("observation.state.mean is [5.0")),
        "{details:?}"
    );
    assert!(
        details.contains(&"total_frames is 22, expected 21"),
        "{details:?}"
    );

    // A directory with neither manifest nor info.json is no dataset.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(empty.join("data")).unwrap();
    let (code, report) = check(&empty);
    assert_eq!(code, Some(1));
    assert_eq!(rules(&report), ["manifest"]);
}
