//! Topics of a snakefarm episode and the message type each one carries.

use serde::{Deserialize, Serialize};

/// A topic written by `snakefarm generate`. The MCAP channel topic is [`Topic::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Topic {
    /// Overhead camera frames: `foxglove.RawImage` (`rgb8`) or `foxglove.CompressedImage` (`png`).
    Camera,
    /// Pose of the head link in the world frame: `foxglove.PoseInFrame`.
    HeadPose,
    /// Pose of every link, head first: `foxglove.PosesInFrame`.
    LinkPoses,
    /// Joint angles, head joint first: `foxglove.JointStates`.
    JointStates,
    /// The gait command being followed: `snakefarm.GaitCommand`.
    Command,
}

impl Topic {
    /// Every topic, in the order channels are registered in a file.
    pub const ALL: [Topic; 5] = [
        Topic::Camera,
        Topic::HeadPose,
        Topic::LinkPoses,
        Topic::JointStates,
        Topic::Command,
    ];

    /// The MCAP channel topic.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Topic::Camera => "/camera/image",
            Topic::HeadPose => "/snake/head_pose",
            Topic::LinkPoses => "/snake/link_poses",
            Topic::JointStates => "/snake/joint_states",
            Topic::Command => "/snake/command",
        }
    }
}

/// Name of the camera that writes [`Topic::Camera`] (`overhead` in `[[cameras]]`).
pub const OVERHEAD_CAMERA: &str = "overhead";

/// The topic of camera `name`: [`Topic::Camera`] for the overhead camera, else `/camera/<name>/image`.
#[must_use]
pub fn camera_topic(name: &str) -> String {
    if name == OVERHEAD_CAMERA {
        Topic::Camera.name().to_owned()
    } else {
        format!("/camera/{name}/image")
    }
}

/// The camera whose topic is `topic` ([`camera_topic`] backwards), if it is one.
#[must_use]
pub fn camera_of_topic(topic: &str) -> Option<&str> {
    if topic == Topic::Camera.name() {
        return Some(OVERHEAD_CAMERA);
    }
    let name = topic.strip_prefix("/camera/")?.strip_suffix("/image")?;
    let ok = !name.is_empty()
        && name != OVERHEAD_CAMERA
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
    ok.then_some(name)
}

/// Frame id of the world frame (arena centre at the origin, x along the long side, y to the left, z up).
pub(crate) const WORLD_FRAME_ID: &str = "world";
/// Frame id of the overhead camera.
pub(crate) const CAMERA_FRAME_ID: &str = "camera";
/// Name of the MCAP metadata record that holds everything needed to reproduce an episode.
pub const EPISODE_METADATA_NAME: &str = "snakefarm.episode";
/// Keys of the episode metadata record.
pub mod metadata_keys {
    /// The full generation config, as JSON.
    pub(crate) const CONFIG: &str = "config";
    /// The run seed (decimal).
    pub(crate) const RUN_SEED: &str = "run_seed";
    /// The episode's own seed, derived from the run seed and the episode index (decimal).
    pub(crate) const EPISODE_SEED: &str = "episode_seed";
    /// The episode index within the run (decimal).
    pub const EPISODE_INDEX: &str = "episode_index";
    /// The episode's stable id, e.g. `seed7-ep000003`.
    pub const EPISODE_UID: &str = "episode_uid";
    /// Frames per second of the camera.
    pub(crate) const FPS: &str = "fps";
    /// The crate version that wrote the file.
    pub(crate) const CRATE_VERSION: &str = "snakefarm_version";
}
/// Name of the MCAP metadata record `snakefarm recover` adds to its output (its config, as JSON).
pub(crate) const RECOVER_METADATA_NAME: &str = "snakefarm.recover";
