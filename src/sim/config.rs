//! Simulation config: reads TOML (any subset of fields) or defaults, writes a validated [`SimConfig`].
//!
//! The defaults are the paper's setup (J. Greer, "Representation Learning for Modeling and Control of Flexible
//! Manipulators"): an ACM-R5-like snake in a walled 6 m × 4 m arena, filmed from straight above at 20 fps in
//! 128×128 RGB.
//!
//! How the defaults were chosen:
//! - Snake: 9 modules like the ACM-R5 (8 yaw joints), 1.75 m long in total (0.194 m per module), 7.5 kg
//!   (0.833 kg per module), capsules of radius 0.05 m. The length and mass of the real robot are unconfirmed,
//!   so they are parameters.
//! - Ground friction: viscous anisotropic friction (Liljebäck et al., IEEE TAC 2011) with the normal
//!   coefficient ≈ 6.7× the tangential one, scaled from a probe with 0.25 kg links (c_t = 0.5, c_n = 3.0) to
//!   the 0.833 kg modules, plus clamped Coulomb terms μ_t = 0.02 ≪ μ_n = 0.5 (passive wheels roll along the
//!   body and skid sideways).
//! - Gait: serpenoid φ_i = A·sin(ωt − i·β) + offset with A = 30°, ω = 75°/s and β = 40°: the 8 joints span
//!   almost one body wave, so the mean heading of the links is steady, and the snake crawls head-first at
//!   0.235 m/s on an open floor (measured by the ignored `episode::tests::timing`; ω = 90°/s gave 0.285 m/s),
//!   the speed of the ACM-R5 demos.
//! - Steering: offset = clamp(−k·heading error, ±12°) with k = 0.4, so a waypoint behind the snake is
//!   turned to in a loop of ≈ 0.5 m radius; a waypoint is "reached" within 0.3 m of the head, and a new one
//!   is drawn on arrival or after 40 s.
//! - Physics: 10 ms steps with 4 solver iterations (substeps); stiff acceleration-based joint motors
//!   (k = 1e5 s⁻², c = 2√k) track their targets within a few degrees.

use crate::sim::portable::Portable as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{ConfigProblem, SimError};

/// Everything that defines a simulated episode except its seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Camera frame rate (frames per second).
    pub fps: u32,
    pub arena: ArenaConfig,
    pub snake: SnakeConfig,
    pub gait: GaitConfig,
    pub physics: PhysicsConfig,
    pub camera: CameraConfig,
}

/// The walled rectangle. The world origin is at its centre; x runs along its length, y along its width.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArenaConfig {
    /// Inner length of the arena along x (wall face to wall face).
    pub length_m: f64,
    /// Inner width of the arena along y.
    pub width_m: f64,
    /// Thickness of the four walls (outside the inner rectangle).
    pub wall_thickness_m: f64,
    /// Smallest distance between the snake's body and a wall at the start of an episode.
    pub start_margin_m: f64,
}

/// The snake: a chain of capsule links joined by revolute joints with position motors, on anisotropic friction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SnakeConfig {
    /// Number of links (modules); there is one joint fewer.
    pub links: u32,
    /// Length of one link, joint axis to joint axis.
    pub link_length_m: f64,
    /// Radius of the capsule that forms a link (half the body width).
    pub link_radius_m: f64,
    pub link_mass_kg: f64,
    /// Joint position motor stiffness (acceleration-based: independent of the link masses).
    pub joint_stiffness_per_s2: f64,
    /// Joint position motor damping (acceleration-based).
    pub joint_damping_per_s: f64,
    /// Joint angle limit, symmetric: each joint turns within ±joint_limit_rad; targets are clamped to it.
    pub joint_limit_rad: f64,
    /// Viscous ground friction along a link (N·s/m per link).
    pub friction_tangential_n_s_per_m: f64,
    /// Viscous ground friction across a link (N·s/m per link).
    pub friction_normal_n_s_per_m: f64,
    /// Coulomb ground friction coefficient along a link.
    pub coulomb_tangential: f64,
    /// Coulomb ground friction coefficient across a link.
    pub coulomb_normal: f64,
    /// A Coulomb force never exceeds this fraction of the force that would stop the link's slip within one
    /// physics step (keeps the discontinuous Coulomb law stable at 10 ms steps).
    pub coulomb_clamp: f64,
    /// Gravity used only for the Coulomb normal load (the world itself has zero gravity: it is seen from above).
    pub gravity_m_per_s2: f64,
    /// Whether links that are not neighbours collide with each other.
    pub self_collision: bool,
}

