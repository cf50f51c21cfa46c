//! Episode: reads a validated config and a seed, writes one rapier2d world (arena + snake) stepped frame by
//! frame, and the [`FrameState`] of each frame.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::{PhysicsWorld, Vector};

use super::arena::Arena;
use super::config::SimConfig;
use super::error::SimError;
use super::gait::{Commander, body_heading_rad, serpenoid};
use super::scene::Distractor;
use super::snake::{Snake, chain_extent, chain_poses};
pub use crate::schema::frame::{FrameState, GaitCommand, Pose2};

/// One simulated episode: a world, a snake, and the commander steering it to random waypoints.
pub struct Episode {
    config: SimConfig,
    world: PhysicsWorld,
    snake: Snake,
    commander: Commander,
    rng: ChaCha8Rng,
    frame_index: u64,
    /// Physics steps taken since t = 0.
    step_index: u64,
    steps_per_frame: u32,
    /// Reused buffer of link yaws for the body heading.
    scratch_poses: Vec<Pose2>,
}

impl std::fmt::Debug for Episode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode")
            .field("frame_index", &self.frame_index)
            .field("links", &self.snake.link_count())
            .field("command", self.commander.command())
            .finish_non_exhaustive()
    }
}

/// The start pose (every link, head first) that [`Episode::new`] draws from `seed`: heading and position
/// drawn fully inside the arena, in the shape of the t = 0 gait targets. `config` must be valid.
#[must_use]
pub(crate) fn start_poses(config: &SimConfig, seed: u64) -> Vec<Pose2> {
    draw_start(config, &mut ChaCha8Rng::seed_from_u64(seed))
}

/// Draws the start pose: the first draws of the episode's stream.
fn draw_start(config: &SimConfig, rng: &mut ChaCha8Rng) -> Vec<Pose2> {
    let floor = Arena::new(&config.arena).inner();
    let s = &config.snake;
    let joints = s.links as usize - 1;
    // Heading first; the first command's offset depends on the waypoint, which depends on the position, so
    // the start shape uses the pure serpenoid at t = 0 and the offset is eased in by the joint motors.
    let yaw_rad = rng.random::<f64>() * std::f64::consts::TAU - std::f64::consts::PI;
    let command = GaitCommand {
        amplitude_rad: config.gait.amplitude_rad,
        angular_frequency_rad_per_s: config.gait.angular_frequency_rad_per_s,
        phase_lag_rad: config.gait.phase_lag_rad,
        offset_rad: 0.0,
        ..GaitCommand::default()
    };
    let angles: Vec<f64> = (0..joints).map(|i| serpenoid(&command, 0.0, i).0).collect();
    let mut poses = Vec::with_capacity(s.links as usize);
    let head = Pose2 {
        x_m: 0.0,
        y_m: 0.0,
        yaw_rad,
    };
    chain_poses(head, &angles, s.link_length_m, &mut poses);
    let [min_x, min_y, max_x, max_y] = chain_extent(&poses, s.link_length_m, s.link_radius_m);
    let room = floor.shrunk(config.arena.start_margin_m);
    // validate() guarantees the straight snake fits across the room in any direction, so both spans are ≥ 0.
    let shift_x = room.min_x_m - min_x
        + rng.random::<f64>() * ((room.max_x_m - room.min_x_m) - (max_x - min_x)).max(0.0);
    let shift_y = room.min_y_m - min_y
        + rng.random::<f64>() * ((room.max_y_m - room.min_y_m) - (max_y - min_y)).max(0.0);
    for pose in &mut poses {
        pose.x_m += shift_x;
        pose.y_m += shift_y;
    }
    poses
}

impl Episode {
    /// A new world: arena walls as real colliders, the snake at a random start pose (heading and position drawn
    /// from `seed`, fully inside the arena, already in the shape of its t = 0 gait targets), first waypoint drawn
    /// from `seed`. Same config + seed → bit-identical states.
    pub fn new(config: &SimConfig, seed: u64) -> Result<Episode, SimError> {
        Self::in_scene(config, seed, &[])
    }

