//! `snakefarm convert` on ROS 2 bags: the rosbags-written fixtures of `tests/fixtures/ros2/sensors/` (their
//! README gives every value as a formula of the message index, reproduced here). Every image encoding decodes
//! to the known pixels; the arm bag (split over two files: one recording) converts with its camera, the TF
//! gripper pose and the joints by name; the mobile bag with odometry, poses and a numeric Twist (also as the
//! action, through `--command-topic`); header-stamp
//! time shifts which state a frame takes exactly as the stamps say; `check` passes every dataset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Int64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value;
use snakefarm::convert::decode::{Decoded, ImageData};
use snakefarm::convert::rosdecode::{RosChannel, RosRole};
use snakefarm::ros::Codec;

use crate::common::{TWIST_FIELDS, copy_dir, info, names, run, run_ok, scratch};

/// Log time of the first message of every fixture bag.
const T0: i64 = 1_700_000_000_000_000_000;
const MS: i64 = 1_000_000;

fn sensors(bag: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/ros2/sensors")
        .join(bag)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 paths")
}

/// The arm and mobile cameras' frame k at (x, y), as RGB.
fn camera_rgb(k: u32, x: u32, y: u32) -> [u8; 3] {
    [
        ((4 * x + k) % 256) as u8,
        ((5 * y + 2 * k) % 256) as u8,
        ((x + y + 3 * k) % 256) as u8,
    ]
}

fn joint_position(j: u32, i: u32) -> f64 {
    f64::from(j) * 0.1 + f64::from(i) * 0.001
}

fn gripper_pose(m: u32) -> [f64; 3] {
    let m = f64::from(m);
    [0.25 + m * 0.001, -0.1 + m * 0.0005, m * 0.01]
}

/// One dataset row: its time, image (PNG bytes) and float vectors by column.
struct Row {
    png: Vec<u8>,
    floats: BTreeMap<String, Vec<f32>>,
    frame_index: i64,
}

fn rows(root: &Path) -> BTreeMap<i64, Row> {
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("manifest.json")).unwrap())
            .unwrap();
    let mut out = BTreeMap::new();
    for f in manifest["files"].as_array().unwrap() {
        let file = std::fs::File::open(root.join(f["path"].as_str().unwrap())).unwrap();
        let batches: Vec<RecordBatch> = ParquetRecordBatchReaderBuilder::try_new(file)
            .unwrap()
            .build()
            .unwrap()
            .map(Result::unwrap)
            .collect();
        for b in batches {
            let col = |n: &str| {
                b.column_by_name(n)
                    .unwrap()
                    .as_primitive::<Int64Type>()
                    .clone()
            };
            let times = col("sim_time_ns");
            let frames = col("frame_index");
            let images = b.column_by_name("observation.image").unwrap().as_struct();
            let bytes = images.column(0).as_binary::<i32>();
            for r in 0..b.num_rows() {
                let mut floats = BTreeMap::new();
                for (field, array) in b.schema().fields().iter().zip(b.columns()) {
                    if let Some(list) = array.as_fixed_size_list_opt() {
                        let v = list.value(r);
                        floats.insert(
                            field.name().clone(),
                            v.as_primitive::<Float32Type>().values().to_vec(),
                        );
                    }
                }
                out.insert(
                    times.value(r),
                    Row {
                        png: bytes.value(r).to_vec(),
                        floats,
                        frame_index: frames.value(r),
                    },
                );
            }
        }
    }
    out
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

