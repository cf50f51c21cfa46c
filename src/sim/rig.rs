//! Camera rig: reads the `[[cameras]]` list of the generate config, writes each camera's nominal pose, topic
//! and frame id.
//!
//! Three kinds of camera see the same planar world, whose walls and distractors are given heights:
//! - `overhead` (today's camera, topic `/camera/image`): straight down at the arena centre. Without camera
//!   randomisation it is orthographic, exactly as before (`sim.camera.view_m` across the image); with it, a
//!   pinhole camera `height_m` above the floor whose field of view covers the same width at the floor.
//! - `oblique`: a pinhole camera behind the arena's −y wall, looking across the arena at its centre.
//! - `head`: a pinhole camera carried at the front of the head link, looking ahead and slightly down.
//!
//! Every camera other than `overhead` writes `/camera/<name>/image` with the same message type as
//! `/camera/image` and frame id `camera_<name>`, at the image size of `sim.camera`.

use serde::{Deserialize, Serialize};

use super::config::SimConfig;
use super::error::ConfigProblem;
use crate::schema::topics::CAMERA_FRAME_ID;

/// What a camera is attached to and how it looks at the arena.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraKind {
    Overhead,
    Oblique,
    Head,
}

/// One entry of `[[cameras]]`. Pose fields left out take the kind's nominal value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Name of the camera: lower-case letters, digits and `_`; `overhead` is the camera of `/camera/image`.
    pub name: String,
    pub kind: CameraKind,
    /// Height of the optical centre above the floor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
    /// Angle of the optical axis below the horizon.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pitch_rad: Option<f64>,
    /// Horizontal field of view (pixels are square).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov_rad: Option<f64>,
}

/// Name of the camera that writes `/camera/image`.
pub(crate) const OVERHEAD_NAME: &str = crate::schema::topics::OVERHEAD_CAMERA;

/// A pinhole camera pose. For a `head` camera, x/y/yaw are relative to the head link (x forward, y left).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    pub x_m: f64,
    pub y_m: f64,
    pub height_m: f64,
    /// Heading of the optical axis (for a camera looking straight down: the image's up direction).
    pub yaw_rad: f64,
    /// Angle of the optical axis below the horizon (π/2: straight down).
    pub pitch_rad: f64,
    /// Horizontal field of view.
    pub fov_rad: f64,
}

/// The default list: today's overhead camera only.
#[must_use]
pub fn default_cameras() -> Vec<CameraSpec> {
    vec![CameraSpec::of_kind(OVERHEAD_NAME, CameraKind::Overhead)]
}

/// Whether the list is the default (then it is not serialized, so old configs keep their bytes).
#[must_use]
pub(crate) fn is_default_cameras(cameras: &[CameraSpec]) -> bool {
    cameras == default_cameras().as_slice()
}

impl CameraSpec {
    /// A camera of `kind` at its nominal pose.
    #[must_use]
    pub fn of_kind(name: &str, kind: CameraKind) -> Self {
        Self {
            name: name.to_owned(),
            kind,
            height_m: None,
            pitch_rad: None,
            fov_rad: None,
        }
    }

    /// The MCAP topic of this camera's images.
    #[must_use]
    pub fn topic(&self) -> String {
        crate::schema::topics::camera_topic(&self.name)
    }

    /// The frame id of this camera's images.
    #[must_use]
    pub fn frame_id(&self) -> String {
        if self.name == OVERHEAD_NAME {
            CAMERA_FRAME_ID.to_owned()
        } else {
            format!("{CAMERA_FRAME_ID}_{}", self.name)
        }
    }

    /// The nominal pose for `sim` (arena size, overhead view width, link length).
    #[must_use]
    pub(crate) fn nominal_pose(&self, sim: &SimConfig) -> CameraPose {
        use std::f64::consts::FRAC_PI_2;
        let pose = match self.kind {
            CameraKind::Overhead => {
                let height_m = self.height_m.unwrap_or(OVERHEAD_HEIGHT_M);
                CameraPose {
                    x_m: 0.0,
                    y_m: 0.0,
                    height_m,
                    yaw_rad: FRAC_PI_2,
                    pitch_rad: FRAC_PI_2,
                    fov_rad: 2.0 * (0.5 * sim.camera.view_m / height_m).atan(),
                }
            }
            CameraKind::Oblique => {
                let back_m = 0.5 * sim.arena.width_m + 2.0;
                let height_m = self.height_m.unwrap_or(3.0);
                CameraPose {
                    x_m: 0.0,
                    y_m: -back_m,
                    height_m,
                    yaw_rad: FRAC_PI_2,
                    pitch_rad: (height_m / back_m).atan(),
                    fov_rad: 75f64.to_radians(),
                }
            }
            CameraKind::Head => CameraPose {
                x_m: 0.5 * sim.snake.link_length_m,
                y_m: 0.0,
                height_m: self.height_m.unwrap_or(0.15),
                yaw_rad: 0.0,
                pitch_rad: 15f64.to_radians(),
                fov_rad: 100f64.to_radians(),
            },
        };
        CameraPose {
            pitch_rad: self.pitch_rad.unwrap_or(pose.pitch_rad),
            fov_rad: self.fov_rad.unwrap_or(pose.fov_rad),
            ..pose
        }
    }
}

