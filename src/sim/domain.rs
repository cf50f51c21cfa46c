//! Domain randomisation config: reads the `[randomisation]` TOML section, writes validated ranges that
//! [`super::draws`] samples once per episode.
//!
//! Every group (appearance, camera, scene, physics) is off unless its `enabled` key is true, and a section left
//! at its defaults is not even serialized, so a run without randomisation keeps today's bytes. A range is a
//! two-element array `[min, max]` (inclusive, `min ≤ max`; `[v, v]` fixes the value).

use serde::{Deserialize, Serialize};

use super::error::ConfigProblem;

/// The `[randomisation]` section: one group per kind of variation.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomisationConfig {
    pub appearance: AppearanceRanges,
    pub camera: CameraRanges,
    pub scene: SceneRanges,
    pub physics: PhysicsRanges,
}

/// Procedural floor textures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Texture {
    /// One colour.
    Plain,
    /// Squares of the floor colour and a darker shade, `texture_scale_m` wide.
    Checker,
    /// Smooth value noise with features about `texture_scale_m` across.
    Noise,
    /// Parallel bands `texture_scale_m` wide at a random angle.
    Stripes,
}

impl Texture {
    /// The spelling used in TOML and in the episode metadata.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Texture::Plain => "plain",
            Texture::Checker => "checker",
            Texture::Noise => "noise",
            Texture::Stripes => "stripes",
        }
    }
}

/// Colours, floor texture, light and sensor. Colours are drawn per channel around `sim.camera.*_rgb`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AppearanceRanges {
    pub enabled: bool,
    /// Each channel of the floor colour moves by up to ± this much (0–255 scale).
    pub floor_rgb_jitter: u8,
    /// Each channel of the wall colour moves by up to ± this much.
    pub wall_rgb_jitter: u8,
    /// Each channel of the body and head colours moves by up to ± this much.
    pub robot_rgb_jitter: u8,
    /// The floor texture is one of these, each equally likely.
    pub textures: Vec<Texture>,
    /// Size of a texture's features (checker square, stripe width, noise cell).
    pub texture_scale_m: [f64; 2],
    /// How much darker the texture's second shade is (0: invisible, 1: black).
    pub texture_contrast: [f64; 2],
    /// Added to every channel after the light's colour (0–255 scale).
    pub brightness: [f64; 2],
    /// Contrast about mid grey (1: unchanged).
    pub contrast: [f64; 2],
    /// Colour temperature of the light in kelvin (6500: neutral; lower is warmer).
    pub colour_temperature_k: [f64; 2],
    /// Standard deviation of the per-pixel, per-frame sensor noise (0–255 scale). Noise makes frames all but
    /// incompressible: an episode whose first frame zstd cannot shrink to a quarter stores its MCAP chunks
    /// uncompressed (`recording::writer::ChunkCompression`).
    pub noise_std: [f64; 2],
    /// Weight of each neighbour in a 3×3 blur of every frame (0: sharp, at most 0.25).
    pub blur: [f64; 2],
}

/// Camera pose and field of view, drawn per episode and per camera around the camera's nominal pose
/// (`[[cameras]]`). With this group on, the overhead camera is a pinhole camera instead of today's orthographic
/// one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraRanges {
    pub enabled: bool,
    /// Offset of the camera position along x and along y (each drawn on its own).
    pub position_offset_m: [f64; 2],
    /// Offset of the camera height.
    pub height_offset_m: [f64; 2],
    /// Offset of the pitch (the angle of the optical axis below the horizon).
    pub pitch_offset_rad: [f64; 2],
    /// Offset of the yaw (the heading of the optical axis).
    pub yaw_offset_rad: [f64; 2],
    /// Factor on the horizontal field of view.
    pub fov_scale: [f64; 2],
    /// Standard deviation of a per-frame shift of the image, in pixels (0: none).
    pub jitter_px: f64,
}

/// Static distractor objects the robot collides with, placed so that the start pose is free.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneRanges {
    pub enabled: bool,
    /// How many objects (at most [`MAX_DISTRACTORS`]).
    pub count: [u32; 2],
    /// Fraction of the objects that are cylinders (the rest are boxes).
    pub cylinder_fraction: f64,
    /// Box half extents and cylinder radius.
    pub size_m: [f64; 2],
    /// Height (seen by the oblique and head cameras; the overhead camera shows the top).
    pub height_m: [f64; 2],
    /// Free space kept between an object and the snake's start pose.
    pub clearance_m: f64,
}

