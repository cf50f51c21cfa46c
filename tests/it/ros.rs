//! ROS decoding on the rosbag2 samples in `tests/fixtures/ros2/`: `cat` decodes every message of every sample
//! (counts as upstream's `metadata.yaml` or the file's statistics give them), `doctor --decode` finds nothing
//! wrong with them, and the sample with a wrong message encoding is refused on every message. The values are
//! checked against the Python decoders in `tests/python/test_ros_interop.py`.

use std::path::{Path, PathBuf};

use snakefarm::inspect::doctor::Check;
use snakefarm::inspect::{CatConfig, DoctorConfig, cat_file, doctor_file};

fn samples() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|e| e == "mcap") {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    walk(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ros2"),
        &mut out,
    );
    out.sort();
    out
}

#[test]
fn cat_decodes_every_message_of_every_rosbag2_sample() {
    let files = samples();
    // The 13 upstream samples and our 5 sensor bag files (`sensors/`: arm_0, arm_1, mobile_0, encodings_0,
    // tasks_0).
    assert_eq!(files.len(), 18);
    let mut total = 0;
    for path in &files {
        let mut out = Vec::new();
        let summary = cat_file(path, &CatConfig::default(), &mut out).unwrap();
        let lines: Vec<serde_json::Value> = out
            .split(|b| *b == b'\n')
            .filter(|l| !l.is_empty())
            .map(|l| serde_json::from_slice(l).unwrap())
            .collect();
        assert_eq!(lines.len() as u64, summary.messages_written);
        if path.to_string_lossy().contains("wrong_rmw") {
            assert_eq!(summary.decode_errors, summary.messages_written);
            assert_eq!(summary.decode_failures.len(), 2);
            for f in summary.decode_failures.values() {
                assert!(
                    f.first_error.contains("`wrong_format`"),
                    "{}",
                    f.first_error
                );
            }
            continue;
        }
        assert_eq!(
            summary.decode_errors,
            0,
            "{}: {:?}",
            path.display(),
            summary.decode_failures
        );
        assert!(
            lines.iter().all(|l| l["message"].is_object()),
            "{}",
            path.display()
        );
        let report = doctor_file(
            path,
            &DoctorConfig {
                decode: true,
                ..DoctorConfig::default()
            },
        )
        .unwrap();
        // Some upstream samples' summary records differ from the data section's (plain doctor reports
        // that); what matters here is that no message fails to decode.
        let decode: Vec<_> = report
            .problems
            .iter()
            .filter(|p| p.check == Check::Decode)
            .collect();
        assert!(decode.is_empty(), "{}: {decode:?}", path.display());
        total += lines.len();
    }
    // 10 + 12 + 13 + 7 + 150 + 75 + 1324 + 1324 + 529 + 20 + 5 + 1246 (wrong_rmw_test not counted), and the
    // sensor bags: 541 + 540 (arm), 440 (mobile), 13 (encodings), 3 + 300 (tasks).
    assert_eq!(total, 4715 + 1081 + 440 + 13 + 303);
}

#[test]
fn doctor_decode_reports_the_wrong_encoding_once_per_channel() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/ros2/wrong_rmw_test/wrong_rmw_test_0.mcap");
    let plain = doctor_file(&path, &DoctorConfig::default()).unwrap();
    assert!(plain.problems.iter().all(|p| p.check != Check::Decode));
    let report = doctor_file(
        &path,
        &DoctorConfig {
            decode: true,
            ..DoctorConfig::default()
        },
    )
    .unwrap();
    let decode: Vec<_> = report
        .problems
        .iter()
        .filter(|p| p.check == Check::Decode)
        .collect();
    assert_eq!(decode.len(), 2, "{:?}", report.problems);
    for p in decode {
        assert!(
            p.message.contains("wrong_format") && p.at.is_some(),
            "{}",
            p.message
        );
    }
}

/// `doctor` says which CRCs a file saves: rosbag2's writer (`libmcap`) saves none, the Go writer saves the
/// chunks' but not the data section's; the text report notes what no CRC covers.
#[test]
fn doctor_says_what_no_crc_covers() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ros2");
    let rosbag2 = doctor_file(
        &dir.join("cdr_test/cdr_test_0.mcap"),
        &DoctorConfig::default(),
    )
    .unwrap();
    assert_eq!(
        (
            rosbag2.crcs.chunks_with_crc,
            rosbag2.crcs.chunks_without_crc
        ),
        (0, rosbag2.chunks)
    );
    assert_eq!(rosbag2.crcs.data_section_crc, Some(false));
    let text = snakefarm::inspect::render::doctor_text(&rosbag2);
    assert!(text.contains("1 of its 1 chunks save no CRC"), "{text}");
    assert!(text.contains("no data section CRC"), "{text}");

    let go = doctor_file(&dir.join("talker/talker.mcap"), &DoctorConfig::default()).unwrap();
    assert_eq!(
        (go.crcs.chunks_with_crc, go.crcs.chunks_without_crc),
        (go.chunks, 0)
    );
    let text = snakefarm::inspect::render::doctor_text(&go);
    assert!(!text.contains("chunks save no CRC"), "{text}");
    assert!(text.contains("no data section CRC"), "{text}");
}