/// Height of the overhead pinhole camera when its pose is randomised.
pub(crate) const OVERHEAD_HEIGHT_M: f64 = 10.0;
/// Height of the walls as the oblique and head cameras see them (the physics is planar).
pub(crate) const WALL_HEIGHT_M: f64 = 0.3;

/// Every problem with the camera list, with paths under `cameras`.
pub(crate) fn check(cameras: &[CameraSpec], problems: &mut Vec<ConfigProblem>) {
    if !cameras.iter().any(|c| c.name == OVERHEAD_NAME) {
        problems.push(ConfigProblem::new(
            "cameras",
            format!("must hold a camera named {OVERHEAD_NAME:?} (it writes /camera/image)"),
        ));
    }
    for (i, camera) in cameras.iter().enumerate() {
        let path = format!("cameras[{i}]");
        let name_ok = !camera.name.is_empty()
            && camera
                .name
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
        if !name_ok {
            problems.push(ConfigProblem::new(
                format!("{path}.name"),
                format!(
                    "must be lower-case letters, digits and _, got {:?}",
                    camera.name
                ),
            ));
        }
        if cameras[..i].iter().any(|c| c.name == camera.name) {
            problems.push(ConfigProblem::new(
                format!("{path}.name"),
                format!("{:?} is used twice", camera.name),
            ));
        }
        if camera.name == OVERHEAD_NAME && camera.kind != CameraKind::Overhead {
            problems.push(ConfigProblem::new(
                format!("{path}.kind"),
                format!("the camera named {OVERHEAD_NAME:?} must be of kind overhead"),
            ));
        }
        let checks = [
            ("height_m", camera.height_m, 0.01, 100.0),
            ("pitch_rad", camera.pitch_rad, -1.5, 1.571),
            ("fov_rad", camera.fov_rad, 0.05, 3.0),
        ];
        for (field, value, min, max) in checks {
            if let Some(v) = value
                && !(v.is_finite() && (min..=max).contains(&v))
            {
                problems.push(ConfigProblem::new(
                    format!("{path}.{field}"),
                    format!("must be in {min}..={max}, got {v}"),
                ));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_and_frame_ids() {
        let overhead = CameraSpec::of_kind("overhead", CameraKind::Overhead);
        assert_eq!(overhead.topic(), "/camera/image");
        assert_eq!(overhead.frame_id(), "camera");
        let head = CameraSpec::of_kind("head", CameraKind::Head);
        assert_eq!(head.topic(), "/camera/head/image");
        assert_eq!(head.frame_id(), "camera_head");
    }

    #[test]
    fn the_overhead_pinhole_sees_the_view_width_at_the_floor() {
        let sim = SimConfig::default();
        let pose = CameraSpec::of_kind("overhead", CameraKind::Overhead).nominal_pose(&sim);
        let width_m = 2.0 * pose.height_m * (0.5 * pose.fov_rad).tan();
        assert!((width_m - sim.camera.view_m).abs() < 1e-9);
        let oblique = CameraSpec::of_kind("side", CameraKind::Oblique).nominal_pose(&sim);
        // Looks at the arena centre.
        assert!((oblique.height_m / oblique.y_m.abs() - oblique.pitch_rad.tan()).abs() < 1e-9);
    }

    #[test]
    fn bad_lists_are_reported() {
        let mut problems = Vec::new();
        check(
            &[
                CameraSpec::of_kind("Side", CameraKind::Oblique),
                CameraSpec {
                    fov_rad: Some(4.0),
                    ..CameraSpec::of_kind("head", CameraKind::Head)
                },
                CameraSpec::of_kind("head", CameraKind::Head),
            ],
            &mut problems,
        );
        let paths: Vec<&str> = problems.iter().map(|p| p.path.as_str()).collect();
        assert_eq!(
            paths,
            [
                "cameras",
                "cameras[0].name",
                "cameras[1].fov_rad",
                "cameras[2].name"
            ]
        );
        problems.clear();
        check(&default_cameras(), &mut problems);
        assert!(problems.is_empty());
    }
}
