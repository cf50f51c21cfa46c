//! Convert, topics: which topics of a recording feed which columns (`--topics`, the snake converter's
//! [`TopicMap`]) and which clock their messages are timed by ([`TimeSource`]). Both [`super::config`] (which
//! holds them) and [`super::mapping`] (whose snake preset is built from a `TopicMap`) read them from here.

use serde::{Deserialize, Serialize};

use crate::layout::columns as cols;
use crate::schema::Topic;

/// Which topics feed which columns.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicMap {
    /// Camera frames (RawImage or CompressedImage).
    pub image: String,
    /// The head pose (PoseInFrame, PosesInFrame's first pose, or FrameTransform(s)).
    pub pose: String,
    /// For FrameTransform(s) pose topics: the child frame to follow (any when absent).
    #[serde(default)]
    pub pose_child_frame: Option<String>,
    /// Every link's pose (PosesInFrame) → `observation.link_poses`.
    #[serde(default)]
    pub link_poses: Option<String>,
    /// Joint angles (JointStates, or ROS `sensor_msgs/JointState`) → `observation.joint_positions` and the
    /// tail of `observation.state`.
    #[serde(default)]
    pub joint_states: Option<String>,
    /// With a `sensor_msgs/JointState` topic: the joints to take, in this order, by the message's `name`
    /// (every joint in message order when empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub joint_names: Vec<String>,
    /// The gait command (snakefarm.GaitCommand) → `action`.
    #[serde(default)]
    pub command: Option<String>,
    /// Numeric topics (any protobuf message, or JSON): every numeric field → `observation.<topic>` (see
    /// [`cols::numeric_column`]), in this order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub numeric: Vec<String>,
    /// Several cameras: every camera's name and topic, in column order, each becoming
    /// `observation.images.<name>` (the one whose topic is `image` puts the frames on the grid; the others are
    /// joined to it as state streams are). Empty: the one camera `image`, as `observation.image`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<CameraTopic>,
}

/// One camera of a run with several (`[[cameras]]` in `snakefarm generate`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTopic {
    /// The camera's name: its column is `observation.images.<name>`.
    pub name: String,
    pub topic: String,
}

/// Why the numeric topics of a [`TopicMap`] cannot be used (a usage error).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NumericTopicError {
    #[error("numeric topic {topic:?} gives no column name")]
    Empty { topic: String },
    #[error("numeric topics {first:?} and {second:?} both give the column {column}")]
    Duplicate {
        first: String,
        second: String,
        column: String,
    },
    #[error(
        "numeric topic {topic:?} gives the column {column}, which the converter writes already"
    )]
    Reserved { topic: String, column: String },
}

impl TopicMap {
    /// The topics of our own episodes.
    #[must_use]
    pub fn snakefarm() -> TopicMap {
        TopicMap {
            image: Topic::Camera.name().to_owned(),
            pose: Topic::HeadPose.name().to_owned(),
            pose_child_frame: None,
            link_poses: Some(Topic::LinkPoses.name().to_owned()),
            joint_states: Some(Topic::JointStates.name().to_owned()),
            joint_names: Vec::new(),
            command: Some(Topic::Command.name().to_owned()),
            numeric: Vec::new(),
            cameras: Vec::new(),
        }
    }

    /// The cameras other than `image` (the views joined to its frames), in column order.
    pub fn views(&self) -> impl Iterator<Item = &CameraTopic> {
        self.cameras.iter().filter(|c| c.topic != self.image)
    }

    /// Checks the camera list: names of lower-case letters, digits and `_`, each once, and one camera on the
    /// `image` topic.
    pub fn check_cameras(&self) -> Result<(), String> {
        if self.cameras.is_empty() {
            return Ok(());
        }
        for (i, c) in self.cameras.iter().enumerate() {
            let ok = !c.name.is_empty()
                && c.name
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
            if !ok {
                return Err(format!(
                    "camera name {:?}: lower-case letters, digits and _ only",
                    c.name
                ));
            }
            if self.cameras[..i]
                .iter()
                .any(|d| d.name == c.name || d.topic == c.topic)
            {
                return Err(format!("camera {:?} ({}) is listed twice", c.name, c.topic));
            }
        }
        if !self.cameras.iter().any(|c| c.topic == self.image) {
            return Err(format!(
                "no camera of the list is on the image topic {}",
                self.image
            ));
        }
        Ok(())
    }

