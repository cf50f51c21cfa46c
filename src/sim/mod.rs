//! Simulation: reads a [`SimConfig`] and a seed per episode, writes frame states and rendered RGB frames —
//! arena, snake (rapier2d), gait and commands, overhead camera, episodes; the farm runs them in parallel and
//! hands frames to the recording writer.
//!
//! | module | concept |
//! |---|---|
//! | [`config`] | the whole simulation config, TOML, validation with field paths |
//! | [`arena`] | the walled rectangle as fixed colliders |
//! | [`snake`] | links, motorised joints, anisotropic ground friction, state read-back |
//! | [`gait`] | serpenoid joint targets, steering offset, random waypoints |
//! | [`episode`] | one world per seed, stepped frame by frame |
//! | [`camera`] | the fixed overhead camera (tiny-skia, anti-aliased) |
//! | [`error`] | [`SimError`] |
//! | [`farm`] | many episodes in parallel → MCAP files + manifest, crash-safe and resumable |

pub mod arena;
pub mod camera;
pub mod config;
pub mod episode;
pub mod error;
pub mod farm;
pub mod gait;
pub mod snake;

pub use camera::Camera;
pub use config::SimConfig;
pub use episode::{Episode, FrameState, GaitCommand, Pose2};
pub use error::{ConfigProblem, SimError};
