//! Draws: reads the randomisation ranges, the camera list and an episode's seed, writes the values drawn for
//! that episode (appearance, camera poses, distractors, physics) and their flat metadata entries.
//!
//! Each group draws from its own ChaCha8 stream of the episode seed ([`STREAM_APPEARANCE`] …; stream 0 is the
//! episode's own: start pose and waypoints), so turning one group on or off leaves the others' values and the
//! trajectory's randomness as they were.

use rand::{Rng, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use super::arena::Arena;
use super::config::SimConfig;
use super::domain::{RandomisationConfig, Texture};
use super::episode::start_poses;
use super::rig::{CameraPose, CameraSpec};
use super::scene::{self, Distractor};
use crate::schema::drawn;

/// Stream of the appearance draws.
pub(crate) const STREAM_APPEARANCE: u64 = 1;
/// Stream of the camera pose draws.
pub(crate) const STREAM_CAMERA: u64 = 2;
/// Stream of the distractor draws.
pub(crate) const STREAM_SCENE: u64 = 3;
/// Stream of the physics draws.
pub(crate) const STREAM_PHYSICS: u64 = 4;

/// Colours, texture, light and sensor of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    pub floor_rgb: [u8; 3],
    pub wall_rgb: [u8; 3],
    pub outside_rgb: [u8; 3],
    pub body_rgb: [u8; 3],
    pub head_rgb: [u8; 3],
    pub texture: Texture,
    pub texture_scale_m: f64,
    pub texture_angle_rad: f64,
    pub texture_contrast: f64,
    /// Seeds the noise texture's lattice.
    pub texture_seed: u64,
    pub brightness: f64,
    pub contrast: f64,
    pub colour_temperature_k: f64,
    pub noise_std: f64,
    pub blur: f64,
    /// Seeds the per-frame sensor noise.
    pub noise_seed: u64,
}

impl Appearance {
    /// Today's look: the config's colours, plain floor, neutral light, no noise or blur.
    #[must_use]
    pub fn fixed(sim: &SimConfig) -> Self {
        let cam = &sim.camera;
        Self {
            floor_rgb: cam.floor_rgb,
            wall_rgb: cam.wall_rgb,
            outside_rgb: cam.outside_rgb,
            body_rgb: cam.body_rgb,
            head_rgb: cam.head_rgb,
            texture: Texture::Plain,
            texture_scale_m: 1.0,
            texture_angle_rad: 0.0,
            texture_contrast: 0.0,
            texture_seed: 0,
            brightness: 0.0,
            contrast: 1.0,
            colour_temperature_k: NEUTRAL_K,
            noise_std: 0.0,
            blur: 0.0,
            noise_seed: 0,
        }
    }
}

/// The colour temperature that leaves colours as they are.
pub(crate) const NEUTRAL_K: f64 = 6500.0;

/// The camera of one episode: the drawn pose (the nominal one when the camera group is off).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraDraw {
    pub spec: CameraSpec,
    pub pose: CameraPose,
    /// Whether the pose was drawn (then the overhead camera is a pinhole camera).
    pub randomised: bool,
    pub jitter_px: f64,
    pub jitter_seed: u64,
}

/// Physical parameters of one episode (absolute values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsDraw {
    pub friction_tangential_n_s_per_m: f64,
    pub friction_normal_n_s_per_m: f64,
    pub link_mass_kg: f64,
    pub joint_stiffness_per_s2: f64,
    pub joint_damping_per_s: f64,
}

/// Everything drawn for one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDraws {
    /// `None` when the appearance group is off.
    pub appearance: Option<Appearance>,
    pub cameras: Vec<CameraDraw>,
    /// `None` when the scene group is off.
    pub distractors: Option<Vec<Distractor>>,
    /// `None` when the physics group is off.
    pub physics: Option<PhysicsDraw>,
}

fn stream(episode_seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(episode_seed);
    rng.set_stream(stream);
    rng
}

fn uniform(rng: &mut impl Rng, [lo, hi]: [f64; 2]) -> f64 {
    lo + rng.random::<f64>() * (hi - lo)
}

fn jitter_rgb(rng: &mut impl Rng, rgb: [u8; 3], by: u8) -> [u8; 3] {
    let by = i32::from(by);
    rgb.map(|c| (i32::from(c) + rng.random_range(-by..=by)).clamp(0, 255) as u8)
}

