//! The state of one frame as the simulator produces it and the recording writer consumes it.

use serde::{Deserialize, Serialize};

/// A planar pose in the world frame: `world_from_link` of one link.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// The command the snake follows: serpenoid gait parameters and the waypoint it steers to.
/// Mirrors `snakefarm.GaitCommand` in `schemas/snakefarm/gait_command.proto`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GaitCommand {
    pub amplitude_rad: f64,
    pub angular_frequency_rad_per_s: f64,
    pub phase_lag_rad: f64,
    pub offset_rad: f64,
    pub target_x_m: f64,
    pub target_y_m: f64,
    pub waypoint_index: u32,
    pub heading_error_rad: f64,
}

/// Everything recorded for one frame besides the image.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameState {
    /// Frame number within the episode, from 0.
    pub frame_index: u64,
    /// Simulation time: `frame_index * frame_period_ns`, from 0.
    pub sim_time_ns: u64,
    /// `world_from_link` of every link, head first.
    pub links: Vec<Pose2>,
    /// Measured joint angles, head joint first (one fewer than links).
    pub joint_angles_rad: Vec<f64>,
    /// The command being followed at this frame.
    pub command: GaitCommand,
}

impl FrameState {
    /// The head link's pose.
    #[must_use]
    pub fn head(&self) -> Pose2 {
        self.links.first().copied().unwrap_or_default()
    }
}
