use std::path::Path;

use super::plan::{FeatureKind, Plan, StreamWhat};
use super::*;

const CONTRACT: &str = r#"fps = 10
task = "pick the cube"
[episodes]
gap_s = 1.0
[features."observation.images.front"]
topic = "/camera/image_raw"
[features."observation.state"]
topic = "/joint_states"
field = "position"
names = ["joint1", "joint2", "joint3"]
[features."action"]
derive = "next"
of = "observation.state"
"#;

fn parse(text: &str) -> Result<Mapping, MappingError> {
    Mapping::parse(Path::new("arm.toml"), text)
}

#[test]
fn the_issue_s_example_parses_and_plans() {
    let m = parse(CONTRACT).unwrap();
    assert_eq!(m.fps, Some(10));
    assert_eq!(m.episodes.gap_s, Some(1.0));
    let p = Plan::new(&m);
    assert_eq!(p.fps, 10);
    assert_eq!(p.rules.period_ns, 100_000_000);
    assert_eq!(p.rules.gap_ns, Some(1_000_000_000));
    assert_eq!(p.streams.len(), 2);
    assert_eq!(
        p.streams[0].what,
        StreamWhat::Image {
            topic: "/camera/image_raw".into(),
            resize: None
        }
    );
    // The default tolerance is one frame period.
    assert_eq!(p.streams[1].tolerance_ns, 100_000_000);
    let names: Vec<&str> = p.vectors.iter().map(|v| v.name.as_str()).collect();
    // Read vectors first, then derived ones.
    assert_eq!(names, vec!["observation.state", "action"]);
    assert_eq!(p.vectors[1].kind, FeatureKind::Derived(Derive::Next, 0));
    assert_eq!(p.read_vectors, 1);
}

#[test]
fn printing_reads_back_to_the_same_mapping() {
    let m = parse(CONTRACT).unwrap();
    let text = m.to_toml();
    assert_eq!(parse(&text).unwrap(), m);
    let snake = Mapping::snake(&TopicMap::snakefarm());
    let text = snake.to_toml();
    let back = parse(&text).unwrap();
    assert_eq!(back, snake);
    assert_eq!(back.snake_topics(), Some(TopicMap::snakefarm()));
    assert!(text.contains("preset = \"snake\""), "{text}");
}

#[test]
fn a_syntax_error_names_the_file_and_line() {
    let e = parse("fps = 10\n[features.\"action\"\ntopic = \"/a\"\n").unwrap_err();
    assert_eq!(e.file, "arm.toml");
    assert_eq!(e.line, Some(2));
    assert!(e.to_string().starts_with("arm.toml:2: "), "{e}");
}

#[test]
fn an_unknown_key_names_the_file_the_line_and_the_key() {
    let text = CONTRACT.replace("field = \"position\"", "feild = \"position\"");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.line, Some(9), "{e}");
    assert!(e.what.contains("unknown field `feild`"), "{e}");
    let e = parse("fps = 10\nfsp = 3\n[features.\"action\"]\ntopic = \"/a\"\n").unwrap_err();
    assert_eq!(e.line, Some(2), "{e}");
    assert!(e.what.contains("`fsp`"), "{e}");
}

#[test]
fn a_bad_value_names_its_key_and_line() {
    let cases = [
        (
            CONTRACT.replace("of = \"observation.state\"", "of = \"observation.stat\""),
            "features.\"action\".of",
            13,
        ),
        (
            CONTRACT.replace("gap_s = 1.0", "gap_s = -1.0"),
            "episodes.gap_s",
            4,
        ),
        (CONTRACT.replace("fps = 10", "fps = 0"), "fps", 1),
        (
            CONTRACT.replace(
                "topic = \"/camera/image_raw\"",
                "topic = \"/camera/image_raw\"\nfield = \"data\"",
            ),
            "features.\"observation.images.front\".field",
            7,
        ),
        (
            CONTRACT.replace(
                "task = \"pick the cube\"",
                "task = \"x\"\ntask_topic = \"/task\"",
            ),
            "task_topic",
            3,
        ),
        (
            CONTRACT.replace("derive = \"next\"", "derive = \"next\"\ntopic = \"/cmd\""),
            "features.\"action\"",
            11,
        ),
    ];
    for (text, key, line) in cases {
        let e = parse(&text).unwrap_err();
        assert_eq!(e.key, key, "{e}");
        assert_eq!(e.line, Some(line), "{e}");
        assert!(
            e.to_string()
                .starts_with(&format!("arm.toml:{line}: {key}")),
            "{e}"
        );
    }
    let e = parse(&CONTRACT.replace("derive = \"next\"", "derive = \"later\"")).unwrap_err();
    assert_eq!(e.line, Some(12), "{e}");
    assert!(e.what.contains("later"), "{e}");
    // A printed mapping writes bare keys: `[features.action]`.
    let e = parse("fps = 10\n[features.action]\nderive = \"next\"\nof = \"observation.x\"\n")
        .unwrap_err();
    assert_eq!(
        (e.key.as_str(), e.line),
        ("features.\"action\".of", Some(4)),
        "{e}"
    );
    let e = parse("[features.\"timestamp\"]\ntopic = \"/a\"\n").unwrap_err();
    assert!(e.what.contains("every dataset has"), "{e}");
    let e = parse("[features.\"speed\"]\ntopic = \"/a\"\n").unwrap_err();
    assert!(e.what.contains("neither an image"), "{e}");
}

