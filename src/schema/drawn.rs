//! Drawn values: the flat keys under which `generate` records each episode's randomised values in the
//! `snakefarm.episode` metadata record, and the type of each, so that `convert` can copy them into typed
//! per-episode columns and `inspect` can show them.
//!
//! A key is `rand.<group>.<name>`; per-camera keys are `rand.camera.<camera>.<name>` and per-distractor keys
//! `rand.scene.distractor.<i>.<name>` (`<i>` from 0). Values are decimal text (f64 in Rust's shortest
//! round-trip form) or a word. A group that is off writes no keys. `schemas/README.md` lists them.

/// How a value is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueType {
    /// A finite decimal number (f64).
    F64,
    /// A non-negative integer (u64).
    U64,
    /// A word from a fixed set.
    Word,
}

impl ValueType {
    /// Whether `text` is a value of this type.
    #[must_use]
    pub fn parses(self, text: &str) -> bool {
        match self {
            ValueType::F64 => text.parse::<f64>().is_ok_and(f64::is_finite),
            ValueType::U64 => text.parse::<u64>().is_ok(),
            ValueType::Word => !text.is_empty() && text.bytes().all(|b| b.is_ascii_lowercase()),
        }
    }
}

/// One row of the key table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct DrawnKey {
    /// The key, with `{camera}` or `{i}` where a camera name or distractor index goes.
    pub pattern: &'static str,
    pub ty: ValueType,
}

/// The prefix of every drawn key.
pub const PREFIX: &str = "rand.";

macro_rules! keys {
    ($($pattern:literal : $ty:ident),* $(,)?) => {
        /// Every drawn key (pattern) and its type.
        pub(crate) const KEYS: &[DrawnKey] = &[$(DrawnKey { pattern: $pattern, ty: ValueType::$ty }),*];
    };
}

keys! {
    "rand.appearance.floor_r": U64, "rand.appearance.floor_g": U64, "rand.appearance.floor_b": U64,
    "rand.appearance.wall_r": U64, "rand.appearance.wall_g": U64, "rand.appearance.wall_b": U64,
    "rand.appearance.body_r": U64, "rand.appearance.body_g": U64, "rand.appearance.body_b": U64,
    "rand.appearance.head_r": U64, "rand.appearance.head_g": U64, "rand.appearance.head_b": U64,
    "rand.appearance.texture": Word,
    "rand.appearance.texture_scale_m": F64,
    "rand.appearance.texture_angle_rad": F64,
    "rand.appearance.texture_contrast": F64,
    "rand.appearance.texture_seed": U64,
    "rand.appearance.brightness": F64,
    "rand.appearance.contrast": F64,
    "rand.appearance.colour_temperature_k": F64,
    "rand.appearance.noise_std": F64,
    "rand.appearance.noise_seed": U64,
    "rand.appearance.blur": F64,
    "rand.camera.{camera}.x_m": F64,
    "rand.camera.{camera}.y_m": F64,
    "rand.camera.{camera}.height_m": F64,
    "rand.camera.{camera}.yaw_rad": F64,
    "rand.camera.{camera}.pitch_rad": F64,
    "rand.camera.{camera}.fov_rad": F64,
    "rand.camera.{camera}.jitter_seed": U64,
    "rand.scene.distractor_count": U64,
    "rand.scene.distractor.{i}.kind": Word,
    "rand.scene.distractor.{i}.x_m": F64,
    "rand.scene.distractor.{i}.y_m": F64,
    "rand.scene.distractor.{i}.yaw_rad": F64,
    "rand.scene.distractor.{i}.half_x_m": F64,
    "rand.scene.distractor.{i}.half_y_m": F64,
    "rand.scene.distractor.{i}.height_m": F64,
    "rand.scene.distractor.{i}.r": U64,
    "rand.scene.distractor.{i}.g": U64,
    "rand.scene.distractor.{i}.b": U64,
    "rand.physics.friction_tangential_n_s_per_m": F64,
    "rand.physics.friction_normal_n_s_per_m": F64,
    "rand.physics.link_mass_kg": F64,
    "rand.physics.joint_stiffness_per_s2": F64,
    "rand.physics.joint_damping_per_s": F64,
}

/// `rand.<group>.<name>`.
#[must_use]
pub fn key(group: &str, name: &str) -> String {
    format!("{PREFIX}{group}.{name}")
}

/// `rand.camera.<camera>.<name>`.
#[must_use]
pub(crate) fn key_camera(camera: &str, name: &str) -> String {
    format!("{PREFIX}camera.{camera}.{name}")
}

/// `rand.scene.distractor.<i>.<name>`.
#[must_use]
pub(crate) fn key_distractor(index: usize, name: &str) -> String {
    format!("{PREFIX}scene.distractor.{index}.{name}")
}

/// The table pattern a concrete key belongs to (the camera name or index replaced by `{camera}` / `{i}`).
#[must_use]
pub(crate) fn pattern_of(key: &str) -> String {
    let camera = format!("{PREFIX}camera.");
    let distractor = format!("{PREFIX}scene.distractor.");
    for (prefix, placeholder) in [(camera, "{camera}"), (distractor, "{i}")] {
        if let Some(rest) = key.strip_prefix(&prefix)
            && let Some((_, name)) = rest.split_once('.')
        {
            return format!("{prefix}{placeholder}.{name}");
        }
    }
    key.to_owned()
}

/// The type of a concrete key, or `None` when it is not a drawn key.
#[must_use]
pub fn value_type(key: &str) -> Option<ValueType> {
    let pattern = pattern_of(key);
    KEYS.iter().find(|k| k.pattern == pattern).map(|k| k.ty)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn concrete_keys_map_to_their_patterns() {
        assert_eq!(
            value_type(&key_camera("head", "fov_rad")),
            Some(ValueType::F64)
        );
        assert_eq!(
            value_type(&key_distractor(3, "kind")),
            Some(ValueType::Word)
        );
        assert_eq!(
            value_type(&key("physics", "link_mass_kg")),
            Some(ValueType::F64)
        );
        assert_eq!(value_type("rand.physics.legs"), None);
        assert_eq!(value_type("config"), None);
        assert!(ValueType::F64.parses("0.25") && !ValueType::F64.parses("inf"));
        assert!(ValueType::U64.parses("18446744073709551615") && !ValueType::U64.parses("-1"));
        assert!(ValueType::Word.parses("checker") && !ValueType::Word.parses(""));
    }
}