/// The serpenoid gait and how the snake picks where to go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaitConfig {
    /// Serpenoid amplitude A of every joint.
    pub amplitude_rad: f64,
    /// Serpenoid angular frequency ω.
    pub angular_frequency_rad_per_s: f64,
    /// Phase lag β between neighbouring joints (head joint first); positive sends the wave head to tail.
    pub phase_lag_rad: f64,
    /// Steering gain k: offset = clamp(−k · heading error).
    pub steering_gain: f64,
    /// Largest steering offset added to every joint.
    pub max_offset_rad: f64,
    /// A waypoint counts as reached when the head is this close.
    pub waypoint_reached_m: f64,
    /// A new waypoint is drawn when the current one was not reached in this time.
    pub waypoint_timeout_s: f64,
    /// Waypoints keep this distance from every wall.
    pub waypoint_wall_margin_m: f64,
    /// A new waypoint is at least this far from the head when it is drawn.
    pub waypoint_min_distance_m: f64,
}

/// Physics stepping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Physics step; 1 / (fps · dt_s) must be a whole number of steps per frame.
    pub dt_s: f64,
    /// Solver iterations (substeps) per physics step.
    pub substeps: u32,
}

/// The fixed overhead camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub width_px: u32,
    pub height_px: u32,
    /// World extent covered by the image width (along x); pixels are square, centred on the arena centre.
    pub view_m: f64,
    /// Colours as RGB8.
    pub floor_rgb: [u8; 3],
    pub wall_rgb: [u8; 3],
    /// Everything outside the walls.
    pub outside_rgb: [u8; 3],
    pub body_rgb: [u8; 3],
    /// The head link is drawn in its own colour, so the image shows which end leads.
    pub head_rgb: [u8; 3],
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            fps: 20,
            arena: ArenaConfig::default(),
            snake: SnakeConfig::default(),
            gait: GaitConfig::default(),
            physics: PhysicsConfig::default(),
            camera: CameraConfig::default(),
        }
    }
}

impl Default for ArenaConfig {
    fn default() -> Self {
        Self {
            length_m: 6.0,
            width_m: 4.0,
            wall_thickness_m: 0.1,
            start_margin_m: 0.3,
        }
    }
}

impl Default for SnakeConfig {
    fn default() -> Self {
        Self {
            links: 9,
            link_length_m: 1.75 / 9.0,
            link_radius_m: 0.05,
            link_mass_kg: 7.5 / 9.0,
            joint_stiffness_per_s2: 1.0e5,
            joint_damping_per_s: 2.0 * 1.0e5_f64.sqrt(),
            joint_limit_rad: 80f64.to_radians(),
            friction_tangential_n_s_per_m: 1.5,
            friction_normal_n_s_per_m: 10.0,
            coulomb_tangential: 0.02,
            coulomb_normal: 0.5,
            coulomb_clamp: 0.5,
            gravity_m_per_s2: 9.81,
            self_collision: true,
        }
    }
}

impl Default for GaitConfig {
    fn default() -> Self {
        Self {
            amplitude_rad: 30f64.to_radians(),
            angular_frequency_rad_per_s: 75f64.to_radians(),
            phase_lag_rad: 40f64.to_radians(),
            steering_gain: 0.4,
            max_offset_rad: 12f64.to_radians(),
            waypoint_reached_m: 0.3,
            waypoint_timeout_s: 40.0,
            waypoint_wall_margin_m: 0.6,
            waypoint_min_distance_m: 1.0,
        }
    }
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt_s: 0.01,
            substeps: 4,
        }
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width_px: 128,
            height_px: 128,
            view_m: 6.4,
            floor_rgb: [196, 188, 168],
            wall_rgb: [64, 72, 92],
            outside_rgb: [24, 24, 28],
            body_rgb: [214, 70, 38],
            head_rgb: [250, 214, 40],
        }
    }
}

/// Largest image side the camera accepts.
pub(crate) const MAX_IMAGE_SIDE_PX: u32 = 4096;
/// Largest number of links.
pub(crate) const MAX_LINKS: u32 = 64;
/// Largest number of solver substeps.
pub(crate) const MAX_SUBSTEPS: u32 = 64;