/// Physical parameters, as factors on `sim.snake.*`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsRanges {
    pub enabled: bool,
    /// Factor on the viscous friction along a link (`friction_tangential_n_s_per_m`).
    pub friction_tangential_scale: [f64; 2],
    /// Factor on the viscous friction across a link (`friction_normal_n_s_per_m`).
    pub friction_normal_scale: [f64; 2],
    /// Factor on the link mass.
    pub link_mass_scale: [f64; 2],
    /// Factor on the joint motor stiffness.
    pub joint_stiffness_scale: [f64; 2],
    /// Factor on the joint motor damping.
    pub joint_damping_scale: [f64; 2],
}

/// Largest number of distractor objects.
pub(crate) const MAX_DISTRACTORS: u32 = 16;
/// Physics factors stay in this range: the gait is tested at both ends (`sim::episode::tests`).
pub(crate) const PHYSICS_SCALE_LIMITS: [f64; 2] = [0.5, 2.0];

impl Default for AppearanceRanges {
    fn default() -> Self {
        Self {
            enabled: false,
            floor_rgb_jitter: 40,
            wall_rgb_jitter: 40,
            robot_rgb_jitter: 30,
            textures: vec![
                Texture::Plain,
                Texture::Checker,
                Texture::Noise,
                Texture::Stripes,
            ],
            texture_scale_m: [0.15, 0.6],
            texture_contrast: [0.08, 0.3],
            brightness: [-20.0, 20.0],
            contrast: [0.8, 1.2],
            colour_temperature_k: [4500.0, 8500.0],
            noise_std: [0.0, 4.0],
            blur: [0.0, 0.12],
        }
    }
}

impl Default for CameraRanges {
    fn default() -> Self {
        Self {
            enabled: false,
            position_offset_m: [-0.3, 0.3],
            height_offset_m: [-1.0, 1.0],
            pitch_offset_rad: [-0.08, 0.08],
            yaw_offset_rad: [-0.1, 0.1],
            fov_scale: [0.93, 1.07],
            jitter_px: 0.0,
        }
    }
}

impl Default for SceneRanges {
    fn default() -> Self {
        Self {
            enabled: false,
            count: [1, 4],
            cylinder_fraction: 0.5,
            size_m: [0.08, 0.2],
            height_m: [0.1, 0.4],
            clearance_m: 0.3,
        }
    }
}

impl Default for PhysicsRanges {
    fn default() -> Self {
        Self {
            enabled: false,
            friction_tangential_scale: [0.7, 1.4],
            friction_normal_scale: [0.7, 1.4],
            link_mass_scale: [0.8, 1.25],
            joint_stiffness_scale: [0.6, 1.6],
            joint_damping_scale: [0.8, 1.25],
        }
    }
}

impl RandomisationConfig {
    #[cfg(test)]
    /// Whether any group is on.
    #[must_use]
    pub(crate) fn any_enabled(&self) -> bool {
        self.appearance.enabled || self.camera.enabled || self.scene.enabled || self.physics.enabled
    }

    /// Whether the section is at its defaults (then it is not serialized, so old configs keep their bytes).
    #[must_use]
    pub(crate) fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The ranges of the `randomised` preset: every group on, ranges wide enough to matter for sim-to-real and
    /// narrow enough that the snake stays recognisable and the gait works.
    #[must_use]
    pub fn randomised() -> Self {
        let mut config = Self::default();
        config.appearance.enabled = true;
        config.appearance.floor_rgb_jitter = 60;
        config.appearance.wall_rgb_jitter = 60;
        config.appearance.robot_rgb_jitter = 35;
        config.camera.enabled = true;
        config.camera.jitter_px = 0.3;
        config.scene.enabled = true;
        config.physics.enabled = true;
        config
    }