    /// Like [`Episode::new`], with static distractor objects as colliders the snake collides with (placed by
    /// the caller so that the start pose is free: `scene::place`); waypoints are drawn away from them.
    pub(crate) fn in_scene(
        config: &SimConfig,
        seed: u64,
        distractors: &[Distractor],
    ) -> Result<Episode, SimError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let arena = Arena::new(&config.arena);
        let floor = arena.inner();
        let s = &config.snake;
        let poses = draw_start(config, &mut rng);

        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        world.integration_parameters.dt = config.physics.dt_s as f32;
        world.integration_parameters.num_solver_iterations = config.physics.substeps as usize;
        arena.insert_into(&mut world);
        for object in distractors {
            object.insert_into(&mut world);
        }
        let snake = Snake::insert_into(&mut world, s, &poses, config.physics.dt_s);

        let heading = body_heading_rad(poses.iter().map(|p| p.yaw_rad));
        let keep_out: Vec<(f64, f64, f64)> = distractors
            .iter()
            .map(|o| (o.x_m, o.y_m, o.bounding_radius_m() + s.link_radius_m))
            .collect();
        let commander = Commander::new(
            &config.gait,
            floor,
            keep_out,
            (poses[0].x_m, poses[0].y_m),
            heading,
            &mut rng,
        );
        Ok(Episode {
            config: config.clone(),
            world,
            snake,
            commander,
            rng,
            frame_index: 0,
            step_index: 0,
            steps_per_frame: config.steps_per_frame(),
            scratch_poses: poses,
        })
    }

    /// The config this episode runs.
    #[must_use]
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The current frame number (0 before the first advance).
    #[must_use]
    pub fn frame_index(&self) -> u64 {
        self.frame_index
    }

    /// Simulation time of the current frame.
    #[must_use]
    pub fn sim_time_ns(&self) -> u64 {
        self.frame_index * self.config.frame_period_ns()
    }

    /// The command in effect from the current frame on.
    #[must_use]
    pub fn command(&self) -> &GaitCommand {
        self.commander.command()
    }

    #[cfg(test)]
    /// Replaces waypoint steering by a fixed offset on every joint (for scripted runs and tests).
    pub(crate) fn set_fixed_offset(&mut self, offset_rad: f64) {
        self.commander.set_fixed_offset(offset_rad);
    }

    /// The state at the current frame (frame 0 is the start pose at t = 0, before any step).
    #[must_use]
    pub fn state(&self) -> FrameState {
        let mut out = FrameState::default();
        self.state_into(&mut out);
        out
    }

    /// Like [`Episode::state`] but reuses the vectors of `out`.
    pub fn state_into(&self, out: &mut FrameState) {
        out.frame_index = self.frame_index;
        out.sim_time_ns = self.sim_time_ns();
        self.snake.link_poses_into(&self.world, &mut out.links);
        self.snake
            .joint_angles_into(&self.world, &mut out.joint_angles_rad);
        out.command = *self.commander.command();
    }

    /// Advances physics by one frame period (steps_per_frame physics steps, joint targets updated every step),
    /// then updates the command (new waypoint on arrival or timeout, steering offset) for the next frame.
    pub fn advance_frame(&mut self) {
        let dt_s = self.config.physics.dt_s;
        for _ in 0..self.steps_per_frame {
            let t_s = self.step_index as f64 * dt_s;
            let command = *self.commander.command();
            // The motor target is where the joint should be at the end of this step.
            let joints = self.snake.link_count() - 1;
            self.snake.set_joint_targets(
                &mut self.world,
                (0..joints).map(|i| serpenoid(&command, t_s + dt_s, i)),
            );
            self.snake.apply_ground_friction(&mut self.world);
            self.world.step();
            self.step_index += 1;
        }
        self.frame_index += 1;
        self.snake
            .link_poses_into(&self.world, &mut self.scratch_poses);
        let head = self.scratch_poses[0];
        let heading = body_heading_rad(self.scratch_poses.iter().map(|p| p.yaw_rad));
        let t_s = self.step_index as f64 * dt_s;
        self.commander
            .update(t_s, (head.x_m, head.y_m), heading, &mut self.rng);
    }
}

#[cfg(test)]
#[path = "episode_tests.rs"]
mod tests;
