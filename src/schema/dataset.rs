//! Dataset column names, shared by the converter (writer), `check`, the dataset reader and the trainer.

/// The camera frame: `struct<bytes: binary, path: string>` holding a PNG (Hugging Face `Image`).
pub const IMAGE: &str = "observation.image";
/// Head x, y, yaw followed by the joint angles: `fixed_size_list<float32>[3 + J]`.
pub const STATE: &str = "observation.state";
/// Head x, y (metres, world frame) and yaw (radians): `fixed_size_list<float32>[3]`.
pub const HEAD_POSE: &str = "observation.head_pose";
/// Joint angles in radians, head joint first: `fixed_size_list<float32>[J]`.
pub const JOINT_POSITIONS: &str = "observation.joint_positions";
/// Every link's x, y, yaw, head first, flattened: `fixed_size_list<float32>[3 L]`.
pub const LINK_POSES: &str = "observation.link_poses";
/// The gait command being followed: `fixed_size_list<float32>[K]`.
pub const ACTION: &str = "action";
/// Seconds since the start of the episode: `float32`, exactly `frame_index / fps`.
pub const TIMESTAMP: &str = "timestamp";
/// Frame number within the episode, from 0: `int64`.
pub const FRAME_INDEX: &str = "frame_index";
/// Episode number within the dataset, 0..E-1, train episodes first: `int64`.
pub const EPISODE_INDEX: &str = "episode_index";
/// Row number over the whole dataset, contiguous: `int64`.
pub const INDEX: &str = "index";
/// Index into `meta/tasks.parquet`: `int64`.
pub const TASK_INDEX: &str = "task_index";
/// The episode's stable id (what the split hash is computed from): `string`.
pub const EPISODE_UID: &str = "episode_uid";
/// Log time of the source frame in the MCAP file, nanoseconds: `int64`.
pub const SIM_TIME_NS: &str = "sim_time_ns";