/// Collects problems while walking the config.
struct Checker(Vec<ConfigProblem>);

impl Checker {
    fn push(&mut self, path: &str, problem: String) {
        self.0.push(ConfigProblem::new(path, problem));
    }

    /// Finite and > 0.
    fn positive(&mut self, path: &str, value: f64) -> bool {
        if value.is_finite() && value > 0.0 {
            true
        } else {
            self.push(
                path,
                format!("must be a positive finite number, got {value}"),
            );
            false
        }
    }

    /// Finite and ≥ 0.
    fn non_negative(&mut self, path: &str, value: f64) -> bool {
        if value.is_finite() && value >= 0.0 {
            true
        } else {
            self.push(path, format!("must be a finite number ≥ 0, got {value}"));
            false
        }
    }

    fn finite(&mut self, path: &str, value: f64) -> bool {
        if value.is_finite() {
            true
        } else {
            self.push(path, format!("must be a finite number, got {value}"));
            false
        }
    }

    fn int_range(&mut self, path: &str, value: u32, min: u32, max: u32) -> bool {
        if (min..=max).contains(&value) {
            true
        } else {
            self.push(path, format!("must be in {min}..={max}, got {value}"));
            false
        }
    }
}

impl SimConfig {
    /// Every problem with the config at once. Each [`ConfigProblem`] names the field path.
    pub fn validate(&self) -> Result<(), SimError> {
        let mut check = Checker(Vec::new());
        let fps_ok = check.int_range("fps", self.fps, 1, 1000);

        let arena = &self.arena;
        let length_ok = check.positive("arena.length_m", arena.length_m);
        let width_ok = check.positive("arena.width_m", arena.width_m);
        check.positive("arena.wall_thickness_m", arena.wall_thickness_m);
        let margin_ok = check.non_negative("arena.start_margin_m", arena.start_margin_m);

        let snake = &self.snake;
        let links_ok = check.int_range("snake.links", snake.links, 2, MAX_LINKS);
        let link_length_ok = check.positive("snake.link_length_m", snake.link_length_m);
        let radius_ok = check.positive("snake.link_radius_m", snake.link_radius_m);
        if link_length_ok && radius_ok && snake.link_radius_m * 2.0 > snake.link_length_m {
            check.push(
                "snake.link_radius_m",
                format!(
                    "must be at most half of snake.link_length_m ({}), got {}",
                    snake.link_length_m, snake.link_radius_m
                ),
            );
        }
        check.positive("snake.link_mass_kg", snake.link_mass_kg);
        check.positive("snake.joint_stiffness_per_s2", snake.joint_stiffness_per_s2);
        check.non_negative("snake.joint_damping_per_s", snake.joint_damping_per_s);
        let limit_ok = check.positive("snake.joint_limit_rad", snake.joint_limit_rad);
        if limit_ok && snake.joint_limit_rad >= std::f64::consts::PI {
            check.push(
                "snake.joint_limit_rad",
                format!("must be below π, got {}", snake.joint_limit_rad),
            );
        }
        check.non_negative(
            "snake.friction_tangential_n_s_per_m",
            snake.friction_tangential_n_s_per_m,
        );
        check.non_negative(
            "snake.friction_normal_n_s_per_m",
            snake.friction_normal_n_s_per_m,
        );
        check.non_negative("snake.coulomb_tangential", snake.coulomb_tangential);
        check.non_negative("snake.coulomb_normal", snake.coulomb_normal);
        if check.positive("snake.coulomb_clamp", snake.coulomb_clamp) && snake.coulomb_clamp > 1.0 {
            check.push(
                "snake.coulomb_clamp",
                format!("must be at most 1, got {}", snake.coulomb_clamp),
            );
        }
        check.non_negative("snake.gravity_m_per_s2", snake.gravity_m_per_s2);
        if links_ok && link_length_ok && radius_ok && length_ok && width_ok && margin_ok {
            let needed_m =
                self.snake_length_m() + 2.0 * snake.link_radius_m + 2.0 * arena.start_margin_m;
            let room_m = arena.length_m.min(arena.width_m);
            if needed_m > room_m {
                check.push(
                    "snake.link_length_m",
                    format!(
                        "the snake ({needed_m:.3} m with its radius and arena.start_margin_m on both ends) must \
                         fit across the arena ({room_m} m) in any direction"
                    ),
                );
            }
        }

        let gait = &self.gait;
        let amplitude_ok = check.non_negative("gait.amplitude_rad", gait.amplitude_rad);
        check.finite(
            "gait.angular_frequency_rad_per_s",
            gait.angular_frequency_rad_per_s,
        );
        check.finite("gait.phase_lag_rad", gait.phase_lag_rad);
        check.non_negative("gait.steering_gain", gait.steering_gain);
        let offset_ok = check.non_negative("gait.max_offset_rad", gait.max_offset_rad);
        if amplitude_ok
            && offset_ok
            && limit_ok
            && gait.amplitude_rad + gait.max_offset_rad > snake.joint_limit_rad
        {
            check.push(
                "gait.amplitude_rad",
                format!(
                    "gait.amplitude_rad + gait.max_offset_rad ({}) must not exceed snake.joint_limit_rad ({})",
                    gait.amplitude_rad + gait.max_offset_rad,
                    snake.joint_limit_rad
                ),
            );
        }
        check.positive("gait.waypoint_reached_m", gait.waypoint_reached_m);
        check.positive("gait.waypoint_timeout_s", gait.waypoint_timeout_s);
        let mut wall_margin_ok =
            check.non_negative("gait.waypoint_wall_margin_m", gait.waypoint_wall_margin_m);
        if wall_margin_ok
            && width_ok
            && length_ok
            && 2.0 * gait.waypoint_wall_margin_m >= arena.width_m.min(arena.length_m)
        {
            wall_margin_ok = false;
            check.push(
                "gait.waypoint_wall_margin_m",
                format!(
                    "leaves no room for waypoints in a {} m × {} m arena, got {}",
                    arena.length_m, arena.width_m, gait.waypoint_wall_margin_m
                ),
            );
        }
        let min_distance_ok =
            check.non_negative("gait.waypoint_min_distance_m", gait.waypoint_min_distance_m);
        if min_distance_ok && wall_margin_ok && width_ok && length_ok {
            // From any point, the farthest waypoint is at least half the waypoint area's diagonal away.
            let half_diagonal_m = 0.5
                * (arena.length_m - 2.0 * gait.waypoint_wall_margin_m)
                    .hypot_p(arena.width_m - 2.0 * gait.waypoint_wall_margin_m);
            if gait.waypoint_min_distance_m > half_diagonal_m {
                check.push(
                    "gait.waypoint_min_distance_m",
                    format!(
                        "must be at most {half_diagonal_m:.3} m (half the diagonal of the waypoint area), got {}",
                        gait.waypoint_min_distance_m
                    ),
                );
            }
        }

        let physics = &self.physics;
        let dt_ok = check.positive("physics.dt_s", physics.dt_s);
        check.int_range("physics.substeps", physics.substeps, 1, MAX_SUBSTEPS);
        if dt_ok && fps_ok {
            let steps = 1.0 / (f64::from(self.fps) * physics.dt_s);
            if steps < 0.5 || (steps - steps.round()).abs() > 1e-6 * steps.max(1.0) {
                check.push(
                    "physics.dt_s",
                    format!(
                        "1 / (fps · dt_s) must be a whole number of steps per frame, got {steps} (fps {}, dt_s {})",
                        self.fps, physics.dt_s
                    ),
                );
            }
        }

        let cam = &self.camera;
        check.int_range("camera.width_px", cam.width_px, 1, MAX_IMAGE_SIDE_PX);
        check.int_range("camera.height_px", cam.height_px, 1, MAX_IMAGE_SIDE_PX);
        check.positive("camera.view_m", cam.view_m);
        let colours = [
            ("camera.floor_rgb", cam.floor_rgb),
            ("camera.wall_rgb", cam.wall_rgb),
            ("camera.outside_rgb", cam.outside_rgb),
            ("camera.body_rgb", cam.body_rgb),
            ("camera.head_rgb", cam.head_rgb),
        ];
        for (i, (path, rgb)) in colours.iter().enumerate() {
            if let Some((other, _)) = colours[..i].iter().find(|(_, o)| o == rgb) {
                check.push(
                    path,
                    format!("must differ from {other} ({rgb:?}), or the image is ambiguous"),
                );
            }
        }

        if check.0.is_empty() {
            Ok(())
        } else {
            Err(SimError::InvalidConfig { problems: check.0 })
        }
    }

