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
//! | [`camera`] | today's fixed overhead camera (tiny-skia, anti-aliased) |
//! | [`domain`] | the `[randomisation]` ranges: appearance, camera, scene, physics |
//! | [`draws`] | the values drawn per episode from the seed, one stream per group, and their metadata |
//! | [`rig`] | the `[[cameras]]` list: overhead, oblique, head; topics and nominal poses |
//! | [`scene`] | distractor objects placed clear of the start pose, as fixed colliders |
//! | [`look`] | floor textures, the light's colour table, sensor blur and noise |
//! | [`projector`] | any camera seeing the planar world in 3-D: ray-cast background, projected snake |
//! | `solid` | walls and distractors as the rays see them: bounding test, nearest hit, shading |
//! | `raster` | pixel rectangles and the jitter's bilinear shift of packed RGB8 rows |
//! | [`views`] | an episode's world with its draws and a renderer per camera |
//! | [`contact`] | a PNG of the first frames of 16 episodes |
//! | [`error`] | [`SimError`] |
//! | [`farm`] | many episodes in parallel → MCAP files + manifest, crash-safe and resumable |
//! | `portable` | libm's sin/cos/atan2/hypot for the simulated state: the same bits on every platform |

pub mod arena;
pub mod camera;
pub mod config;
pub mod contact;
pub mod domain;
pub mod draws;
pub mod episode;
pub mod error;
pub mod farm;
pub(crate) mod gait;
pub(crate) mod look;
mod portable;
pub(crate) mod projector;
mod raster;
pub mod rig;
pub mod scene;
pub mod snake;
mod solid;
pub mod views;

pub use camera::Camera;
pub use episode::{Episode, FrameState, GaitCommand, Pose2};
