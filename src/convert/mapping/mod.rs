//! Convert, feature mapping (`convert --mapping FILE`): any robot's log → LeRobot features. A TOML file names
//! each feature (`observation.images.<name>` ← an image topic; `observation.state`, `action`, any
//! `observation.*` ← numeric fields of one or more topics, or derived from another feature), the fps, the
//! tolerances, the time source and how recordings are cut into episodes; `docs/mapping.md` lists every key.
//!
//! | file | stage |
//! |---|---|
//! | this | the TOML shape ([`Mapping`]), its checks, the snake preset, printing |
//! | [`plan`] | a checked mapping → streams (one per distinct source) and features in column order |
//! | [`extract`] | one file's channels → per-stream extractors (ROS field paths, protobuf/JSON flattening, images) |
//! | [`resample`] | time-ordered samples → episodes (gap, length, marker) → frames on the fps grid → derived
//! features and horizons (pure, no IO) |
//! | [`worker`] | one recording (a file, or a rosbag2 directory's files) → a temporary Parquet file, one row
//! group per episode, as [`super::worker`] writes it for our episodes |
//!
//! The snake preset (`--preset snake`, the default) is the mapping our own episodes have always been converted
//! by; it resolves to the existing converter (`convert::worker`), so its datasets stay byte for byte what they
//! were. `--print-mapping` prints it as the equivalent mapping (with `preset = "snake"`, which a mapping file
//! may carry to ask for that converter).

pub(crate) mod extract;
pub mod plan;
pub(crate) mod resample;
pub mod worker;
mod write;

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::topics::{CameraTopic, TopicMap};
use crate::layout::columns as cols;

/// Where a message's time comes from (`time`): the MCAP record's log time, or the message's `header.stamp`
/// (ROS messages with a `std_msgs/Header`; TF: each transform's own; others keep their log time).
pub use super::topics::TimeSource;

/// How a derived feature follows its source feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Derive {
    /// The source feature at the next frame.
    Next,
    /// The next frame's value minus this frame's.
    Delta,
}

/// One numeric source: a topic, a field path in its messages and an optional selection.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    pub topic: String,
    /// A dotted path (`position`, `pose.pose.position`, `twist.twist.linear.x`); a message gives every numeric
    /// field below it. Absent: the whole message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// Select and order the elements of an array field by the message's `name` array (`sensor_msgs/JointState`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub names: Option<Vec<String>>,
    /// TF (`tf2_msgs/TFMessage`, `foxglove.FrameTransforms`): the transform whose `child_frame_id` is this;
    /// `field` is then a path inside that transform (`transform.translation`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub child_frame: Option<String>,
}

/// One feature of the mapping (`[features."name"]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topic: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub names: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub child_frame: Option<String>,
    /// Several sources concatenated, in order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sources: Option<Vec<Source>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub derive: Option<Derive>,
    /// The feature a derived feature follows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub of: Option<String>,
    /// Images: resize every frame to `[width, height]` pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resize: Option<[u32; 2]>,
    /// How old a message may be at a grid time and still be used; default: the top-level `tolerance_ms`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance_ms: Option<f64>,
    /// Numeric: interpolate linearly between the messages before and after the grid time (each within the
    /// tolerance), else take the latest within the tolerance.
    #[serde(default, skip_serializing_if = "is_false")]
    pub interpolate: bool,
    /// This feature's time source; default: the top-level `time`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<TimeSource>,
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_false(b: &bool) -> bool {
    !*b
}

/// How recordings are cut into episodes (`[episodes]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodesSpec {
    /// Cut where no message (of a mapped topic) arrives for longer than this many seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gap_s: Option<f64>,
    /// Cut every this many seconds from an episode's start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
    /// A new episode starts at each message on this topic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker_topic: Option<String>,
    /// Episodes shorter than this many seconds (of written frames) are dropped and counted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_seconds: Option<f64>,
}

impl EpisodesSpec {
    fn is_empty(&self) -> bool {
        *self == EpisodesSpec::default()
    }
}

