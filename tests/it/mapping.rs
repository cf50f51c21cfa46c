//! `convert --mapping` through the binary on the ROS 2 sensor bags of `tests/fixtures/ros2/sensors` (their
//! values are formulas of the message index, README there): the arm (two cameras, joint states by name, the
//! leader arm as the action, the gripper pose from TF) and the mobile robot (the action derived from the
//! odometry) with the shipped `examples/mappings`, each passing `check` with the values and names asserted;
//! the snake preset and its printed mapping giving today's dataset byte for byte; a printed mapping giving
//! the same dataset; `--jobs` not changing a byte; errors that name the topic and the type.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_array::{Array as _, RecordBatch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value;

use crate::common::{
    TWIST_FIELDS, check_passes, copy_dir, data_files, info, names, run, run_ok, scratch,
};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 paths")
}

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn convert(inputs: &[&Path], out: &Path, extra: &[&str]) -> Value {
    let mut args: Vec<&str> = vec!["convert", "--frame-provenance"];
    args.extend(inputs.iter().map(|p| s(p)));
    args.extend(["--out", s(out), "-q"]);
    args.extend_from_slice(extra);
    serde_json::from_slice(&run_ok(args).stdout).expect("convert prints JSON")
}

/// Every data file's rows, in dataset order.
fn data(root: &Path) -> RecordBatch {
    let mut batches = Vec::new();
    for f in data_files(root) {
        let r = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(f).unwrap())
            .unwrap()
            .build()
            .unwrap();
        batches.extend(r.map(Result::unwrap));
    }
    arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap()
}

fn vectors(batch: &RecordBatch, name: &str) -> Vec<Vec<f32>> {
    let list = batch.column_by_name(name).unwrap().as_fixed_size_list();
    (0..list.len())
        .map(|r| {
            list.value(r)
                .as_primitive::<Float32Type>()
                .values()
                .to_vec()
        })
        .collect()
}

fn png(batch: &RecordBatch, name: &str, row: usize) -> image::RgbImage {
    let s = batch.column_by_name(name).unwrap().as_struct();
    let bytes = s.column_by_name("bytes").unwrap().as_binary::<i32>();
    image::load_from_memory_with_format(bytes.value(row), image::ImageFormat::Png)
        .unwrap()
        .to_rgb8()
}

fn joints() -> Vec<String> {
    (1..=6).map(|j| format!("joint_{j}")).collect()
}

/// Every file of a dataset, relative path → bytes.
pub(crate) fn tree(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

pub(crate) fn assert_same_tree(
    a: &BTreeMap<String, Vec<u8>>,
    b: &BTreeMap<String, Vec<u8>>,
    what: &str,
) {
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{what}"
    );
    for (k, v) in a {
        assert!(*v == b[k], "{what}: {k} differs");
    }
}