#[test]
fn a_snake_preset_of_several_cameras_prints_and_reads_back_its_cameras() {
    use crate::convert::topics::CameraTopic;
    let camera = |name: &str, topic: &str| CameraTopic {
        name: name.into(),
        topic: topic.into(),
    };
    // As `convert` detects them on a `generate --cameras overhead,head` run: in name order.
    let topics = TopicMap {
        cameras: vec![
            camera("head", "/camera/head/image"),
            camera("overhead", "/camera/image"),
        ],
        numeric: vec!["/imu".into()],
        ..TopicMap::snakefarm()
    };
    let m = Mapping::snake(&topics);
    let images: Vec<(&str, Option<&str>)> = m
        .features
        .iter()
        .filter(|(name, _)| name.starts_with("observation.image"))
        .map(|(name, f)| (name.as_str(), f.topic.as_deref()))
        .collect();
    assert_eq!(
        images,
        [
            ("observation.images.head", Some("/camera/head/image")),
            ("observation.images.overhead", Some("/camera/image")),
        ]
    );
    let back = parse(&m.to_toml()).unwrap();
    assert_eq!(back.snake_topics(), Some(topics.clone()));
    // The grid is the camera on /camera/image, wherever it sorts.
    let other = TopicMap {
        image: "/camera/a".into(),
        cameras: vec![camera("a", "/camera/a"), camera("b", "/camera/b")],
        ..TopicMap::snakefarm()
    };
    assert_eq!(
        parse(&Mapping::snake(&other).to_toml())
            .unwrap()
            .snake_topics(),
        Some(other)
    );
    // With `observation.image` there are no cameras: an `observation.images.*` feature is then a numeric
    // topic's, and a camera without a topic is not the preset's.
    let mut m = Mapping::snake(&topics);
    m.features.get_mut("observation.images.head").unwrap().topic = None;
    assert_eq!(m.snake_topics(), None);
}

#[test]
fn a_snake_preset_must_keep_the_preset_s_features() {
    let mut m = Mapping::snake(&TopicMap::snakefarm());
    m.features.get_mut(cols::STATE).unwrap().sources = Some(vec![Source {
        topic: "/snake/head_pose".into(),
        ..Source::default()
    }]);
    let e = parse(&m.to_toml()).unwrap_err();
    assert_eq!(e.key, "preset");
    assert_eq!(e.line, Some(1), "{e}");
    // Without link poses it is the preset of topics without link poses.
    let mut m = Mapping::snake(&TopicMap::snakefarm());
    m.features.remove(cols::LINK_POSES);
    let topics = TopicMap {
        link_poses: None,
        ..TopicMap::snakefarm()
    };
    assert_eq!(parse(&m.to_toml()).unwrap().snake_topics(), Some(topics));
    let mut m = Mapping::snake(&TopicMap::snakefarm());
    m.episodes.gap_s = Some(2.0);
    assert_eq!(m.check().unwrap_err().0, "episodes.gap_s");
}

#[test]
fn sources_tolerances_interpolation_and_horizons_plan_their_streams() {
    let text = r#"fps = 20
tolerance_ms = 30
time = "header_stamp"
[horizons]
of = "observation.state"
frames = [5, 1, 5]
[features."observation.state"]
sources = [{ topic = "/joint_states", field = "position", names = ["a", "b"] }, { topic = "/tf", child_frame = "gripper", field = "transform.translation" }]
interpolate = true
[features."observation.velocity"]
topic = "/joint_states"
field = "velocity"
tolerance_ms = 5
time = "log_time"
[features."action"]
derive = "delta"
of = "observation.state"
"#;
    let p = Plan::new(&parse(text).unwrap());
    assert_eq!(p.streams.len(), 3);
    assert!(
        p.streams[..2]
            .iter()
            .all(|s| s.interpolate && s.tolerance_ns == 30_000_000)
    );
    assert!(
        p.streams[..2]
            .iter()
            .all(|s| s.time == TimeSource::HeaderStamp)
    );
    assert_eq!(p.streams[2].tolerance_ns, 5_000_000);
    assert_eq!(p.streams[2].time, TimeSource::LogTime);
    let names: Vec<&str> = p.vectors.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(
        names,
        vec![
            "observation.state",
            "observation.velocity",
            "action",
            "target.observation.state.h1",
            "target.observation.state.h5"
        ]
    );
    assert_eq!(p.vectors[0].kind, FeatureKind::Vector(vec![0, 1]));
    assert_eq!(
        p.derived(),
        vec![
            super::resample::Derived::Delta(0),
            super::resample::Derived::Ahead(0, 1),
            super::resample::Derived::Ahead(0, 5)
        ]
    );
    assert_eq!(p.features_of_stream(1), vec!["observation.state"]);
}