/// Future targets of a numeric feature (`[horizons]`): `target.<of>.h{k}` for each `k` in `frames`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HorizonsSpec {
    pub of: String,
    pub frames: Vec<u32>,
}

/// The mapping file: the contract users and scripts write (`docs/mapping.md`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// `"snake"`: our own episodes, converted by the snake converter (the features must be the preset's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// A `std_msgs/String` (or any message with a string `data` field) topic: an episode's task is the text of
    /// its latest message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_topic: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<TimeSource>,
    /// Default tolerance of every stream; default: one frame period.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance_ms: Option<f64>,
    #[serde(default, skip_serializing_if = "EpisodesSpec::is_empty")]
    pub episodes: EpisodesSpec,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizons: Option<HorizonsSpec>,
    /// Features by name; columns are written images first, then the numeric features, each in name order.
    #[serde(default)]
    pub features: BTreeMap<String, FeatureSpec>,
}

/// The name of the snake preset.
pub(crate) const SNAKE_PRESET: &str = "snake";
/// The feature whose x, y the snake preset's horizons (`target.head_position.h{k}`) follow.
pub const SNAKE_HORIZONS_OF: &str = cols::HEAD_POSE;
/// The task of a mapping that names none.
pub const DEFAULT_MAPPED_TASK: &str = "unspecified";

/// A mapping that cannot be used: the file (when there is one), the line and the key, and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}{}: {key}: {what}", .line.map_or_else(String::new, |l| format!(":{l}")))]
pub struct MappingError {
    pub file: String,
    pub line: Option<usize>,
    pub key: String,
    pub what: String,
}

/// The prefix of image features.
pub(crate) const IMAGES_PREFIX: &str = "observation.images.";

