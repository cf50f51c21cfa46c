//! `snakefarm convert --numeric-topic` through the binary: a foreign MCAP written here with the `mcap` writer
//! (RawImage camera, PoseInFrame pose, a JSON numeric channel and a protobuf `foxglove.Vector3` one) and our own
//! generated episode (its `snakefarm.GaitCommand` as a numeric topic, equal to `action`). Asserts the column
//! values against the messages, the names in `meta/info.json`, the train stats, `check`, and the errors for
//! a topic without a numeric field, a missing topic and a column name that is taken.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Int64Type};
use mcap::records::MessageHeader;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use prost::Message as _;
use serde_json::Value;
use snakefarm::schema::messages::{self, Pose, PoseInFrame, RawImage, Vector3, foxglove_schema};

use crate::common::{run, run_ok, scratch};

/// Camera frames in the foreign fixture (20 fps).
const FRAMES: u64 = 30;
const PERIOD_NS: u64 = 50_000_000;
/// The JSON channel logs 20 ms after each frame: frame k takes message k - 1, never message k.
const JSON_DELAY_NS: u64 = 20_000_000;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp paths")
}

/// The JSON message logged after frame `i`.
fn imu_json(i: u64) -> String {
    format!(
        r#"{{"header": {{"frame_id": "imu", "seq": {i}}}, "linear_acceleration": {{"x": {x}, "y": {y}, "z": -9.75}}, "valid": {valid}, "covariance": [{i}, 0.5]}}"#,
        x = i as f64 * 0.5,
        y = -(i as f64),
        valid = i.is_multiple_of(2),
    )
}

/// A foreign recording: `/cam` (RawImage rgb8 4×3), `/pose` (PoseInFrame), `/imu/data` (JSON), `/wheel`
/// (protobuf Vector3) and `/label` (JSON without a number).
fn write_foreign(path: &Path) {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .library("convert_numeric test")
        .create(&mut file)
        .unwrap();
    let channel = |w: &mut mcap::Writer<_>, topic: &str, schema: Option<messages::SchemaRecord>| {
        let sid = match schema {
            Some(sc) => w.add_schema(&sc.name, &sc.encoding, &sc.data).unwrap(),
            None => 0,
        };
        let enc = if sid == 0 { "json" } else { "protobuf" };
        w.add_channel(sid, topic, enc, &BTreeMap::new()).unwrap()
    };
    let cam = channel(&mut w, "/cam", Some(foxglove_schema::<RawImage>()));
    let pose = channel(&mut w, "/pose", Some(foxglove_schema::<PoseInFrame>()));
    let imu = channel(&mut w, "/imu/data", None);
    let wheel = channel(&mut w, "/wheel", Some(foxglove_schema::<Vector3>()));
    let label = channel(&mut w, "/label", None);
    let put = |w: &mut mcap::Writer<_>, channel_id: u16, t: u64, data: &[u8]| {
        w.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: 0,
                log_time: t,
                publish_time: t,
            },
            data,
        )
        .unwrap();
    };
    for i in 0..FRAMES {
        let t = 1_000_000_000 + i * PERIOD_NS;
        let img = RawImage {
            width: 4,
            height: 3,
            encoding: "rgb8".into(),
            step: 12,
            data: (0..36)
                .map(|b| (b * 7 + i) as u8)
                .collect::<Vec<u8>>()
                .into(),
            ..Default::default()
        };
        put(&mut w, cam, t, &img.encode_to_vec());
        let p = PoseInFrame {
            frame_id: "world".into(),
            pose: Some(Pose {
                position: Some(Vector3 {
                    x: i as f64,
                    y: 0.0,
                    z: 0.0,
                }),
                orientation: Some(messages::quaternion_from_yaw(0.0)),
            }),
            ..Default::default()
        };
        put(&mut w, pose, t, &p.encode_to_vec());
        let v = Vector3 {
            x: i as f64 * 0.25,
            y: -(i as f64) * 2.0,
            z: 1.0,
        };
        put(&mut w, wheel, t, &v.encode_to_vec());
        put(&mut w, label, t, br#"{"name": "walk", "note": null}"#);
        put(&mut w, imu, t + JSON_DELAY_NS, imu_json(i).as_bytes());
    }
    w.finish().unwrap();
}