    /// Physics steps per camera frame: 1 / (fps · dt_s), rounded (validate() checks it is whole).
    #[must_use]
    pub(crate) fn steps_per_frame(&self) -> u32 {
        (1.0 / (f64::from(self.fps) * self.physics.dt_s))
            .round()
            .max(1.0) as u32
    }

    /// Simulation time between two frames: 50_000_000 ns at 20 fps.
    #[must_use]
    pub(crate) fn frame_period_ns(&self) -> u64 {
        1_000_000_000 / u64::from(self.fps.max(1))
    }

    /// Total length of the snake, joint axis of the first link to the last link's end.
    #[must_use]
    pub(crate) fn snake_length_m(&self) -> f64 {
        f64::from(self.snake.links) * self.snake.link_length_m
    }

    /// Parses a TOML text (any subset of fields; unknown keys are an error) and validates it.
    /// `path` names where the text came from, for the error message.
    pub(crate) fn from_toml_str(text: &str, path: &Path) -> Result<SimConfig, SimError> {
        let config: SimConfig = toml::from_str(text).map_err(|source| SimError::ParseConfig {
            path: path.to_path_buf(),
            source,
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads, parses and validates a TOML config file.
    pub fn load(path: impl Into<PathBuf>) -> Result<SimConfig, SimError> {
        let path = path.into();
        let text =
            fs_err::read_to_string(&path).map_err(|source| SimError::ReadConfig { source })?;
        Self::from_toml_str(&text, &path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem_paths(config: &SimConfig) -> Vec<String> {
        match config.validate() {
            Ok(()) => Vec::new(),
            Err(SimError::InvalidConfig { problems }) => {
                problems.into_iter().map(|p| p.path).collect()
            }
            Err(other) => panic!("unexpected error {other}"),
        }
    }

    #[test]
    fn default_is_valid_and_matches_the_paper() {
        let config = SimConfig::default();
        config.validate().unwrap();
        assert_eq!(config.fps, 20);
        assert_eq!(config.steps_per_frame(), 5);
        assert_eq!(config.frame_period_ns(), 50_000_000);
        assert_eq!(
            (config.camera.width_px, config.camera.height_px),
            (128, 128)
        );
        assert_eq!((config.arena.length_m, config.arena.width_m), (6.0, 4.0));
        assert_eq!(config.snake.links, 9);
        assert!((config.snake_length_m() - 1.75).abs() < 1e-12);
    }

    #[test]
    fn each_bad_field_is_reported_with_its_path() {
        type Mutation = Box<dyn Fn(&mut SimConfig)>;
        let cases: Vec<(&str, Mutation)> = vec![
            ("fps", Box::new(|c| c.fps = 0)),
            ("arena.length_m", Box::new(|c| c.arena.length_m = -1.0)),
            ("arena.width_m", Box::new(|c| c.arena.width_m = f64::NAN)),
            (
                "arena.wall_thickness_m",
                Box::new(|c| c.arena.wall_thickness_m = 0.0),
            ),
            (
                "arena.start_margin_m",
                Box::new(|c| c.arena.start_margin_m = -0.1),
            ),
            ("snake.links", Box::new(|c| c.snake.links = 1)),
            (
                "snake.link_length_m",
                Box::new(|c| c.snake.link_length_m = 0.0),
            ),
            (
                "snake.link_radius_m",
                Box::new(|c| c.snake.link_radius_m = 0.15),
            ),
            (
                "snake.link_mass_kg",
                Box::new(|c| c.snake.link_mass_kg = f64::INFINITY),
            ),
            (
                "snake.joint_stiffness_per_s2",
                Box::new(|c| c.snake.joint_stiffness_per_s2 = 0.0),
            ),
            (
                "snake.joint_damping_per_s",
                Box::new(|c| c.snake.joint_damping_per_s = -1.0),
            ),
            (
                "snake.joint_limit_rad",
                Box::new(|c| c.snake.joint_limit_rad = 4.0),
            ),
            (
                "snake.friction_normal_n_s_per_m",
                Box::new(|c| c.snake.friction_normal_n_s_per_m = -3.0),
            ),
            (
                "snake.coulomb_clamp",
                Box::new(|c| c.snake.coulomb_clamp = 2.0),
            ),
            (
                "gait.amplitude_rad",
                Box::new(|c| c.gait.amplitude_rad = 1.5),
            ),
            (
                "gait.angular_frequency_rad_per_s",
                Box::new(|c| c.gait.angular_frequency_rad_per_s = f64::NAN),
            ),
            (
                "gait.waypoint_reached_m",
                Box::new(|c| c.gait.waypoint_reached_m = 0.0),
            ),
            (
                "gait.waypoint_timeout_s",
                Box::new(|c| c.gait.waypoint_timeout_s = -5.0),
            ),
            (
                "gait.waypoint_wall_margin_m",
                Box::new(|c| c.gait.waypoint_wall_margin_m = 2.0),
            ),
            (
                "gait.waypoint_min_distance_m",
                Box::new(|c| c.gait.waypoint_min_distance_m = 10.0),
            ),
            ("physics.dt_s", Box::new(|c| c.physics.dt_s = 0.003)),
            ("physics.substeps", Box::new(|c| c.physics.substeps = 0)),
            ("camera.width_px", Box::new(|c| c.camera.width_px = 0)),
            ("camera.height_px", Box::new(|c| c.camera.height_px = 5000)),
            ("camera.view_m", Box::new(|c| c.camera.view_m = 0.0)),
            (
                "camera.head_rgb",
                Box::new(|c| c.camera.head_rgb = c.camera.body_rgb),
            ),
        ];
        for (path, mutate) in &cases {
            let mut config = SimConfig::default();
            mutate(&mut config);
            assert_eq!(
                problem_paths(&config),
                vec![(*path).to_string()],
                "case {path}"
            );
        }
    }

    #[test]
    fn all_problems_are_reported_at_once() {
        let mut config = SimConfig {
            fps: 0,
            ..SimConfig::default()
        };
        config.snake.link_mass_kg = -1.0;
        config.camera.width_px = 0;
        let paths = problem_paths(&config);
        assert_eq!(paths, ["fps", "snake.link_mass_kg", "camera.width_px"]);
        let message = config.validate().unwrap_err().to_string();
        assert!(message.contains("3 problem(s)"), "{message}");
        assert!(
            message.contains("snake.link_mass_kg: must be a positive finite number, got -1"),
            "{message}"
        );
    }

    #[test]
    fn a_snake_longer_than_the_arena_is_rejected() {
        let mut config = SimConfig::default();
        config.snake.links = 20;
        assert_eq!(problem_paths(&config), ["snake.link_length_m"]);
    }

    #[test]
    fn fps_and_dt_must_give_whole_steps() {
        let mut config = SimConfig {
            fps: 30,
            ..SimConfig::default()
        };
        config.physics.dt_s = 1.0 / 240.0;
        config.validate().unwrap();
        assert_eq!(config.steps_per_frame(), 8);
        assert_eq!(config.frame_period_ns(), 33_333_333);
        config.physics.dt_s = 0.01;
        assert_eq!(problem_paths(&config), ["physics.dt_s"]);
    }

    #[test]
    fn toml_sets_any_subset_and_rejects_unknown_keys() {
        let text = "fps = 10\n[camera]\nwidth_px = 64\nheight_px = 48\n[snake]\nlinks = 6\n";
        let config = SimConfig::from_toml_str(text, Path::new("<inline>")).unwrap();
        assert_eq!(config.fps, 10);
        assert_eq!((config.camera.width_px, config.camera.height_px), (64, 48));
        assert_eq!(config.snake.links, 6);
        assert_eq!(config.arena, ArenaConfig::default());

        let err = SimConfig::from_toml_str("[snake]\nlegs = 4\n", Path::new("a.toml")).unwrap_err();
        assert!(
            matches!(err, SimError::ParseConfig { ref path, .. } if path == Path::new("a.toml"))
        );
        let source = std::error::Error::source(&err).unwrap().to_string();
        assert!(source.contains("legs"), "{source}");

        let err = SimConfig::from_toml_str("fps = 0\n", Path::new("b.toml")).unwrap_err();
        assert!(
            matches!(err, SimError::InvalidConfig { ref problems } if problems[0].path == "fps")
        );
    }

    #[test]
    fn toml_round_trips() {
        let config = SimConfig::default();
        let text = toml::to_string(&config).unwrap();
        assert_eq!(
            SimConfig::from_toml_str(&text, Path::new("<inline>")).unwrap(),
            config
        );
    }
}