impl Mapping {
    /// Parses and checks a mapping file's text; errors name `file`, the line and the key.
    pub fn parse(file: &Path, text: &str) -> Result<Mapping, MappingError> {
        let name = file.display().to_string();
        let mapping: Mapping = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            MappingError {
                file: name.clone(),
                line,
                key: "(parse)".into(),
                what: e.message().trim().to_owned(),
            }
        })?;
        mapping.check().map_err(|(key, what)| MappingError {
            file: name,
            line: line_of(text, &key),
            key,
            what,
        })?;
        Ok(mapping)
    }

    /// The mapping as TOML (what `--print-mapping` prints; [`Mapping::parse`] reads it back to an equal one).
    #[must_use]
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("invariant: a mapping renders as TOML")
    }

    /// Whether this is the snake preset (converted by the snake converter).
    #[must_use]
    pub fn is_snake(&self) -> bool {
        self.preset.as_deref() == Some(SNAKE_PRESET)
    }

    /// The snake preset for the topics `topics` (ours: [`TopicMap::snakefarm`]): the features the snake
    /// converter writes, as a mapping.
    #[must_use]
    pub fn snake(topics: &TopicMap) -> Mapping {
        let one = |topic: &str| FeatureSpec {
            topic: Some(topic.to_owned()),
            ..FeatureSpec::default()
        };
        let mut features = BTreeMap::new();
        if topics.cameras.is_empty() {
            features.insert(cols::IMAGE.to_owned(), one(&topics.image));
        }
        // Several cameras: one `observation.images.<name>` each, in place of `observation.image`.
        for c in &topics.cameras {
            features.insert(cols::camera_column(&c.name), one(&c.topic));
        }
        let pose = FeatureSpec {
            child_frame: topics.pose_child_frame.clone(),
            ..one(&topics.pose)
        };
        let mut state = vec![Source {
            topic: topics.pose.clone(),
            child_frame: topics.pose_child_frame.clone(),
            ..Source::default()
        }];
        let joint_names = (!topics.joint_names.is_empty()).then(|| topics.joint_names.clone());
        if let Some(j) = &topics.joint_states {
            state.push(Source {
                topic: j.clone(),
                names: joint_names.clone(),
                ..Source::default()
            });
            features.insert(
                cols::JOINT_POSITIONS.to_owned(),
                FeatureSpec {
                    names: joint_names,
                    ..one(j)
                },
            );
        }
        features.insert(
            cols::STATE.to_owned(),
            FeatureSpec {
                sources: Some(state),
                ..FeatureSpec::default()
            },
        );
        features.insert(cols::HEAD_POSE.to_owned(), pose);
        if let Some(l) = &topics.link_poses {
            features.insert(cols::LINK_POSES.to_owned(), one(l));
        }
        if let Some(c) = &topics.command {
            features.insert(cols::ACTION.to_owned(), one(c));
        }
        for n in &topics.numeric {
            features.insert(cols::numeric_column(n), one(n));
        }
        Mapping {
            preset: Some(SNAKE_PRESET.to_owned()),
            features,
            ..Mapping::default()
        }
    }

    /// The topics of a snake-preset mapping (the inverse of [`Mapping::snake`]); `None` when its features are
    /// not the preset's. Without `observation.image`, the `observation.images.<name>` features are the
    /// cameras of a run with several, in name order; the frames are put on the grid of the one on
    /// `/camera/image` (`generate`'s overhead camera), else of the first.
    #[must_use]
    pub fn snake_topics(&self) -> Option<TopicMap> {
        let topic = |name: &str| self.features.get(name).and_then(|f| f.topic.clone());
        let pose = self.features.get(cols::HEAD_POSE)?;
        let cameras = if self.features.contains_key(cols::IMAGE) {
            Vec::new()
        } else {
            self.features
                .iter()
                .filter_map(|(name, f)| {
                    let camera = name.strip_prefix(cols::IMAGES_PREFIX)?;
                    Some(f.topic.clone().map(|topic| CameraTopic {
                        name: camera.to_owned(),
                        topic,
                    }))
                })
                .collect::<Option<Vec<CameraTopic>>>()?
        };
        let image = if cameras.is_empty() {
            topic(cols::IMAGE)?
        } else {
            let grid = TopicMap::snakefarm().image;
            cameras
                .iter()
                .find(|c| c.topic == grid)
                .unwrap_or(&cameras[0])
                .topic
                .clone()
        };
        let is_camera = |name: &str| {
            !cameras.is_empty()
                && name
                    .strip_prefix(cols::IMAGES_PREFIX)
                    .is_some_and(|n| cameras.iter().any(|c| c.name == n))
        };
        let reserved = [
            cols::IMAGE,
            cols::STATE,
            cols::HEAD_POSE,
            cols::JOINT_POSITIONS,
            cols::LINK_POSES,
            cols::ACTION,
        ];
        let numeric = self
            .features
            .iter()
            .filter(|(name, _)| !reserved.contains(&name.as_str()) && !is_camera(name))
            .map(|(_, f)| f.topic.clone())
            .collect::<Option<Vec<String>>>()?;
        let topics = TopicMap {
            image,
            pose: pose.topic.clone()?,
            pose_child_frame: pose.child_frame.clone(),
            link_poses: topic(cols::LINK_POSES),
            joint_states: topic(cols::JOINT_POSITIONS),
            joint_names: self
                .features
                .get(cols::JOINT_POSITIONS)
                .and_then(|f| f.names.clone())
                .unwrap_or_default(),
            command: topic(cols::ACTION),
            numeric,
            cameras,
        };
        // Same features as the preset of those topics, in every key (numeric topics in name order).
        (Mapping::snake(&topics).features == self.features).then_some(topics)
    }

    /// Checks the mapping's shape: `Err((key, what))`.
    pub fn check(&self) -> Result<(), (String, String)> {
        let err = |key: &str, what: &str| Err((key.to_owned(), what.to_owned()));
        if self.fps == Some(0) {
            return err("fps", "must be at least 1");
        }
        if self.task.is_some() && self.task_topic.is_some() {
            return err("task_topic", "give task or task_topic, not both");
        }
        check_ms("tolerance_ms", self.tolerance_ms)?;
        let e = &self.episodes;
        for (key, v) in [("episodes.gap_s", e.gap_s), ("episodes.seconds", e.seconds)] {
            if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
                return err(key, "must be a positive number of seconds");
            }
        }
        if e.min_seconds.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
            return err("episodes.min_seconds", "must be a number of seconds ≥ 0");
        }
        if let Some(p) = &self.preset {
            if p != SNAKE_PRESET {
                return err("preset", &format!("unknown preset {p:?} (known: snake)"));
            }
            if self.snake_topics().is_none() {
                return err(
                    "preset",
                    "a mapping with preset = \"snake\" is converted by the snake converter, so its features \
                     must be the preset's (see `convert --preset snake --print-mapping`); remove `preset` to \
                     convert these features generally",
                );
            }
            let unsupported = [
                ("task_topic", self.task_topic.is_some()),
                ("episodes.gap_s", e.gap_s.is_some()),
                ("episodes.marker_topic", e.marker_topic.is_some()),
                ("episodes.min_seconds", e.min_seconds.is_some()),
                (
                    "horizons.of",
                    self.horizons
                        .as_ref()
                        .is_some_and(|h| h.of != cols::HEAD_POSE),
                ),
            ];
            if let Some((key, _)) = unsupported.iter().find(|(_, set)| *set) {
                return err(
                    key,
                    "the snake preset's converter does not take this key (its horizons are of \
                     observation.head_pose's x, y; its time is the top-level `time`); remove `preset` to \
                     convert generally",
                );
            }
            return Ok(());
        }
        if self.features.is_empty() {
            return err("features", "the mapping names no feature");
        }
        for (name, f) in &self.features {
            check_feature(self, name, f)?;
        }
        if let Some(h) = &self.horizons {
            match self.features.get(&h.of) {
                Some(f) if !h.of.starts_with(IMAGES_PREFIX) && f.derive.is_none() => {}
                _ => {
                    return err(
                        "horizons.of",
                        &format!("{:?} is not a numeric feature of the mapping", h.of),
                    );
                }
            }
            if h.frames.is_empty() || h.frames.contains(&0) {
                return err("horizons.frames", "give horizons of at least one frame");
            }
        }
        Ok(())
    }
}