impl EpisodeDraws {
    /// Draws every enabled group for the episode with seed `episode_seed`.
    #[must_use]
    pub fn draw(
        sim: &SimConfig,
        ranges: &RandomisationConfig,
        cameras: &[CameraSpec],
        episode_seed: u64,
    ) -> Self {
        let appearance = ranges.appearance.enabled.then(|| {
            let a = &ranges.appearance;
            let mut rng = stream(episode_seed, STREAM_APPEARANCE);
            let cam = &sim.camera;
            Appearance {
                floor_rgb: jitter_rgb(&mut rng, cam.floor_rgb, a.floor_rgb_jitter),
                wall_rgb: jitter_rgb(&mut rng, cam.wall_rgb, a.wall_rgb_jitter),
                outside_rgb: cam.outside_rgb,
                body_rgb: jitter_rgb(&mut rng, cam.body_rgb, a.robot_rgb_jitter),
                head_rgb: jitter_rgb(&mut rng, cam.head_rgb, a.robot_rgb_jitter),
                texture: a.textures[rng.random_range(0..a.textures.len())],
                texture_scale_m: uniform(&mut rng, a.texture_scale_m),
                texture_angle_rad: uniform(&mut rng, [0.0, std::f64::consts::PI]),
                texture_contrast: uniform(&mut rng, a.texture_contrast),
                texture_seed: rng.random(),
                brightness: uniform(&mut rng, a.brightness),
                contrast: uniform(&mut rng, a.contrast),
                colour_temperature_k: uniform(&mut rng, a.colour_temperature_k),
                noise_std: uniform(&mut rng, a.noise_std),
                blur: uniform(&mut rng, a.blur),
                noise_seed: rng.random(),
            }
        });

        let c = &ranges.camera;
        let mut rng = stream(episode_seed, STREAM_CAMERA);
        let cameras = cameras
            .iter()
            .map(|spec| {
                let nominal = spec.nominal_pose(sim);
                if !c.enabled {
                    return CameraDraw {
                        spec: spec.clone(),
                        pose: nominal,
                        randomised: false,
                        jitter_px: 0.0,
                        jitter_seed: 0,
                    };
                }
                let pose = CameraPose {
                    x_m: nominal.x_m + uniform(&mut rng, c.position_offset_m),
                    y_m: nominal.y_m + uniform(&mut rng, c.position_offset_m),
                    height_m: (nominal.height_m + uniform(&mut rng, c.height_offset_m)).max(0.02),
                    yaw_rad: nominal.yaw_rad + uniform(&mut rng, c.yaw_offset_rad),
                    // Past π/2 the overhead camera tilts the other way: fine for a pinhole camera.
                    pitch_rad: nominal.pitch_rad + uniform(&mut rng, c.pitch_offset_rad),
                    fov_rad: (nominal.fov_rad * uniform(&mut rng, c.fov_scale)).min(3.0),
                };
                CameraDraw {
                    spec: spec.clone(),
                    pose,
                    randomised: true,
                    jitter_px: c.jitter_px,
                    jitter_seed: rng.random(),
                }
            })
            .collect();

        let physics = ranges.physics.enabled.then(|| {
            let p = &ranges.physics;
            let s = &sim.snake;
            let mut rng = stream(episode_seed, STREAM_PHYSICS);
            PhysicsDraw {
                friction_tangential_n_s_per_m: s.friction_tangential_n_s_per_m
                    * uniform(&mut rng, p.friction_tangential_scale),
                friction_normal_n_s_per_m: s.friction_normal_n_s_per_m
                    * uniform(&mut rng, p.friction_normal_scale),
                link_mass_kg: s.link_mass_kg * uniform(&mut rng, p.link_mass_scale),
                joint_stiffness_per_s2: s.joint_stiffness_per_s2
                    * uniform(&mut rng, p.joint_stiffness_scale),
                joint_damping_per_s: s.joint_damping_per_s
                    * uniform(&mut rng, p.joint_damping_scale),
            }
        });

        let distractors = ranges.scene.enabled.then(|| {
            let mut rng = stream(episode_seed, STREAM_SCENE);
            let start = start_poses(sim, episode_seed);
            scene::place(
                &ranges.scene,
                Arena::new(&sim.arena).inner(),
                &start,
                sim.snake.link_length_m,
                sim.snake.link_radius_m,
                &mut rng,
            )
        });

        Self {
            appearance,
            cameras,
            distractors,
            physics,
        }
    }