fn report(out: &std::process::Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn assert_close(got: f32, want: f64, what: &str) {
    assert!(
        (f64::from(got) - want).abs() < 1e-5,
        "{what}: {got} != {want}"
    );
}

/// The `/cmd_vel` Twist the mobile bag logs at frame `k` (its message 2k, at T0 + 100 ms·k + 3 ms): linear then
/// angular.
fn cmd_vel(k: u32) -> [f64; 6] {
    let n = f64::from(2 * k);
    [0.5 + n * 0.01, 0.0, 0.0, 0.0, 0.0, -0.2 + n * 0.005]
}

const ARM_ARGS: [&str; 10] = [
    "--image-topic",
    "/camera/front/image_raw",
    "--pose-topic",
    "/tf",
    "--pose-child-frame",
    "gripper",
    "--joint-states-topic",
    "/joint_states",
    "--joint-names",
    "joint_1,joint_2,joint_3,joint_4,joint_5,joint_6",
];

fn convert_arm(input: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "convert",
        "--frame-provenance",
        s(input),
        "--out",
        s(out),
        "--fps",
        "10",
    ];
    args.extend(ARM_ARGS);
    args.extend(["--validation-fraction", "0", "-q"]);
    args.extend(extra);
    run(args)
}

#[test]
fn the_split_arm_bag_converts_as_one_recording_with_camera_gripper_pose_and_named_joints() {
    let dir = scratch();
    let root = dir.path().join("arm");
    let out = convert_arm(&sensors("arm"), &root, &[]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report(&out);
    // Two files, one recording: one episode of all 40 camera frames (20 of them from the second file).
    assert_eq!(rep["inputs"], 1, "{rep:#}");
    assert_eq!(rep["episodes"], 1, "{rep:#}");
    assert_eq!(rep["frames"], 40, "{rep:#}");
    let rows = rows(&root);
    assert_eq!(rows.len(), 40);
    for k in 0..40u32 {
        // Camera frame k is logged at T0 + 100 ms·k + 5 ms: it takes /tf message 5k (logged at + 2 ms) and
        // /joint_states message 10k (logged at T0 + 100 ms·k).
        let t = T0 + i64::from(k) * 100 * MS + 5 * MS;
        let row = &rows[&t];
        assert_eq!(row.frame_index, i64::from(k));
        let head = &row.floats["observation.head_pose"];
        let want = gripper_pose(5 * k);
        for (i, w) in want.iter().enumerate() {
            assert_close(head[i], *w, &format!("frame {k} head_pose[{i}]"));
        }
        // Joints in the order of --joint-names, though the messages name them 3, 1, 6, 2, 5, 4.
        let joints = &row.floats["observation.joint_positions"];
        let want: Vec<f32> = (1..=6).map(|j| joint_position(j, 10 * k) as f32).collect();
        assert_eq!(joints, &want, "frame {k}");
        let state = &row.floats["observation.state"];
        assert_eq!(&state[3..], &want[..], "frame {k}");
        // The image: rgb8 with 8 bytes of padding per row, PNG-encoded pixel for pixel.
        let img = image::load_from_memory(&row.png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (64, 48));
        for (x, y, p) in img.enumerate_pixels() {
            assert_eq!(p.0, camera_rgb(k, x, y), "frame {k} pixel ({x}, {y})");
        }
    }
    check_ok(&root);

    // The files are read in the order metadata.yaml lists them, not by name: renamed so that the name order
    // is the reverse, the bag converts to the same rows.
    let renamed = dir.path().join("renamed");
    std::fs::create_dir(&renamed).unwrap();
    std::fs::copy(
        sensors("arm").join("arm_0.mcap"),
        renamed.join("z_first.mcap"),
    )
    .unwrap();
    std::fs::copy(
        sensors("arm").join("arm_1.mcap"),
        renamed.join("a_second.mcap"),
    )
    .unwrap();
    let yaml = std::fs::read_to_string(sensors("arm").join("metadata.yaml"))
        .unwrap()
        .replace("arm_0.mcap", "z_first.mcap")
        .replace("arm_1.mcap", "a_second.mcap");
    std::fs::write(renamed.join("metadata.yaml"), yaml).unwrap();
    let root2 = dir.path().join("renamed-ds");
    let out = convert_arm(&renamed, &root2, &[]);
    assert_eq!(out.status.code(), Some(0));
    let again = self::rows(&root2);
    assert_eq!(again.len(), 40);
    for (t, row) in &rows {
        assert_eq!(again[t].floats, row.floats);
        assert_eq!(again[t].png, row.png);
    }

    // Without metadata.yaml a directory is what it was: each file its own recording (two episodes).
    let loose = dir.path().join("loose");
    copy_dir(&sensors("arm"), &loose);
    std::fs::remove_file(loose.join("metadata.yaml")).unwrap();
    let out = convert_arm(&loose, &dir.path().join("loose-ds"), &[]);
    let rep = report(&out);
    assert_eq!(rep["inputs"], 2, "{rep:#}");
    assert_eq!(rep["episodes"], 2, "{rep:#}");
}

#[test]
fn header_stamp_time_joins_on_the_stamps() {
    let dir = scratch();
    let root = dir.path().join("ds");
    let out = convert_arm(&sensors("arm"), &root, &["--time-source", "header_stamp"]);
    // Frame 0 is stamped 35 ms before its log time, before any joint state or transform: dropped, counted.
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report(&out);
    assert_eq!(rep["frames"], 39, "{rep:#}");
    assert_eq!(rep["counts"]["no_state"], 1, "{rep:#}");
    let rows = rows(&root);
    assert_eq!(rows.len(), 39);
    for k in 1..40u32 {
        // Frame k is stamped T0 + 100 ms·k − 30 ms. Joint states are stamped 2 ms before their log time
        // T0 + 10 ms·i: the latest at or before the frame is i = 10k − 3 (log time order would give 10k).
        // Transforms are stamped 1 ms early (T0 + 20 ms·m + 1 ms): m = 5k − 2 (log time order: 5k).
        let t = T0 + i64::from(k) * 100 * MS - 30 * MS;
        let row = rows.get(&t).unwrap_or_else(|| panic!("no row at {t}"));
        let joints = &row.floats["observation.joint_positions"];
        let want: Vec<f32> = (1..=6)
            .map(|j| joint_position(j, 10 * k - 3) as f32)
            .collect();
        assert_eq!(joints, &want, "frame {k}");
        let head = &row.floats["observation.head_pose"];
        for (i, w) in gripper_pose(5 * k - 2).iter().enumerate() {
            assert_close(head[i], *w, &format!("frame {k} head_pose[{i}]"));
        }
    }
    check_ok(&root);
}

#[test]
fn a_static_transform_holds_for_every_frame() {
    // camera_front_optical is only on /tf_static (one message at T0): read along with the /tf pose topic, it
    // holds for every frame, not just for the join tolerance after T0.
    let dir = scratch();
    let root = dir.path().join("ds");
    let out = run_ok([
        "convert",
        "--frame-provenance",
        s(&sensors("arm")),
        "--out",
        s(&root),
        "--fps",
        "10",
        "--image-topic",
        "/camera/wrist/image_raw/compressed",
        "--pose-topic",
        "/tf",
        "--pose-child-frame",
        "camera_front_optical",
        "--validation-fraction",
        "0",
        "-q",
    ]);
    assert_eq!(report(&out)["frames"], 40);
    let rows = rows(&root);
    for (t, row) in &rows {
        let head = &row.floats["observation.head_pose"];
        assert_close(head[0], 0.0, "x");
        assert_close(head[1], 0.3, "y");
        assert_close(head[2], std::f64::consts::FRAC_PI_2, &format!("yaw at {t}"));
    }
    // The wrist camera's JPEG frames, transcoded to PNG: flat 8x8 blocks within a few levels.
    let (t, first) = rows.iter().nth(7).unwrap();
    assert_eq!(*t, T0 + 7 * 100 * MS + 6 * MS);
    let img = image::load_from_memory(&first.png).unwrap().to_rgb8();
    for (x, y, p) in img.enumerate_pixels() {
        let want = [(32 * (x / 8) + 8 * 7) % 256, 40 * (y / 8), 128];
        for c in 0..3 {
            assert!(
                (i64::from(p.0[c]) - i64::from(want[c])).abs() <= 6,
                "pixel ({x}, {y}) {:?} vs {want:?}",
                p.0
            );
        }
    }
    check_ok(&root);
}

#[test]
fn the_mobile_bag_converts_with_odometry_poses_and_a_numeric_twist() {
    let dir = scratch();
    let mobile = sensors("mobile");
    for (topic, pose) in [
        // Frame k (logged at T0 + 100 ms·k + 5 ms) takes /odom message 5k, /pose message 2k and /amcl_pose
        // message k − 1 (logged at + 7 ms).
        (
            "/odom",
            (|k: f64| [0.05 * k, 0.025 * k, 0.025 * k]) as fn(f64) -> [f64; 3],
        ),
        ("/pose", |k| {
            let n = 2.0 * k;
            [1.0 + n * 0.02, -0.5 + n * 0.01, -0.3 + n * 0.01]
        }),
        ("/amcl_pose", |k| {
            let n = k - 1.0;
            [2.0 - n * 0.03, 0.75 + n * 0.02, 1.0 - n * 0.02]
        }),
    ] {
        let root = dir.path().join(topic.trim_start_matches('/'));
        let out = run([
            "convert",
            "--frame-provenance",
            s(&mobile),
            "--out",
            s(&root),
            "--fps",
            "10",
            "--image-topic",
            "/camera/image_raw",
            "--pose-topic",
            topic,
            "--numeric-topic",
            "/cmd_vel",
            "--validation-fraction",
            "0",
            "-q",
        ]);
        let rep = report(&out);
        let first = u32::from(topic == "/amcl_pose");
        assert_eq!(rep["frames"], 40 - first, "{topic}: {rep:#}");
        let rows = rows(&root);
        for k in first..40 {
            let t = T0 + i64::from(k) * 100 * MS + 5 * MS;
            let row = &rows[&t];
            let head = &row.floats["observation.head_pose"];
            for (i, w) in pose(f64::from(k)).iter().enumerate() {
                assert_close(head[i], *w, &format!("{topic} frame {k} head_pose[{i}]"));
            }
            let got = &row.floats["observation.cmd_vel"];
            assert_eq!(got.len(), 6);
            for (i, w) in cmd_vel(k).iter().enumerate() {
                assert_close(got[i], *w, &format!("cmd_vel[{i}] at frame {k}"));
            }
            if k == 9 {
                // bgr8 frames come out as RGB.
                let img = image::load_from_memory(&row.png).unwrap().to_rgb8();
                for (x, y, p) in img.enumerate_pixels() {
                    assert_eq!(p.0, camera_rgb(k, x, y), "pixel ({x}, {y})");
                }
            }
        }
        assert_eq!(names(&info(&root), "observation.cmd_vel"), TWIST_FIELDS);
        check_ok(&root);
    }
}

#[test]
fn a_ros_command_topic_becomes_the_action_with_its_field_names() {
    let dir = scratch();
    let root = dir.path().join("cmd");
    let out = run([
        "convert",
        "--frame-provenance",
        s(&sensors("mobile")),
        "--out",
        s(&root),
        "--fps",
        "10",
        "--image-topic",
        "/camera/image_raw",
        "--pose-topic",
        "/odom",
        "--command-topic",
        "/cmd_vel",
        "--validation-fraction",
        "0",
        "-q",
    ]);
    assert_eq!(
        report(&out)["frames"],
        40,
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = rows(&root);
    for k in 0..40u32 {
        let row = &rows[&(T0 + i64::from(k) * 100 * MS + 5 * MS)];
        let got = &row.floats["action"];
        assert_eq!(got.len(), 6, "frame {k}");
        for (i, w) in cmd_vel(k).iter().enumerate() {
            assert_close(got[i], *w, &format!("action[{i}] at frame {k}"));
        }
    }
    let info = info(&root);
    assert_eq!(info["features"]["action"]["shape"], serde_json::json!([6]));
    assert_eq!(names(&info, "action"), TWIST_FIELDS);
    check_ok(&root);
}

/// Every message of the encodings bag, decoded for `role` through the converter's ROS path, by topic.
fn decode_encodings(role: RosRole, topics: &[&str]) -> BTreeMap<String, Result<Decoded, String>> {
    let path = sensors("encodings").join("encodings_0.mcap");
    let bytes = std::fs::read(&path).unwrap();
    let mut out = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if !topics.contains(&m.channel.topic.as_str()) {
            continue;
        }
        let schema = m.channel.schema.as_ref().unwrap();
        let codec = Codec::new(
            &schema.name,
            &schema.encoding,
            &schema.data,
            &m.channel.message_encoding,
        )
        .unwrap();
        let mut d = RosChannel::new(&path, &m.channel.topic, role, codec, None, &[]).unwrap();
        let got = d
            .decode(&path, m.log_time, &m.data)
            .map(|v| v.expect("a value").value)
            .map_err(|e| e.to_string());
        out.insert(m.channel.topic.clone(), got);
    }
    out
}

fn enc_rgb(x: u32, y: u32) -> [u8; 3] {
    [
        (40 * x + 3) as u8,
        (60 * y + 7) as u8,
        (10 * x * y + 100) as u8,
    ]
}

#[test]
fn every_image_encoding_decodes_to_the_known_pixels() {
    let rgb_topics = [
        "/image/rgb8",
        "/image/bgr8",
        "/image/rgba8",
        "/image/bgra8",
        "/be/image_rgb8",
    ];
    let grey_topics = ["/image/mono8", "/image/mono16_le", "/image/mono16_be"];
    let compressed = ["/image/compressed_png", "/image/compressed_jpeg"];
    let all: Vec<&str> = rgb_topics
        .iter()
        .chain(&grey_topics)
        .chain(&compressed)
        .chain(&["/image/bayer_rggb8"])
        .copied()
        .collect();
    let got = decode_encodings(RosRole::Image, &all);
    assert_eq!(got.len(), all.len(), "{:?}", got.keys());
    let raw = |topic: &str| match &got[topic] {
        Ok(Decoded::Image(ImageData::Rgb8 {
            width_px,
            height_px,
            pixels,
        })) => {
            assert_eq!((*width_px, *height_px), (6, 4), "{topic}");
            pixels.clone()
        }
        other => panic!("{topic}: {other:?}"),
    };
    for topic in rgb_topics {
        let want: Vec<u8> = (0..4)
            .flat_map(|y| (0..6).flat_map(move |x| enc_rgb(x, y)))
            .collect();
        assert_eq!(raw(topic), want, "{topic}");
    }
    let mono8: Vec<u8> = (0..4u32)
        .flat_map(|y| (0..6u32).flat_map(move |x| [(20 * x + 30 * y + 5) as u8; 3]))
        .collect();
    assert_eq!(raw("/image/mono8"), mono8);
    // mono16 v = 1000x + 7000y + 123, its high byte, whichever byte order the message says.
    let mono16: Vec<u8> = (0..4u32)
        .flat_map(|y| (0..6u32).flat_map(move |x| [((1000 * x + 7000 * y + 123) >> 8) as u8; 3]))
        .collect();
    assert_eq!(raw("/image/mono16_le"), mono16);
    assert_eq!(raw("/image/mono16_be"), mono16);
    for topic in compressed {
        let (data, exact) = match &got[topic] {
            Ok(Decoded::Image(ImageData::Png(b))) => (b, true),
            Ok(Decoded::Image(ImageData::Jpeg(b))) => (b, false),
            other => panic!("{topic}: {other:?}"),
        };
        let img = image::load_from_memory(data).unwrap().to_rgb8();
        for (x, y, p) in img.enumerate_pixels() {
            let want = enc_rgb(x, y);
            for c in 0..3 {
                let d = (i32::from(p.0[c]) - i32::from(want[c])).abs();
                assert!(
                    if exact { d == 0 } else { d <= 12 },
                    "{topic} ({x}, {y}): {:?} vs {want:?}",
                    p.0
                );
            }
        }
    }
    let e = got["/image/bayer_rggb8"].as_ref().unwrap_err();
    assert!(e.contains("\"bayer_rggb8\" is not supported"), "{e}");
}

#[test]
fn big_endian_cdr_joint_states_and_poses_decode() {
    let got = decode_encodings(RosRole::Joints, &["/be/joint_states"]);
    let Ok(Decoded::Joints(v)) = &got["/be/joint_states"] else {
        panic!("{got:?}")
    };
    // In message order (3, 1, 6, 2, 5, 4), message 7 of the arm's formula.
    let want: Vec<f32> = [3, 1, 6, 2, 5, 4]
        .iter()
        .map(|&j| joint_position(j, 7) as f32)
        .collect();
    assert_eq!(v, &want);
    let got = decode_encodings(RosRole::Pose, &["/be/pose"]);
    let Ok(Decoded::Poses(p)) = &got["/be/pose"] else {
        panic!("{got:?}")
    };
    assert!((p[0].x_m - 1.06).abs() < 1e-12 && (p[0].y_m + 0.47).abs() < 1e-12);
    assert!((p[0].yaw_rad + 0.27).abs() < 1e-9, "{p:?}");
}

#[test]
fn unsupported_encodings_and_unknown_joint_names_are_clear_errors() {
    let dir = scratch();
    let out = run([
        "convert",
        "--frame-provenance",
        s(&sensors("encodings")),
        "--out",
        s(&dir.path().join("a")),
        "--image-topic",
        "/image/bayer_rggb8",
        "--pose-topic",
        "/be/pose",
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("encoding \"bayer_rggb8\" is not supported (rgb8, bgr8, rgba8, bgra8, mono8, mono16 are)"),
        "{err}"
    );
    assert!(!dir.path().join("a").exists());
    let out = run([
        "convert",
        "--frame-provenance",
        s(&sensors("arm")),
        "--out",
        s(&dir.path().join("b")),
        "--image-topic",
        "/camera/front/image_raw",
        "--pose-topic",
        "/tf",
        "--joint-states-topic",
        "/joint_states",
        "--joint-names",
        "joint_1,wrist_roll",
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("names the joint \"wrist_roll\"")
            && err.contains("joint_1, joint_2, joint_3, joint_4, joint_5, joint_6"),
        "{err}"
    );
    // A ROS type that is not one of the role's: the error names the type and the role.
    let out = run([
        "convert",
        "--frame-provenance",
        s(&sensors("mobile")),
        "--out",
        s(&dir.path().join("c")),
        "--image-topic",
        "/odom",
        "--pose-topic",
        "/pose",
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ROS type nav_msgs/Odometry, which cannot be used as image"),
        "{err}"
    );
    // --joint-names without a joint states topic is a usage error.
    let out = run([
        "convert",
        "--frame-provenance",
        s(&sensors("arm")),
        "--out",
        s(&dir.path().join("d")),
        "--image-topic",
        "/camera/front/image_raw",
        "--pose-topic",
        "/tf",
        "--joint-names",
        "joint_1",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn a_damaged_file_of_a_bag_is_read_past_and_named() {
    // The second file cut short: the first file's frames and what the second still holds are converted, the
    // damage is reported against the bag with the file's name, exit 3.
    let dir = scratch();
    let bag = dir.path().join("arm");
    copy_dir(&sensors("arm"), &bag);
    let second = bag.join("arm_1.mcap");
    let bytes = std::fs::read(&second).unwrap();
    std::fs::write(&second, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let root = dir.path().join("ds");
    let out = convert_arm(&bag, &root, &[]);
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report(&out);
    let frames = rep["frames"].as_u64().unwrap();
    assert!((20..40).contains(&frames), "{rep:#}");
    let damaged = rep["damaged_inputs"].as_array().unwrap();
    assert_eq!(damaged.len(), 1, "{rep:#}");
    assert!(damaged[0][0].as_str().unwrap().ends_with("arm"), "{rep:#}");
    assert!(
        damaged[0][1]["error"]
            .as_str()
            .unwrap()
            .starts_with("arm_1.mcap: "),
        "{rep:#}"
    );
    check_ok(&root);
}