fn check_ms(key: &str, v: Option<f64>) -> Result<(), (String, String)> {
    if v.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
        return Err((
            key.to_owned(),
            "must be a number of milliseconds ≥ 0".to_owned(),
        ));
    }
    Ok(())
}

/// The columns every dataset has: no feature may take their names.
const RESERVED: [&str; 7] = [
    cols::TIMESTAMP,
    cols::FRAME_INDEX,
    cols::EPISODE_INDEX,
    cols::INDEX,
    cols::TASK_INDEX,
    cols::EPISODE_UID,
    cols::SIM_TIME_NS,
];

fn check_feature(m: &Mapping, name: &str, f: &FeatureSpec) -> Result<(), (String, String)> {
    let key = |k: &str| {
        if k.is_empty() {
            format!("features.\"{name}\"")
        } else {
            format!("features.\"{name}\".{k}")
        }
    };
    let fail = |k: &str, what: String| Err((key(k), what));
    check_ms(&key("tolerance_ms"), f.tolerance_ms)?;
    if RESERVED.contains(&name) {
        return fail("", format!("{name} is a column every dataset has already"));
    }
    if let Some(image) = name.strip_prefix(IMAGES_PREFIX) {
        if image.is_empty() {
            return fail(
                "",
                "an image feature needs a name after observation.images.".into(),
            );
        }
        if f.topic.is_none() {
            return fail("topic", "an image feature needs the image topic".into());
        }
        for (k, set) in [
            ("field", f.field.is_some()),
            ("names", f.names.is_some()),
            ("child_frame", f.child_frame.is_some()),
            ("sources", f.sources.is_some()),
            ("derive", f.derive.is_some()),
            ("of", f.of.is_some()),
            ("interpolate", f.interpolate),
        ] {
            if set {
                return fail(k, "is not a key of an image feature".into());
            }
        }
        if f.resize.is_some_and(|[w, h]| w == 0 || h == 0) {
            return fail("resize", "width and height must be at least 1".into());
        }
        return Ok(());
    }
    if !(name == cols::ACTION || name.starts_with("action.") || name.starts_with("observation."))
        || name == cols::IMAGE
    {
        return fail(
            "",
            format!(
                "{name:?} is neither an image (observation.images.<name>) nor a numeric feature (action, \
                 observation.<name>)"
            ),
        );
    }
    if f.resize.is_some() {
        return fail("resize", "only image features are resized".into());
    }
    let ways = [f.topic.is_some(), f.sources.is_some(), f.derive.is_some()];
    if ways.iter().filter(|w| **w).count() != 1 {
        return fail(
            "",
            "give exactly one of topic (with field, names), sources = [...], or derive with of"
                .into(),
        );
    }
    if f.topic.is_none() {
        for (k, set) in [
            ("field", f.field.is_some()),
            ("names", f.names.is_some()),
            ("child_frame", f.child_frame.is_some()),
        ] {
            if set {
                return fail(k, "goes with topic (or inside sources = [...])".into());
            }
        }
    }
    if f.sources.as_ref().is_some_and(Vec::is_empty) {
        return fail("sources", "is empty".into());
    }
    for names in f
        .names
        .iter()
        .chain(f.sources.iter().flatten().filter_map(|s| s.names.as_ref()))
    {
        if names.is_empty() {
            return fail("names", "is empty".into());
        }
    }
    match (f.derive, &f.of) {
        (Some(_), None) => {
            return fail(
                "of",
                "a derived feature names the feature it follows".into(),
            );
        }
        (None, Some(_)) => return fail("of", "goes with derive".into()),
        (Some(_), Some(of)) => {
            let ok = m
                .features
                .get(of)
                .is_some_and(|o| o.derive.is_none() && !of.starts_with(IMAGES_PREFIX));
            if !ok {
                return fail(
                    "of",
                    format!("{of:?} is not a numeric, not derived feature of the mapping"),
                );
            }
            if f.interpolate || f.time.is_some() || f.tolerance_ms.is_some() {
                return fail(
                    "derive",
                    "a derived feature takes its times from the one it follows".into(),
                );
            }
        }
        (None, None) => {}
    }
    Ok(())
}