    /// The simulation config of this episode: `sim` with the drawn physics.
    #[must_use]
    pub(crate) fn apply_physics(&self, sim: &SimConfig) -> SimConfig {
        let mut out = sim.clone();
        if let Some(p) = &self.physics {
            out.snake.friction_tangential_n_s_per_m = p.friction_tangential_n_s_per_m;
            out.snake.friction_normal_n_s_per_m = p.friction_normal_n_s_per_m;
            out.snake.link_mass_kg = p.link_mass_kg;
            out.snake.joint_stiffness_per_s2 = p.joint_stiffness_per_s2;
            out.snake.joint_damping_per_s = p.joint_damping_per_s;
        }
        out
    }

    /// The distractors (none when the scene group is off).
    #[must_use]
    pub(crate) fn distractor_list(&self) -> &[Distractor] {
        self.distractors.as_deref().unwrap_or(&[])
    }

    /// Whether every camera can be drawn by today's orthographic renderer (nothing visual is randomised and
    /// the only camera kind is overhead): then a run keeps today's bytes.
    #[must_use]
    pub(crate) fn looks_fixed(&self) -> bool {
        self.appearance.is_none() && self.distractors.is_none()
    }

    /// The metadata entries of the drawn values: flat keys under `rand.` (see [`crate::schema::drawn`]), each
    /// value a decimal number or a word, in key order. Empty when nothing is randomised.
    #[must_use]
    pub fn metadata(&self) -> Vec<(String, String)> {
        use drawn::{key, key_camera, key_distractor};
        let mut out = Vec::new();
        let mut push = |k: String, v: String| out.push((k, v));
        if let Some(a) = &self.appearance {
            for (name, rgb) in [
                ("floor", a.floor_rgb),
                ("wall", a.wall_rgb),
                ("body", a.body_rgb),
                ("head", a.head_rgb),
            ] {
                for (channel, value) in ["r", "g", "b"].iter().zip(rgb) {
                    push(
                        key("appearance", &format!("{name}_{channel}")),
                        value.to_string(),
                    );
                }
            }
            push(key("appearance", "texture"), a.texture.as_str().to_owned());
            for (name, value) in [
                ("texture_scale_m", a.texture_scale_m),
                ("texture_angle_rad", a.texture_angle_rad),
                ("texture_contrast", a.texture_contrast),
                ("brightness", a.brightness),
                ("contrast", a.contrast),
                ("colour_temperature_k", a.colour_temperature_k),
                ("noise_std", a.noise_std),
                ("blur", a.blur),
            ] {
                push(key("appearance", name), value.to_string());
            }
            push(
                key("appearance", "texture_seed"),
                a.texture_seed.to_string(),
            );
            push(key("appearance", "noise_seed"), a.noise_seed.to_string());
        }
        for camera in self.cameras.iter().filter(|c| c.randomised) {
            let p = &camera.pose;
            for (name, value) in [
                ("x_m", p.x_m),
                ("y_m", p.y_m),
                ("height_m", p.height_m),
                ("yaw_rad", p.yaw_rad),
                ("pitch_rad", p.pitch_rad),
                ("fov_rad", p.fov_rad),
            ] {
                push(key_camera(&camera.spec.name, name), value.to_string());
            }
            push(
                key_camera(&camera.spec.name, "jitter_seed"),
                camera.jitter_seed.to_string(),
            );
        }
        if let Some(objects) = &self.distractors {
            push(key("scene", "distractor_count"), objects.len().to_string());
            for (i, o) in objects.iter().enumerate() {
                push(key_distractor(i, "kind"), o.kind.as_str().to_owned());
                for (name, value) in [
                    ("x_m", o.x_m),
                    ("y_m", o.y_m),
                    ("yaw_rad", o.yaw_rad),
                    ("half_x_m", o.half_x_m),
                    ("half_y_m", o.half_y_m),
                    ("height_m", o.height_m),
                ] {
                    push(key_distractor(i, name), value.to_string());
                }
                for (channel, value) in ["r", "g", "b"].iter().zip(o.rgb) {
                    push(key_distractor(i, channel), value.to_string());
                }
            }
        }
        if let Some(p) = &self.physics {
            for (name, value) in [
                (
                    "friction_tangential_n_s_per_m",
                    p.friction_tangential_n_s_per_m,
                ),
                ("friction_normal_n_s_per_m", p.friction_normal_n_s_per_m),
                ("link_mass_kg", p.link_mass_kg),
                ("joint_stiffness_per_s2", p.joint_stiffness_per_s2),
                ("joint_damping_per_s", p.joint_damping_per_s),
            ] {
                push(key("physics", name), value.to_string());
            }
        }
        out.sort();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::rig::{CameraKind, default_cameras};

    fn all_on() -> RandomisationConfig {
        RandomisationConfig::randomised()
    }

    #[test]
    fn nothing_is_drawn_when_off() {
        let sim = SimConfig::default();
        let draws =
            EpisodeDraws::draw(&sim, &RandomisationConfig::default(), &default_cameras(), 5);
        assert!(draws.metadata().is_empty());
        assert!(draws.looks_fixed());
        assert_eq!(draws.apply_physics(&sim), sim);
        assert!(!draws.cameras[0].randomised);
    }

    #[test]
    fn groups_draw_from_their_own_streams() {
        let sim = SimConfig::default();
        let cameras = default_cameras();
        let all = EpisodeDraws::draw(&sim, &all_on(), &cameras, 11);
        let only_physics = RandomisationConfig {
            physics: all_on().physics,
            ..RandomisationConfig::default()
        };
        let physics = EpisodeDraws::draw(&sim, &only_physics, &cameras, 11);
        assert_eq!(physics.physics, all.physics);
        let mut no_appearance = all_on();
        no_appearance.appearance.enabled = false;
        let rest = EpisodeDraws::draw(&sim, &no_appearance, &cameras, 11);
        assert_eq!(rest.cameras, all.cameras);
        assert_eq!(rest.distractors, all.distractors);
        // Adding a camera after the overhead one leaves the overhead draw as it was.
        let mut two = cameras.clone();
        two.push(CameraSpec::of_kind("head", CameraKind::Head));
        let with_head = EpisodeDraws::draw(&sim, &all_on(), &two, 11);
        assert_eq!(with_head.cameras[0], all.cameras[0]);
    }

    #[test]
    fn draws_stay_in_their_ranges_and_differ_between_episodes() {
        let sim = SimConfig::default();
        let ranges = all_on();
        let draws: Vec<EpisodeDraws> = (0..32)
            .map(|seed| EpisodeDraws::draw(&sim, &ranges, &default_cameras(), seed))
            .collect();
        for d in &draws {
            let p = d.physics.unwrap();
            let ratio = p.link_mass_kg / sim.snake.link_mass_kg;
            assert!((0.8..=1.25).contains(&ratio), "{ratio}");
            let a = d.appearance.as_ref().unwrap();
            assert!((4500.0..=8500.0).contains(&a.colour_temperature_k));
            assert!(d.distractor_list().len() <= 4);
            let pose = d.cameras[0].pose;
            assert!(pose.x_m.abs() <= 0.3 && (pose.height_m - 10.0).abs() <= 1.0);
        }
        let mut keys = std::collections::BTreeSet::new();
        for d in &draws {
            keys.insert(format!("{:?}", d.metadata()));
        }
        assert_eq!(keys.len(), draws.len(), "two episodes drew the same values");
        let textures: std::collections::BTreeSet<&str> = draws
            .iter()
            .map(|d| d.appearance.as_ref().unwrap().texture.as_str())
            .collect();
        assert_eq!(textures.len(), 4, "{textures:?}");
    }

    #[test]
    fn every_metadata_key_is_in_the_schema_table_with_a_matching_type() {
        let sim = SimConfig::default();
        let mut cameras = default_cameras();
        cameras.push(CameraSpec::of_kind("head", CameraKind::Head));
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..8 {
            let draws = EpisodeDraws::draw(&sim, &all_on(), &cameras, seed);
            for (k, v) in draws.metadata() {
                let ty = drawn::value_type(&k).unwrap_or_else(|| panic!("{k} is not in the table"));
                assert!(ty.parses(&v), "{k} = {v} is not a {ty:?}");
                seen.insert(drawn::pattern_of(&k));
            }
        }
        // Every pattern of the table is produced by some episode.
        for entry in drawn::KEYS {
            assert!(
                seen.contains(entry.pattern),
                "{} never drawn",
                entry.pattern
            );
        }
    }
}
