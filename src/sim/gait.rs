//! Gait and commands: reads the gait config, the head position and body heading, writes joint targets
//! (serpenoid + steering offset) and the [`GaitCommand`] toward a random waypoint.

use crate::sim::portable::Portable as _;
use std::f64::consts::PI;

use rand::Rng;

use super::arena::Rect;
use super::config::GaitConfig;
use crate::schema::frame::GaitCommand;

/// Beyond this heading error (rad) the turn direction of the previous command is kept, so a waypoint straight
/// behind the snake does not make the offset flip sign every frame.
const KEEP_TURN_DIRECTION_RAD: f64 = 5.0 * PI / 6.0;
/// Rejection-sampling attempts for a waypoint far enough from the head.
const WAYPOINT_TRIES: u32 = 64;

/// Wraps an angle to (−π, π].
#[must_use]
pub(crate) fn wrap_angle(angle_rad: f64) -> f64 {
    let wrapped = (angle_rad + PI).rem_euclid(2.0 * PI) - PI;
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// The serpenoid joint target of joint `joint_index` (head joint 0) at time `t_s`:
/// (φ_i, dφ_i/dt) with φ_i = A·sin(ωt − i·β) + offset.
#[must_use]
pub(crate) fn serpenoid(command: &GaitCommand, t_s: f64, joint_index: usize) -> (f64, f64) {
    let phase =
        command.angular_frequency_rad_per_s * t_s - joint_index as f64 * command.phase_lag_rad;
    let (sin, cos) = phase.sin_cos_p();
    (
        command.amplitude_rad * sin + command.offset_rad,
        command.amplitude_rad * command.angular_frequency_rad_per_s * cos,
    )
}

/// The mean heading of a chain of links: the circular mean of their yaws. Over about one body wave it cancels
/// the serpenoid's oscillation and points where the snake is going.
#[must_use]
pub(crate) fn body_heading_rad(yaws_rad: impl IntoIterator<Item = f64>) -> f64 {
    let (sin, cos) = yaws_rad
        .into_iter()
        .fold((0.0, 0.0), |(s, c), yaw| (s + yaw.sin_p(), c + yaw.cos_p()));
    sin.atan2_p(cos)
}

/// Picks waypoints and turns the heading error toward the current one into a steering offset.
#[derive(Debug, Clone)]
pub(crate) struct Commander {
    config: GaitConfig,
    /// Where waypoints are drawn: the arena floor minus the wall margin.
    area: Rect,
    /// Discs (x, y, radius) a waypoint keeps `waypoint_reached_m` away from: the distractor objects.
    keep_out: Vec<(f64, f64, f64)>,
    command: GaitCommand,
    /// When the current waypoint was drawn.
    waypoint_start_s: f64,
}

impl Commander {
    /// A commander with a first waypoint drawn from `rng`, and the command for the start pose.
    pub fn new(
        config: &GaitConfig,
        floor: Rect,
        keep_out: Vec<(f64, f64, f64)>,
        head_xy_m: (f64, f64),
        body_heading_rad: f64,
        rng: &mut impl Rng,
    ) -> Self {
        let mut commander = Self {
            config: config.clone(),
            area: floor.shrunk(config.waypoint_wall_margin_m),
            keep_out,
            command: GaitCommand {
                amplitude_rad: config.amplitude_rad,
                angular_frequency_rad_per_s: config.angular_frequency_rad_per_s,
                phase_lag_rad: config.phase_lag_rad,
                ..GaitCommand::default()
            },
            waypoint_start_s: 0.0,
        };
        let (x, y) = commander.draw_waypoint(head_xy_m, rng);
        commander.command.target_x_m = x;
        commander.command.target_y_m = y;
        commander.steer(head_xy_m, body_heading_rad);
        commander
    }

    /// The command in effect.
    #[must_use]
    pub fn command(&self) -> &GaitCommand {
        &self.command
    }

    #[cfg(test)]
    /// Overrides the steering: a fixed offset with no waypoint logic (for tests and scripted runs).
    pub(crate) fn set_fixed_offset(&mut self, offset_rad: f64) {
        self.config.steering_gain = 0.0;
        self.command.offset_rad = offset_rad;
    }

    /// Updates the command at time `t_s`: a new waypoint on arrival or timeout, then the steering offset.
    pub fn update(
        &mut self,
        t_s: f64,
        head_xy_m: (f64, f64),
        body_heading_rad: f64,
        rng: &mut impl Rng,
    ) {
        let distance_m =
            (self.command.target_x_m - head_xy_m.0).hypot_p(self.command.target_y_m - head_xy_m.1);
        let timed_out = t_s - self.waypoint_start_s >= self.config.waypoint_timeout_s;
        if distance_m <= self.config.waypoint_reached_m || timed_out {
            let (x, y) = self.draw_waypoint(head_xy_m, rng);
            self.command.target_x_m = x;
            self.command.target_y_m = y;
            self.command.waypoint_index += 1;
            self.waypoint_start_s = t_s;
        }
        self.steer(head_xy_m, body_heading_rad);
    }

    /// Heading error toward the waypoint and the offset it asks for: offset = clamp(−k·error). A positive
    /// offset bends every joint the same way and turns the snake clockwise, so a target to the left
    /// (positive error) needs a negative offset.
    fn steer(&mut self, head_xy_m: (f64, f64), body_heading_rad: f64) {
        let bearing_rad =
            (self.command.target_y_m - head_xy_m.1).atan2_p(self.command.target_x_m - head_xy_m.0);
        let mut error_rad = wrap_angle(bearing_rad - body_heading_rad);
        let previous = self.command.offset_rad;
        if error_rad.abs() > KEEP_TURN_DIRECTION_RAD
            && previous != 0.0
            && (previous > 0.0) == (error_rad > 0.0)
        {
            // Keep turning the way we were: the error is near ±π and its sign is noise.
            error_rad = -error_rad.signum() * (2.0 * PI - error_rad.abs());
        }
        self.command.heading_error_rad = error_rad;
        if self.config.steering_gain > 0.0 {
            let max = self.config.max_offset_rad;
            self.command.offset_rad = (-self.config.steering_gain * error_rad).clamp(-max, max);
        }
    }

    /// A uniform point of the waypoint area at least `waypoint_min_distance_m` from the head and clear of the
    /// keep-out discs (the farthest clear point of the tries if none is far enough).
    fn draw_waypoint(&self, head_xy_m: (f64, f64), rng: &mut impl Rng) -> (f64, f64) {
        let mut best = (0.0, 0.0);
        let mut best_distance_m = f64::NEG_INFINITY;
        for _ in 0..WAYPOINT_TRIES {
            let x =
                self.area.min_x_m + rng.random::<f64>() * (self.area.max_x_m - self.area.min_x_m);
            let y =
                self.area.min_y_m + rng.random::<f64>() * (self.area.max_y_m - self.area.min_y_m);
            let blocked = self.keep_out.iter().any(|&(ox, oy, radius_m)| {
                (x - ox).hypot_p(y - oy) < radius_m + self.config.waypoint_reached_m
            });
            if blocked {
                continue;
            }
            let distance_m = (x - head_xy_m.0).hypot_p(y - head_xy_m.1);
            if distance_m >= self.config.waypoint_min_distance_m {
                return (x, y);
            }
            if distance_m > best_distance_m {
                best = (x, y);
                best_distance_m = distance_m;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::sim::arena::Arena;
    use crate::sim::config::ArenaConfig;

    #[test]
    fn wrap_angle_stays_in_half_open_range() {
        for (input, expected) in [
            (0.0, 0.0),
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (0.5 - 4.0 * PI, 0.5),
            (-1.0, -1.0),
        ] {
            assert!(
                (wrap_angle(input) - expected).abs() < 1e-12,
                "{input} → {}",
                wrap_angle(input)
            );
        }
    }

    #[test]
    fn serpenoid_lags_along_the_body() {
        let command = GaitCommand {
            amplitude_rad: 0.5,
            angular_frequency_rad_per_s: 2.0,
            phase_lag_rad: 0.7,
            offset_rad: 0.1,
            ..GaitCommand::default()
        };
        let (head, head_rate) = serpenoid(&command, 0.0, 0);
        assert!((head - 0.1).abs() < 1e-12 && (head_rate - 1.0).abs() < 1e-12);
        // Joint 2 does at t what joint 0 did 2·β/ω earlier.
        let (j2, _) = serpenoid(&command, 1.0, 2);
        let (j0, _) = serpenoid(&command, 1.0 - 2.0 * 0.7 / 2.0, 0);
        assert!((j2 - j0).abs() < 1e-12);
    }

    #[test]
    fn body_heading_is_the_circular_mean() {
        assert!((body_heading_rad([0.3, -0.3, 0.3, -0.3]) - 0.0).abs() < 1e-12);
        assert!((body_heading_rad([PI - 0.1, -PI + 0.1]).abs() - PI).abs() < 1e-9);
        assert!((body_heading_rad([1.0, 1.2, 1.4]) - 1.2).abs() < 1e-3);
    }

    fn commander(seed: u64) -> (Commander, ChaCha8Rng) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let floor = Arena::new(&ArenaConfig::default()).inner();
        let commander = Commander::new(
            &GaitConfig::default(),
            floor,
            Vec::new(),
            (0.0, 0.0),
            0.0,
            &mut rng,
        );
        (commander, rng)
    }

    #[test]
    fn steering_turns_toward_the_waypoint() {
        let (mut commander, mut rng) = commander(1);
        let config = GaitConfig::default();
        // Put the target straight to the left of a snake heading +x: positive error, negative offset.
        commander.command.target_x_m = 0.0;
        commander.command.target_y_m = 1.5;
        commander.update(1.0, (0.0, 0.0), 0.0, &mut rng);
        assert!((commander.command().heading_error_rad - PI / 2.0).abs() < 1e-12);
        assert!((commander.command().offset_rad + config.max_offset_rad).abs() < 1e-12);
        // Small error to the right: proportional positive offset.
        commander.update(1.1, (0.0, 0.0), 1.5f64.atan2_p(0.0) + 0.1, &mut rng);
        assert!((commander.command().offset_rad - config.steering_gain * 0.1).abs() < 1e-9);
        assert_eq!(commander.command().waypoint_index, 0);
    }

    #[test]
    fn a_target_behind_keeps_the_turn_direction() {
        let (mut commander, mut rng) = commander(2);
        commander.command.offset_rad = 0.0;
        commander.command.target_x_m = -1.5;
        commander.command.target_y_m = 0.01;
        commander.update(1.0, (0.0, 0.0), 0.0, &mut rng);
        let first = commander.command().offset_rad;
        assert!(
            first < 0.0,
            "target slightly left behind: turn left, got {first}"
        );
        // Noise puts the target slightly right behind: keep turning left.
        commander.command.target_y_m = -0.01;
        commander.update(1.05, (0.0, 0.0), 0.0, &mut rng);
        assert!(commander.command().offset_rad < 0.0);
        assert!(commander.command().heading_error_rad > PI);
    }

    #[test]
    fn new_waypoint_on_arrival_and_on_timeout() {
        let (mut commander, mut rng) = commander(3);
        let config = GaitConfig::default();
        let area = Arena::new(&ArenaConfig::default())
            .inner()
            .shrunk(config.waypoint_wall_margin_m);
        let first = (
            commander.command().target_x_m,
            commander.command().target_y_m,
        );
        assert!(area.contains(first.0, first.1));
        assert!(first.0.hypot_p(first.1) >= config.waypoint_min_distance_m);
        // Arrival.
        commander.update(2.0, first, 0.0, &mut rng);
        let second = (
            commander.command().target_x_m,
            commander.command().target_y_m,
        );
        assert_eq!(commander.command().waypoint_index, 1);
        assert!(area.contains(second.0, second.1));
        assert!((second.0 - first.0).hypot_p(second.1 - first.1) >= config.waypoint_min_distance_m);
        // Not yet timed out, far away: same waypoint.
        commander.update(
            2.0 + config.waypoint_timeout_s - 0.5,
            (10.0, 10.0),
            0.0,
            &mut rng,
        );
        assert_eq!(commander.command().waypoint_index, 1);
        // Timed out.
        commander.update(2.0 + config.waypoint_timeout_s, (10.0, 10.0), 0.0, &mut rng);
        assert_eq!(commander.command().waypoint_index, 2);
    }

    #[test]
    fn waypoints_are_deterministic_per_seed() {
        let a = commander(7).0.command().to_owned();
        let b = commander(7).0.command().to_owned();
        let c = commander(8).0.command().to_owned();
        assert_eq!(a, b);
        assert_ne!((a.target_x_m, a.target_y_m), (c.target_x_m, c.target_y_m));
    }
}