fn foreign(dir: &Path) -> PathBuf {
    let path = dir.join("foreign.mcap");
    write_foreign(&path);
    path
}

/// Every frame row of a dataset, each batch as read.
fn batches(root: &Path) -> Vec<RecordBatch> {
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("manifest.json")).unwrap())
            .unwrap();
    let mut out = Vec::new();
    for f in manifest["files"].as_array().unwrap() {
        let file = std::fs::File::open(root.join(f["path"].as_str().unwrap())).unwrap();
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .unwrap()
            .build()
            .unwrap();
        out.extend(reader.map(Result::unwrap));
    }
    out
}

/// Column `name` as one `Vec<f32>` per row, with the row's `sim_time_ns`.
fn vectors(root: &Path, name: &str) -> BTreeMap<i64, Vec<f32>> {
    let mut out = BTreeMap::new();
    for b in batches(root) {
        let times = b
            .column_by_name("sim_time_ns")
            .unwrap()
            .as_primitive::<Int64Type>()
            .values()
            .to_vec();
        let list = b
            .column_by_name(name)
            .unwrap_or_else(|| panic!("no column {name}"))
            .as_fixed_size_list();
        for (r, t) in times.into_iter().enumerate() {
            let v = list.value(r);
            out.insert(t, v.as_primitive::<Float32Type>().values().to_vec());
        }
    }
    out
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn check_ok(root: &Path) {
    let out = run(["check", s(root), "-q"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "check:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn numeric_topics_become_float_columns_joined_like_the_pose() {
    let dir = scratch();
    let input = foreign(dir.path());
    // The JSON topic from the TOML mapping, the protobuf one from the flag.
    let mapping = dir.path().join("topics.toml");
    std::fs::write(
        &mapping,
        "image = \"/cam\"\npose = \"/pose\"\nnumeric = [\"/imu/data\"]\n",
    )
    .unwrap();
    let root = dir.path().join("ds");
    let out = run([
        "convert",
        s(&input),
        "--out",
        s(&root),
        "--topics",
        s(&mapping),
        "--numeric-topic",
        "/wheel",
        "--fps",
        "20",
        "--frame-provenance",
        "-q",
    ]);
    // Frame 0 has no JSON message at or before it (the first comes 20 ms later): dropped, counted, exit 3.
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["counts"]["no_state"], 1, "{report:#}");
    assert_eq!(
        report["no_state_by_topic"],
        serde_json::json!({"/imu/data": 1}),
        "{report:#}"
    );
    assert_eq!(report["counts"]["emitted"], FRAMES - 1);
    assert_eq!(report["frames"], FRAMES - 1);

    let imu = vectors(&root, "observation.imu.data");
    let wheel = vectors(&root, "observation.wheel");
    assert_eq!(imu.len() as u64, FRAMES - 1);
    for k in 1..FRAMES {
        let t = (1_000_000_000 + k * PERIOD_NS) as i64;
        // Frame k takes the JSON message logged after frame k - 1 (30 ms old), not the one 20 ms after it.
        let j = (k - 1) as f32;
        let valid = if (k - 1).is_multiple_of(2) { 1.0 } else { 0.0 };
        assert_eq!(
            imu[&t],
            vec![j, j * 0.5, -j, -9.75, valid, j, 0.5],
            "frame {k}"
        );
        assert_eq!(
            wheel[&t],
            vec![k as f32 * 0.25, -(k as f32) * 2.0, 1.0],
            "frame {k}"
        );
    }

    let info = json(&root.join("meta/info.json"));
    let f = &info["features"]["observation.imu.data"];
    assert_eq!(f["dtype"], "float32");
    assert_eq!(f["shape"], serde_json::json!([7]));
    assert_eq!(
        f["names"],
        serde_json::json!([
            "header.seq",
            "linear_acceleration.x",
            "linear_acceleration.y",
            "linear_acceleration.z",
            "valid",
            "covariance[0]",
            "covariance[1]"
        ])
    );
    assert_eq!(
        info["features"]["observation.wheel"]["names"],
        serde_json::json!(["x", "y", "z"])
    );
    let stats = json(&root.join("meta/stats.json"));
    let w = &stats["observation.wheel"];
    assert_eq!(w["min"], serde_json::json!([0.25, -58.0, 1.0]), "{w}");
    assert_eq!(w["max"], serde_json::json!([7.25, -2.0, 1.0]), "{w}");
    assert_eq!(
        stats["observation.imu.data"]["count"],
        serde_json::json!([FRAMES - 1])
    );
    check_ok(&root);

    // `check` validates the numeric feature like the others: a stats entry of the wrong shape is caught.
    let mut broken = stats.clone();
    broken["observation.wheel"]["min"] = serde_json::json!([0.25, -58.0]);
    std::fs::write(
        root.join("meta/stats.json"),
        serde_json::to_string_pretty(&broken).unwrap(),
    )
    .unwrap();
    let out = run(["check", s(&root), "-q"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("observation.wheel.min has shape [2], expected [3]"),
        "{text}"
    );
}

#[test]
fn our_gait_command_as_a_numeric_topic_equals_the_action_column() {
    let dir = scratch();
    let raw = dir.path().join("raw");
    run_ok([
        "generate",
        "--out",
        s(&raw),
        "--episodes",
        "1",
        "--frames-per-episode",
        "20",
        "--width",
        "16",
        "--height",
        "16",
        "--seed",
        "3",
        "-q",
    ]);
    let root = dir.path().join("ds");
    run_ok([
        "convert",
        s(&raw),
        "--out",
        s(&root),
        "--numeric-topic",
        "/snake/command",
        "--frame-provenance",
        "-q",
    ]);
    let info = json(&root.join("meta/info.json"));
    let names: Vec<String> =
        serde_json::from_value(info["features"]["observation.snake.command"]["names"].clone())
            .unwrap();
    assert_eq!(names[..2], ["timestamp.seconds", "timestamp.nanos"]);
    assert_eq!(names[2..], snakefarm::layout::columns::ACTION_NAMES);
    let command = vectors(&root, "observation.snake.command");
    let action = vectors(&root, "action");
    assert_eq!(command.len(), 20);
    for (t, a) in &action {
        let c = &command[t];
        assert_eq!(&c[2..], a.as_slice(), "at {t} ns");
        // The command's own timestamp is the frame's time.
        let stamp_ns = f64::from(c[0]) * 1e9 + f64::from(c[1]);
        assert!(
            (stamp_ns - *t as f64).abs() < 1e3 * 1e3,
            "{stamp_ns} vs {t}"
        );
    }
    check_ok(&root);
}

#[test]
fn a_numeric_topic_without_a_number_a_missing_one_and_a_taken_column_are_refused() {
    let dir = scratch();
    let input = foreign(dir.path());
    let base = [
        "convert",
        s(&input),
        "--image-topic",
        "/cam",
        "--pose-topic",
        "/pose",
        "-q",
        "--out",
    ];
    let attempt = |out: &str, topic: &str| {
        let mut args = base.to_vec();
        args.extend([out, "--numeric-topic", topic]);
        run(args)
    };

    let out_dir = dir.path().join("a");
    let out = attempt(s(&out_dir), "/label");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    for part in [
        "/label",
        "no numeric field",
        "name (string)",
        "note (null)",
        "foreign.mcap",
    ] {
        assert!(err.contains(part), "{part:?} not in {err}");
    }
    assert!(!out_dir.exists());

    let out_dir = dir.path().join("b");
    let out = attempt(s(&out_dir), "/imu/raw");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no numeric topic \"/imu/raw\""), "{err}");
    for topic in ["/cam", "/pose", "/imu/data", "/wheel", "/label"] {
        assert!(err.contains(topic), "{topic} missing in: {err}");
    }
    assert!(!out_dir.exists());

    let out_dir = dir.path().join("c");
    let out = attempt(s(&out_dir), "/head_pose");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("observation.head_pose"), "{err}");
}