#[test]
fn the_arm_bag_becomes_a_dataset_with_both_cameras_state_action_and_the_gripper_pose() {
    let dir = scratch();
    let out = dir.path().join("arm");
    let bag = repo("tests/fixtures/ros2/sensors/arm");
    let report = convert(
        &[&bag],
        &out,
        &["--mapping", s(&repo("examples/mappings/arm.toml"))],
    );
    check_passes(&out);
    // Grid every 100 ms from the first message (joint states at T0); the cameras' first frames come at 5 and
    // 6 ms, so frame 0 is lead-in; the last grid frame is 3.9 s (the last message is at 3.991 s).
    let c = &report["counts"];
    assert_eq!(c["frames_in"], 40, "{report}");
    assert_eq!(c["lead_in"], 1, "{report}");
    assert_eq!(c["emitted"], 39, "{report}");
    assert_eq!(c["no_state"], 0, "{report}");
    assert_eq!(report["episodes"], 1);
    let info = info(&out);
    assert_eq!(info["fps"], 10);
    for cam in ["observation.images.front", "observation.images.wrist"] {
        assert_eq!(info["features"][cam]["dtype"], "image");
        assert_eq!(
            info["features"][cam]["shape"],
            serde_json::json!([48, 64, 3])
        );
    }
    assert_eq!(names(&info, "observation.state"), joints());
    assert_eq!(names(&info, "action"), joints());
    assert_eq!(
        names(&info, "observation.gripper_pose"),
        [
            "translation.x",
            "translation.y",
            "translation.z",
            "rotation.x",
            "rotation.y",
            "rotation.z",
            "rotation.w"
        ]
    );
    let d = data(&out);
    assert_eq!(d.num_rows(), 39);
    let frame = d
        .column_by_name("frame_index")
        .unwrap()
        .as_primitive::<Int64Type>();
    let ts = d
        .column_by_name("timestamp")
        .unwrap()
        .as_primitive::<Float32Type>();
    let state = vectors(&d, "observation.state");
    let action = vectors(&d, "action");
    let gripper = vectors(&d, "observation.gripper_pose");
    for r in 0..39 {
        assert_eq!(frame.value(r), r as i64);
        assert_eq!(ts.value(r).to_bits(), ((r as f64 / 10.0) as f32).to_bits());
        // Row r is grid frame k = r + 1 at T0 + 100 ms·k: joint state message 10k (at that very time), the
        // leader's 10k − 1 (9 ms before), TF message 5k − 1 (18 ms before).
        let k = (r + 1) as f64;
        let want: Vec<f32> = (1..=6)
            .map(|j| (f64::from(j) * 0.1 + 10.0 * k * 0.001) as f32)
            .collect();
        assert_eq!(state[r], want, "row {r}");
        let want: Vec<f32> = (1..=6)
            .map(|j| (f64::from(j) * 0.1 + (10.0 * k - 1.0) * 0.001 + 0.05) as f32)
            .collect();
        assert_eq!(action[r], want, "row {r}");
        let m = 5.0 * k - 1.0;
        let yaw = 0.01 * m;
        let want = [
            (0.25 + 0.001 * m) as f32,
            (-0.1 + 0.0005 * m) as f32,
            0.05f32,
            0.0,
            0.0,
            (yaw / 2.0).sin() as f32,
            (yaw / 2.0).cos() as f32,
        ];
        assert_eq!(gripper[r], want, "row {r}");
    }
    // Cameras: the frame before the grid time (95 ms old, within the default tolerance of one period).
    for r in [0usize, 17, 38] {
        let f = r as u32; // camera frame k − 1 = r
        let front = png(&d, "observation.images.front", r);
        assert_eq!(front.dimensions(), (64, 48));
        for (x, y) in [(0u32, 0u32), (13, 7), (63, 47)] {
            let want = [
                ((4 * x + f) % 256) as u8,
                ((5 * y + 2 * f) % 256) as u8,
                ((x + y + 3 * f) % 256) as u8,
            ];
            assert_eq!(front.get_pixel(x, y).0, want, "front row {r} ({x}, {y})");
        }
        let wrist = png(&d, "observation.images.wrist", r);
        // (20, 12) is in block (2, 1).
        let want = [((32 * 2 + 8 * f) % 256) as i32, 40, 128];
        let got = wrist.get_pixel(20, 12).0;
        for ch in 0..3 {
            assert!(
                (i32::from(got[ch]) - want[ch]).abs() <= 4,
                "wrist row {r}: {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
#[allow(clippy::many_single_char_names)] // a, b: the odometry at the next frame and this one
fn the_mobile_bag_gets_its_action_from_the_odometry() {
    let dir = scratch();
    let out = dir.path().join("mobile");
    let bag = repo("tests/fixtures/ros2/sensors/mobile");
    let report = convert(
        &[&bag],
        &out,
        &["--mapping", s(&repo("examples/mappings/mobile.toml"))],
    );
    check_passes(&out);
    // Frames 1..=39 have every feature; the last has no next frame for the delta.
    let c = &report["counts"];
    assert_eq!(c["frames_in"], 40, "{report}");
    assert_eq!(c["no_future"], 1, "{report}");
    assert_eq!(c["emitted"], 38, "{report}");
    let info = info(&out);
    assert_eq!(names(&info, "observation.state"), ["x", "y", "z"]);
    assert_eq!(names(&info, "action"), ["x", "y", "z"]);
    assert_eq!(names(&info, "observation.velocity"), TWIST_FIELDS);
    let d = data(&out);
    assert_eq!(d.num_rows(), 38);
    let state = vectors(&d, "observation.state");
    let action = vectors(&d, "action");
    let velocity = vectors(&d, "observation.velocity");
    // Grid frame n at T0 + 100 ms·n is odometry message 5n.
    let odom = |n: f64| {
        [
            (0.01 * (5.0 * n)) as f32,
            (0.005 * (5.0 * n)) as f32,
            0.0f32,
        ]
    };
    for r in 0..38 {
        let n = (r + 1) as f64;
        assert_eq!(state[r], odom(n), "row {r}");
        let (a, b) = (odom(n + 1.0), odom(n));
        assert_eq!(
            action[r],
            vec![a[0] - b[0], a[1] - b[1], a[2] - b[2]],
            "row {r}"
        );
        assert_eq!(velocity[r], vec![0.5, 0.25, 0.0, 0.0, 0.0, 0.25], "row {r}");
    }
    // bgr8 is turned into RGB: the front camera's pattern.
    let img = png(&d, "observation.images.front", 4);
    assert_eq!(
        img.get_pixel(10, 20).0,
        [(40 + 4) as u8, (100 + 8) as u8, (30 + 12) as u8]
    );
}

fn generate(out: &Path) {
    run_ok([
        "generate",
        "--out",
        s(out),
        "--episodes",
        "3",
        "--frames-per-episode",
        "30",
        "--width",
        "32",
        "--height",
        "32",
        "--seed",
        "4",
        "-q",
    ]);
}

#[test]
fn the_snake_preset_and_its_printed_mapping_give_today_s_dataset_byte_for_byte() {
    let dir = scratch();
    let raw = dir.path().join("raw");
    generate(&raw);
    let out = dir.path().join("ds");
    let mut trees = Vec::new();
    let printed = dir.path().join("snake.toml");
    let text = run_ok([
        "convert",
        "--preset",
        "snake",
        "--print-mapping",
        "--horizons",
        "2",
    ])
    .stdout;
    std::fs::write(&printed, &text).unwrap();
    let text = String::from_utf8(text).unwrap();
    assert!(text.contains("preset = \"snake\""), "{text}");
    assert!(text.contains("[features.\"observation.image\"]"), "{text}");
    for extra in [
        vec!["--horizons", "2"],
        vec!["--preset", "snake", "--horizons", "2"],
        vec!["--mapping", s(&printed)],
    ] {
        convert(&[&raw], &out, &extra);
        trees.push(tree(&out));
        std::fs::remove_dir_all(&out).unwrap();
    }
    assert!(trees[0].contains_key("meta/info.json"));
    assert_same_tree(&trees[0], &trees[1], "--preset snake");
    assert_same_tree(&trees[0], &trees[2], "the printed snake mapping");
}

#[test]
fn a_printed_mapping_converts_to_the_same_dataset_whatever_the_jobs() {
    let dir = scratch();
    // Two recordings (the arm bag under two names) so that --jobs has something to share.
    let a = dir.path().join("arm_a");
    let b = dir.path().join("arm_b");
    copy_dir(&repo("tests/fixtures/ros2/sensors/arm"), &a);
    copy_dir(&repo("tests/fixtures/ros2/sensors/arm"), &b);
    let mapping = repo("examples/mappings/arm.toml");
    let printed = dir.path().join("printed.toml");
    let text = run_ok([
        "convert",
        "--mapping",
        s(&mapping),
        "--print-mapping",
        "--episode-gap",
        "0.5",
    ])
    .stdout;
    std::fs::write(&printed, &text).unwrap();
    let text = String::from_utf8(text).unwrap();
    assert!(text.contains("gap_s = 0.5"), "{text}");
    let out = dir.path().join("ds");
    let mut trees = Vec::new();
    for extra in [
        vec![
            "--mapping",
            s(&mapping),
            "--episode-gap",
            "0.5",
            "--jobs",
            "1",
        ],
        vec!["--mapping", s(&printed), "--jobs", "2"],
    ] {
        let report = convert(&[&a, &b], &out, &extra);
        assert_eq!(report["episodes"], 2, "{report}");
        check_passes(&out);
        trees.push(tree(&out));
        std::fs::remove_dir_all(&out).unwrap();
    }
    assert_same_tree(&trees[0], &trees[1], "printed mapping, --jobs 2");
}

#[test]
fn a_missing_topic_or_field_names_the_topic_and_its_type() {
    let dir = scratch();
    let bag = repo("tests/fixtures/ros2/sensors/arm");
    for (mapping, want) in [
        (
            "[features.\"observation.state\"]\ntopic = \"/joint_state\"\nfield = \"position\"\n",
            vec!["/joint_state", "/joint_states", "/leader/joint_states"],
        ),
        (
            "[features.\"observation.state\"]\ntopic = \"/joint_states\"\nfield = \"positon\"\n",
            vec!["/joint_states", "sensor_msgs/msg/JointState", "positon"],
        ),
        (
            "[features.\"observation.state\"]\ntopic = \"/tf\"\nfield = \"transforms\"\nnames = [\"a\"]\n",
            vec!["/tf", "tf2_msgs/msg/TFMessage", "name"],
        ),
    ] {
        let file = dir.path().join("m.toml");
        std::fs::write(&file, mapping).unwrap();
        let out = run([
            "convert",
            s(&bag),
            "--out",
            s(&dir.path().join("ds")),
            "--mapping",
            s(&file),
            "-q",
        ]);
        assert_eq!(out.status.code(), Some(1), "{mapping}");
        let err = String::from_utf8_lossy(&out.stderr);
        for w in want {
            assert!(err.contains(w), "{mapping}: {err} lacks {w}");
        }
        assert!(!dir.path().join("ds").exists());
    }
    // A bad key is a usage error naming the file, line and key.
    let file = dir.path().join("bad.toml");
    std::fs::write(
        &file,
        "fps = 10\n[features.\"action\"]\ntopic = \"/a\"\nfeild = \"x\"\n",
    )
    .unwrap();
    let out = run([
        "convert",
        s(&bag),
        "--out",
        s(&dir.path().join("ds")),
        "--mapping",
        s(&file),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:4") && err.contains("feild"), "{err}");
}

#[test]
fn fixed_length_episodes_horizons_and_a_minimum_length() {
    let dir = scratch();
    let out = dir.path().join("mobile");
    let bag = repo("tests/fixtures/ros2/sensors/mobile");
    let report = convert(
        &[&bag],
        &out,
        &[
            "--mapping",
            s(&repo("examples/mappings/mobile.toml")),
            "--episode-seconds",
            "1.5",
            "--horizons",
            "2",
            "--min-episode-seconds",
            "1",
        ],
    );
    check_passes(&out);
    // Episodes from 0, 1.5 and 3.0 s: 15, 15 and 10 grid frames, each with a lead-in frame (the camera comes
    // 5 ms after the odometry) and two frames at the end without a frame 2 ahead; the last (7 rows) is shorter
    // than 1 s (10 rows) and dropped.
    let c = &report["counts"];
    assert_eq!(c["frames_in"], 40, "{report}");
    assert_eq!(c["lead_in"], 3, "{report}");
    assert_eq!(c["no_future"], 6, "{report}");
    assert_eq!(c["short_episodes"], 1, "{report}");
    assert_eq!(c["short_frames"], 7, "{report}");
    assert_eq!(c["emitted"], 24, "{report}");
    assert_eq!(report["episodes"], 2);
    let info = info(&out);
    assert_eq!(names(&info, "target.observation.state.h2"), ["x", "y", "z"]);
    let d = data(&out);
    let uids = d.column_by_name("episode_uid").unwrap().as_string::<i32>();
    let state = vectors(&d, "observation.state");
    let target = vectors(&d, "target.observation.state.h2");
    let frame = d
        .column_by_name("frame_index")
        .unwrap()
        .as_primitive::<Int64Type>();
    let odom = |n: f64| {
        vec![
            (0.01 * (5.0 * n)) as f32,
            (0.005 * (5.0 * n)) as f32,
            0.0f32,
        ]
    };
    for r in 0..24 {
        // Episode e starts at 1.5 s · e; row i of it is grid frame i + 1.
        let start = match uids.value(r) {
            "mobile-e0000" => 0.0,
            "mobile-e0001" => 15.0,
            other => panic!("unexpected episode {other}"),
        };
        let n = start + frame.value(r) as f64 + 1.0;
        assert_eq!(state[r], odom(n), "row {r}");
        assert_eq!(target[r], odom(n + 2.0), "row {r}");
    }
}

#[test]
fn header_stamps_put_the_grid_on_the_sensors_clock() {
    let dir = scratch();
    let out = dir.path().join("arm");
    let mapping = dir.path().join("arm.toml");
    let text = std::fs::read_to_string(repo("examples/mappings/arm.toml")).unwrap();
    std::fs::write(&mapping, format!("time = \"header_stamp\"\n{text}")).unwrap();
    let report = convert(
        &[&repo("tests/fixtures/ros2/sensors/arm")],
        &out,
        &["--mapping", s(&mapping)],
    );
    check_passes(&out);
    assert_eq!(report["counts"]["lead_in"], 1, "{report}");
    let d = data(&out);
    // Stamps are log time minus each topic's lag: the wrist camera's first frame (6 − 40 ms) starts the grid
    // at T0 − 34 ms; grid frame 1 (T0 + 66 ms) takes joint state 6 (stamped T0 + 58 ms), the leader's 6
    // (T0 + 61 − 3 ms) and TF message 3 (T0 + 62 − 1 ms).
    let t0: i64 = 1_700_000_000_000_000_000;
    let t = d
        .column_by_name("sim_time_ns")
        .unwrap()
        .as_primitive::<Int64Type>();
    assert_eq!(t.value(0), t0 - 34_000_000 + 100_000_000);
    let state = vectors(&d, "observation.state");
    let want: Vec<f32> = (1..=6)
        .map(|j| (f64::from(j) * 0.1 + 6.0 * 0.001) as f32)
        .collect();
    assert_eq!(state[0], want);
    let action = vectors(&d, "action");
    let want: Vec<f32> = (1..=6)
        .map(|j| (f64::from(j) * 0.1 + 6.0 * 0.001 + 0.05) as f32)
        .collect();
    assert_eq!(action[0], want);
    assert_eq!(
        vectors(&d, "observation.gripper_pose")[0][0].to_bits(),
        ((0.25 + 0.001 * 3.0) as f32).to_bits()
    );
}

/// One table of a dataset's `meta/` as a batch.
fn meta_table(root: &Path, rel: &str) -> RecordBatch {
    let r = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(root.join(rel)).unwrap())
        .unwrap()
        .build()
        .unwrap();
    let batches: Vec<RecordBatch> = r.map(Result::unwrap).collect();
    arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap()
}

fn strings(batch: &RecordBatch, name: &str) -> Vec<String> {
    let c = batch.column_by_name(name).unwrap().as_string::<i32>();
    (0..c.len()).map(|r| c.value(r).to_owned()).collect()
}

#[test]
fn a_task_topic_gives_each_episode_its_task() {
    // tests/fixtures/ros2/sensors/tasks: three 2 s episodes 3 s apart, announced on /task as "pick the cube",
    // "place the cube", "pick the cube"; joint j of episode e at message i is j + 10 e + 0.01 i.
    let dir = scratch();
    let mapping = dir.path().join("tasks.toml");
    std::fs::write(
        &mapping,
        r#"fps = 10
task_topic = "/task"
[episodes]
gap_s = 1.0
[features."observation.state"]
topic = "/joint_states"
field = "position"
names = ["shoulder", "elbow", "wrist"]
[features."action"]
derive = "next"
of = "observation.state"
"#,
    )
    .unwrap();
    let out = dir.path().join("ds");
    let bag = repo("tests/fixtures/ros2/sensors/tasks");
    let report = convert(&[&bag], &out, &["--mapping", s(&mapping)]);
    assert_eq!(report["episodes"], 3, "{report:#}");
    check_passes(&out);
    let tasks = meta_table(&out, "meta/tasks.parquet");
    assert_eq!(
        tasks
            .column_by_name("task_index")
            .unwrap()
            .as_primitive::<Int64Type>()
            .values()
            .to_vec(),
        vec![0, 1]
    );
    let texts = strings(&tasks, "task");
    let mut sorted = texts.clone();
    sorted.sort();
    assert_eq!(sorted, ["pick the cube", "place the cube"]);
    assert_eq!(info(&out)["total_tasks"], 2);
    // Every frame's task is its episode's announcement (the episode from the state's first joint).
    let frames = data(&out);
    let state = vectors(&frames, "observation.state");
    let task_index = frames
        .column_by_name("task_index")
        .unwrap()
        .as_primitive::<Int64Type>();
    let episode_index = frames
        .column_by_name("episode_index")
        .unwrap()
        .as_primitive::<Int64Type>();
    let announced = ["pick the cube", "place the cube", "pick the cube"];
    let mut task_of_episode: BTreeMap<i64, String> = BTreeMap::new();
    for (r, s) in state.iter().enumerate() {
        let e = (s[0] / 10.0).floor() as usize;
        let got = &texts[task_index.value(r) as usize];
        assert_eq!(got, announced[e], "row {r}: state {s:?}");
        task_of_episode.insert(episode_index.value(r), got.clone());
    }
    assert_eq!(task_of_episode.len(), 3);
    // meta/episodes' `tasks` lists the same text for each episode.
    let episodes = meta_table(&out, "meta/episodes/chunk-000/file-000.parquet");
    let list = episodes.column_by_name("tasks").unwrap().as_list::<i32>();
    let index = episodes
        .column_by_name("episode_index")
        .unwrap()
        .as_primitive::<Int64Type>();
    for r in 0..episodes.num_rows() {
        let v = list.value(r);
        let v = v.as_string::<i32>();
        assert_eq!(v.len(), 1);
        assert_eq!(
            v.value(0),
            task_of_episode[&index.value(r)],
            "episode row {r}"
        );
    }
    // A merge with a second conversion of the bag (another name, one fixed task for every episode) numbers
    // the three texts afresh and keeps every frame's.
    let other_bag = dir.path().join("other");
    copy_dir(&bag, &other_bag);
    let other = dir.path().join("other-ds");
    convert(
        &[&other_bag],
        &other,
        &["--mapping", s(&mapping), "--task", "stack the cubes"],
    );
    let merged = dir.path().join("merged");
    run_ok(["merge", s(&out), s(&other), "--out", s(&merged), "-q"]);
    check_passes(&merged);
    assert_eq!(info(&merged)["total_tasks"], 3);
    let m = data(&merged);
    let mt = strings(&meta_table(&merged, "meta/tasks.parquet"), "task");
    let m_state = vectors(&m, "observation.state");
    let m_task = m
        .column_by_name("task_index")
        .unwrap()
        .as_primitive::<Int64Type>();
    let m_uid = strings(&m, "episode_uid");
    for (r, s) in m_state.iter().enumerate() {
        let want = if m_uid[r].starts_with("other") {
            "stack the cubes"
        } else {
            announced[(s[0] / 10.0).floor() as usize]
        };
        assert_eq!(
            mt[m_task.value(r) as usize],
            want,
            "merged row {r} ({})",
            m_uid[r]
        );
    }
}