    /// Checks that every numeric topic gives its own column, distinct from the columns the converter writes.
    pub fn check_numeric(&self) -> Result<(), NumericTopicError> {
        const RESERVED: [&str; 5] = [
            cols::IMAGE,
            cols::STATE,
            cols::HEAD_POSE,
            cols::JOINT_POSITIONS,
            cols::LINK_POSES,
        ];
        let mut seen: Vec<(&str, String)> = Vec::new();
        for topic in &self.numeric {
            let column = cols::numeric_column(topic);
            if column.len() <= "observation.".len() || column.ends_with('.') {
                return Err(NumericTopicError::Empty {
                    topic: topic.clone(),
                });
            }
            if RESERVED.contains(&column.as_str()) {
                return Err(NumericTopicError::Reserved {
                    topic: topic.clone(),
                    column,
                });
            }
            if let Some((first, _)) = seen.iter().find(|(_, c)| *c == column) {
                return Err(NumericTopicError::Duplicate {
                    first: (*first).to_owned(),
                    second: topic.clone(),
                    column,
                });
            }
            seen.push((topic, column));
        }
        Ok(())
    }
}

/// Which clock a message's time is read from (the values of `--time-source`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeSource {
    /// The MCAP record's `log_time` (when the recorder received the message).
    #[default]
    LogTime,
    /// The ROS message's `header.stamp` (when the sensor took it); messages without a header (protobuf,
    /// JSON, ROS types like `geometry_msgs/Twist`) keep their `log_time`.
    HeaderStamp,
}

impl TimeSource {
    /// The value's name, as `--time-source` and the config files spell it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            TimeSource::LogTime => "log_time",
            TimeSource::HeaderStamp => "header_stamp",
        }
    }

    #[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
    pub(crate) fn is_log_time(&self) -> bool {
        *self == TimeSource::LogTime
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_numeric(topics: &[&str]) -> TopicMap {
        TopicMap {
            numeric: topics.iter().map(|t| (*t).to_owned()).collect(),
            ..TopicMap::snakefarm()
        }
    }

    #[test]
    fn numeric_topics_need_their_own_column() {
        assert_eq!(
            with_numeric(&["/imu/data", "/odom"]).check_numeric(),
            Ok(())
        );
        assert_eq!(
            with_numeric(&["/imu/data", "imu.data"]).check_numeric(),
            Err(NumericTopicError::Duplicate {
                first: "/imu/data".into(),
                second: "imu.data".into(),
                column: "observation.imu.data".into()
            })
        );
        assert_eq!(
            with_numeric(&["/state"]).check_numeric(),
            Err(NumericTopicError::Reserved {
                topic: "/state".into(),
                column: cols::STATE.into()
            })
        );
        assert!(matches!(
            with_numeric(&["/"]).check_numeric(),
            Err(NumericTopicError::Empty { .. })
        ));
        assert!(matches!(
            with_numeric(&["/imu/"]).check_numeric(),
            Err(NumericTopicError::Empty { .. })
        ));
    }

    #[test]
    fn the_toml_mapping_takes_a_numeric_list() {
        let m: TopicMap = toml::from_str(
            "image = \"/cam\"\npose = \"/tf\"\nnumeric = [\"/imu/data\", \"/odom\"]\n",
        )
        .unwrap();
        assert_eq!(m.numeric, vec!["/imu/data", "/odom"]);
        let m: TopicMap = toml::from_str("image = \"/cam\"\npose = \"/tf\"\n").unwrap();
        assert!(m.numeric.is_empty());
    }

    #[test]
    fn joint_names_and_the_time_source_are_left_out_of_old_configs() {
        let m: TopicMap = toml::from_str(
            "image = \"/cam\"\npose = \"/tf\"\njoint_states = \"/joint_states\"\njoint_names = [\"b\", \"a\"]\n",
        )
        .unwrap();
        assert_eq!(m.joint_names, ["b", "a"]);
        // What earlier versions wrote (and `manifest.json` holds) keeps its keys: no joint_names, no time_source.
        let ours = serde_json::to_value(TopicMap::snakefarm()).unwrap();
        assert!(ours.get("joint_names").is_none(), "{ours}");
        assert_eq!(
            serde_json::to_value(TimeSource::HeaderStamp).unwrap(),
            "header_stamp"
        );
        assert_eq!(TimeSource::HeaderStamp.name(), "header_stamp");
        assert_eq!(TimeSource::default().name(), "log_time");
    }
}