/// The line of `text` where `key` (`features."x".topic`, `episodes.gap_s`, `fps`) is set, as far as a plain
/// search finds it.
fn line_of(text: &str, key: &str) -> Option<usize> {
    let line_starting = |pred: &dyn Fn(&str) -> bool| {
        text.lines()
            .position(|l| pred(l.trim_start()))
            .map(|i| i + 1)
    };
    let field_line = |table: &str, field: &str| -> Option<usize> {
        // `[features."action"]` and `[features.action]` (as printed) are the same table.
        let bare = |t: &str| t.replace([' ', '"'], "");
        let start = line_starting(&|l| {
            l.starts_with('[') && bare(l).trim_matches(['[', ']']) == bare(table)
        })?;
        let after = text
            .lines()
            .skip(start)
            .take_while(|l| !l.trim_start().starts_with('['))
            .position(|l| {
                let l = l.trim_start();
                field.is_empty()
                    || l.strip_prefix(field)
                        .is_some_and(|r| r.trim_start().starts_with('='))
            });
        Some(after.map_or(start, |a| {
            if field.is_empty() {
                start
            } else {
                start + a + 1
            }
        }))
    };
    if let Some(rest) = key.strip_prefix("features.\"") {
        let (feature, field) = rest
            .split_once("\".")
            .or_else(|| rest.strip_suffix('"').map(|f| (f, "")))?;
        return field_line(&format!("features.\"{feature}\""), field);
    }
    if let Some((table, field)) = key.split_once('.') {
        return field_line(table, field);
    }
    line_starting(&|l| {
        l.strip_prefix(key)
            .is_some_and(|r| r.trim_start().starts_with('='))
    })
}

#[cfg(test)]
mod tests;