    /// Every problem, with paths under `randomisation.`.
    pub(crate) fn check(&self, problems: &mut Vec<ConfigProblem>) {
        let mut range = |path: &str, [lo, hi]: [f64; 2], min: f64, max: f64| {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min && hi <= max) {
                problems.push(ConfigProblem::new(
                    format!("randomisation.{path}"),
                    format!("must be [min, max] with {min} ≤ min ≤ max ≤ {max}, got [{lo}, {hi}]"),
                ));
            }
        };
        let a = &self.appearance;
        range("appearance.texture_scale_m", a.texture_scale_m, 0.01, 10.0);
        range("appearance.texture_contrast", a.texture_contrast, 0.0, 1.0);
        range("appearance.brightness", a.brightness, -128.0, 128.0);
        range("appearance.contrast", a.contrast, 0.1, 4.0);
        range(
            "appearance.colour_temperature_k",
            a.colour_temperature_k,
            1000.0,
            40000.0,
        );
        range("appearance.noise_std", a.noise_std, 0.0, 64.0);
        range("appearance.blur", a.blur, 0.0, 0.25);
        let c = &self.camera;
        range("camera.position_offset_m", c.position_offset_m, -5.0, 5.0);
        range("camera.height_offset_m", c.height_offset_m, -5.0, 5.0);
        range("camera.pitch_offset_rad", c.pitch_offset_rad, -0.5, 0.5);
        range("camera.yaw_offset_rad", c.yaw_offset_rad, -3.2, 3.2);
        range("camera.fov_scale", c.fov_scale, 0.5, 2.0);
        range("camera.jitter_px", [c.jitter_px, c.jitter_px], 0.0, 4.0);
        let s = &self.scene;
        let count = [f64::from(s.count[0]), f64::from(s.count[1])];
        range("scene.count", count, 0.0, f64::from(MAX_DISTRACTORS));
        range(
            "scene.cylinder_fraction",
            [s.cylinder_fraction, s.cylinder_fraction],
            0.0,
            1.0,
        );
        range("scene.size_m", s.size_m, 0.02, 1.0);
        range("scene.height_m", s.height_m, 0.01, 3.0);
        range(
            "scene.clearance_m",
            [s.clearance_m, s.clearance_m],
            0.0,
            2.0,
        );
        let p = &self.physics;
        let [min, max] = PHYSICS_SCALE_LIMITS;
        range(
            "physics.friction_tangential_scale",
            p.friction_tangential_scale,
            min,
            max,
        );
        range(
            "physics.friction_normal_scale",
            p.friction_normal_scale,
            min,
            max,
        );
        range("physics.link_mass_scale", p.link_mass_scale, min, max);
        range(
            "physics.joint_stiffness_scale",
            p.joint_stiffness_scale,
            min,
            max,
        );
        range(
            "physics.joint_damping_scale",
            p.joint_damping_scale,
            min,
            max,
        );
        if a.enabled && a.textures.is_empty() {
            problems.push(ConfigProblem::new(
                "randomisation.appearance.textures",
                "must name at least one texture",
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_preset_are_valid_and_only_the_preset_is_on() {
        let mut problems = Vec::new();
        RandomisationConfig::default().check(&mut problems);
        RandomisationConfig::randomised().check(&mut problems);
        assert!(problems.is_empty(), "{problems:?}");
        assert!(!RandomisationConfig::default().any_enabled());
        assert!(RandomisationConfig::default().is_default());
        let preset = RandomisationConfig::randomised();
        assert!(preset.appearance.enabled && preset.camera.enabled);
        assert!(preset.scene.enabled && preset.physics.enabled);
    }

    #[test]
    fn bad_ranges_name_their_path() {
        let mut config = RandomisationConfig::default();
        config.appearance.contrast = [1.2, 0.8];
        config.physics.link_mass_scale = [0.1, 1.0];
        config.scene.count = [0, 40];
        config.appearance.enabled = true;
        config.appearance.textures.clear();
        let mut problems = Vec::new();
        config.check(&mut problems);
        let paths: Vec<&str> = problems.iter().map(|p| p.path.as_str()).collect();
        assert_eq!(
            paths,
            [
                "randomisation.appearance.contrast",
                "randomisation.scene.count",
                "randomisation.physics.link_mass_scale",
                "randomisation.appearance.textures"
            ]
        );
    }
}
