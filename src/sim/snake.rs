//! Snake: reads the snake config and a start shape, writes capsule links and motorised revolute joints into a
//! rapier2d world; each physics step it applies the anisotropic ground friction and the joint targets, and it
//! reads back link poses and joint angles.

use crate::sim::portable::Portable as _;
use rapier2d::prelude::{
    ColliderBuilder, ImpulseJointHandle, InteractionGroups, InteractionTestMode, JointAxis,
    MotorModel, PhysicsWorld, RevoluteJointBuilder, RigidBodyBuilder, RigidBodyHandle, Vector,
};

use super::arena::{SNAKE_GROUP, WALL_GROUP};
use super::config::SnakeConfig;
use super::gait::wrap_angle;
use crate::schema::frame::Pose2;

/// `world_from_link` of every link for a given head pose and joint angles (head joint first): the chain is
/// built backwards from the head, link i+1 turned by φ_i relative to link i, joined end to end.
pub(crate) fn chain_poses(
    head: Pose2,
    joint_angles_rad: &[f64],
    link_length_m: f64,
    out: &mut Vec<Pose2>,
) {
    out.clear();
    out.push(head);
    let half = 0.5 * link_length_m;
    let mut previous = head;
    for angle in joint_angles_rad {
        let yaw_rad = previous.yaw_rad + angle;
        let next = Pose2 {
            x_m: previous.x_m - half * (previous.yaw_rad.cos_p() + yaw_rad.cos_p()),
            y_m: previous.y_m - half * (previous.yaw_rad.sin_p() + yaw_rad.sin_p()),
            yaw_rad: wrap_angle(yaw_rad),
        };
        out.push(next);
        previous = next;
    }
}

/// The axis-aligned extent (min x, min y, max x, max y) of a chain of capsules.
#[must_use]
pub(crate) fn chain_extent(poses: &[Pose2], link_length_m: f64, radius_m: f64) -> [f64; 4] {
    let half = 0.5 * link_length_m;
    let mut extent = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for pose in poses {
        for sign in [-1.0, 1.0] {
            let x = pose.x_m + sign * half * pose.yaw_rad.cos_p();
            let y = pose.y_m + sign * half * pose.yaw_rad.sin_p();
            extent[0] = extent[0].min(x - radius_m);
            extent[1] = extent[1].min(y - radius_m);
            extent[2] = extent[2].max(x + radius_m);
            extent[3] = extent[3].max(y + radius_m);
        }
    }
    extent
}

/// Friction constants of one link, precomputed in rapier's f32.
#[derive(Debug, Clone, Copy)]
struct Friction {
    c_t: f32,
    c_n: f32,
    /// Coulomb force bounds μ·m·g.
    coulomb_t_n: f32,
    coulomb_n_n: f32,
    /// Coulomb torque bound μ_n·m·g·L/4 (uniform load along the link).
    coulomb_torque_n_m: f32,
    /// Viscous drag torque coefficient c_n·L²/12.
    drag_torque_n_m_s: f32,
    /// Clamp factor η·m/dt and η·I/dt.
    clamp_force_per_m_s: f32,
    clamp_torque_per_rad_s: f32,
}

/// The snake's bodies and joints inside a world.
#[derive(Debug, Clone)]
pub struct Snake {
    links: Vec<RigidBodyHandle>,
    joints: Vec<ImpulseJointHandle>,
    friction: Friction,
    stiffness: f32,
    damping: f32,
    limit_rad: f64,
}

impl Snake {
    /// Inserts the links at `poses` (head first, e.g. from [`chain_poses`]) at rest, and the joints whose
    /// motors start at the angles the poses have.
    pub(crate) fn insert_into(
        world: &mut PhysicsWorld,
        config: &SnakeConfig,
        poses: &[Pose2],
        dt_s: f64,
    ) -> Snake {
        let length = config.link_length_m as f32;
        let radius = config.link_radius_m as f32;
        let half_segment = (0.5 * length - radius).max(0.0);
        let filter = if config.self_collision {
            WALL_GROUP | SNAKE_GROUP
        } else {
            WALL_GROUP
        };
        let groups = InteractionGroups::new(SNAKE_GROUP, filter, InteractionTestMode::And);
        let links: Vec<RigidBodyHandle> = poses
            .iter()
            .map(|pose| {
                let body = RigidBodyBuilder::dynamic()
                    .translation(Vector::new(pose.x_m as f32, pose.y_m as f32))
                    .rotation(pose.yaw_rad as f32)
                    .can_sleep(false);
                let handle = world.bodies.insert(body);
                let collider = ColliderBuilder::capsule_x(half_segment, radius)
                    .mass(config.link_mass_kg as f32)
                    .friction(0.3)
                    .restitution(0.0)
                    .collision_groups(groups);
                world
                    .colliders
                    .insert_with_parent(collider, handle, &mut world.bodies);
                handle
            })
            .collect();
        let stiffness = config.joint_stiffness_per_s2 as f32;
        let damping = config.joint_damping_per_s as f32;
        let limit = config.joint_limit_rad as f32;
        let joints = links
            .windows(2)
            .zip(poses.windows(2))
            .map(|(pair, pose_pair)| {
                let angle = wrap_angle(pose_pair[1].yaw_rad - pose_pair[0].yaw_rad) as f32;
                let joint = RevoluteJointBuilder::new()
                    .local_anchor1(Vector::new(-0.5 * length, 0.0))
                    .local_anchor2(Vector::new(0.5 * length, 0.0))
                    .contacts_enabled(false)
                    .limits([-limit, limit])
                    .motor_model(MotorModel::AccelerationBased)
                    .motor_position(angle, stiffness, damping);
                world.impulse_joints.insert(pair[0], pair[1], joint, true)
            })
            .collect();
        let mass = config.link_mass_kg;
        let inertia = mass * config.link_length_m * config.link_length_m / 12.0;
        let g = config.gravity_m_per_s2;
        let friction = Friction {
            c_t: config.friction_tangential_n_s_per_m as f32,
            c_n: config.friction_normal_n_s_per_m as f32,
            coulomb_t_n: (config.coulomb_tangential * mass * g) as f32,
            coulomb_n_n: (config.coulomb_normal * mass * g) as f32,
            coulomb_torque_n_m: (config.coulomb_normal * mass * g * config.link_length_m / 4.0)
                as f32,
            drag_torque_n_m_s: (config.friction_normal_n_s_per_m
                * config.link_length_m
                * config.link_length_m
                / 12.0) as f32,
            clamp_force_per_m_s: (config.coulomb_clamp * mass / dt_s) as f32,
            clamp_torque_per_rad_s: (config.coulomb_clamp * inertia / dt_s) as f32,
        };
        Snake {
            links,
            joints,
            friction,
            stiffness,
            damping,
            limit_rad: config.joint_limit_rad,
        }
    }

    /// Number of links.
    #[must_use]
    pub(crate) fn link_count(&self) -> usize {
        self.links.len()
    }

    /// Replaces last step's ground friction with the friction for the current velocities: in the link frame
    /// (t along, n across) F = −c_t(v·t)t − c_n(v·n)n plus clamped Coulomb terms, and a drag torque.
    /// Clears forces and torques first (rapier keeps both until cleared, and `reset_forces` keeps torques).
    pub(crate) fn apply_ground_friction(&self, world: &mut PhysicsWorld) {
        let fr = self.friction;
        // A Coulomb term opposing `slip`, never more than what stops the slip within one step.
        let coulomb = |slip: f32, bound: f32, clamp: f32| -> f32 {
            -slip.signum() * bound.min(clamp * slip.abs())
        };
        for &handle in &self.links {
            let body = &mut world.bodies[handle];
            body.reset_forces(false);
            body.reset_torques(false);
            let rotation = *body.rotation();
            let along = Vector::new(rotation.cos(), rotation.sin());
            let across = Vector::new(-along.y, along.x);
            let velocity = body.linvel();
            let spin = body.angvel();
            let (v_along, v_across) = (velocity.dot(along), velocity.dot(across));
            let force_along =
                -fr.c_t * v_along + coulomb(v_along, fr.coulomb_t_n, fr.clamp_force_per_m_s);
            let force_across =
                -fr.c_n * v_across + coulomb(v_across, fr.coulomb_n_n, fr.clamp_force_per_m_s);
            let torque = -fr.drag_torque_n_m_s * spin
                + coulomb(spin, fr.coulomb_torque_n_m, fr.clamp_torque_per_rad_s);
            body.add_force(along * force_along + across * force_across, false);
            body.add_torque(torque, false);
        }
    }

    /// Sets the motor target (angle, angular rate) of every joint, head joint first. Angles are clamped to
    /// the joint limit.
    pub(crate) fn set_joint_targets(
        &self,
        world: &mut PhysicsWorld,
        targets: impl Iterator<Item = (f64, f64)>,
    ) {
        for (&handle, (angle_rad, rate_rad_per_s)) in self.joints.iter().zip(targets) {
            let angle = angle_rad.clamp(-self.limit_rad, self.limit_rad) as f32;
            if let Some(joint) = world.impulse_joints.get_mut(handle, false) {
                joint.data.set_motor(
                    JointAxis::AngX,
                    angle,
                    rate_rad_per_s as f32,
                    self.stiffness,
                    self.damping,
                );
            }
        }
    }

    /// `world_from_link` of link `index` (head 0).
    #[must_use]
    pub(crate) fn link_pose(&self, world: &PhysicsWorld, index: usize) -> Pose2 {
        let body = &world.bodies[self.links[index]];
        let translation = body.translation();
        Pose2 {
            x_m: f64::from(translation.x),
            y_m: f64::from(translation.y),
            yaw_rad: f64::from(body.rotation().angle()),
        }
    }

    /// Writes every link pose (head first) into `out`, reusing its allocation.
    pub(crate) fn link_poses_into(&self, world: &PhysicsWorld, out: &mut Vec<Pose2>) {
        out.clear();
        out.extend((0..self.links.len()).map(|i| self.link_pose(world, i)));
    }

    /// Writes the measured joint angles (head joint first; yaw of link i+1 relative to link i) into `out`.
    pub(crate) fn joint_angles_into(&self, world: &PhysicsWorld, out: &mut Vec<f64>) {
        out.clear();
        out.extend(self.links.windows(2).map(|pair| {
            let parent = world.bodies[pair[0]].rotation();
            let child = world.bodies[pair[1]].rotation();
            f64::from((parent.inverse() * *child).angle())
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_straight_chain_runs_backwards_from_the_head() {
        let mut poses = Vec::new();
        let head = Pose2 {
            x_m: 1.0,
            y_m: 2.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        chain_poses(head, &[0.0, 0.0], 0.2, &mut poses);
        assert_eq!(poses.len(), 3);
        assert!((poses[2].x_m - 1.0).abs() < 1e-12 && (poses[2].y_m - 1.6).abs() < 1e-12);
        let extent = chain_extent(&poses, 0.2, 0.05);
        let expected = [0.95, 1.45, 1.05, 2.15];
        for (got, want) in extent.iter().zip(expected) {
            assert!((got - want).abs() < 1e-12, "{extent:?}");
        }
    }

    #[test]
    fn chain_joints_meet_end_to_end() {
        let mut poses = Vec::new();
        let head = Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.3,
        };
        chain_poses(head, &[0.4, -0.7, 1.0], 0.25, &mut poses);
        for pair in poses.windows(2) {
            let back = (
                pair[0].x_m - 0.125 * pair[0].yaw_rad.cos_p(),
                pair[0].y_m - 0.125 * pair[0].yaw_rad.sin_p(),
            );
            let front = (
                pair[1].x_m + 0.125 * pair[1].yaw_rad.cos_p(),
                pair[1].y_m + 0.125 * pair[1].yaw_rad.sin_p(),
            );
            assert!((back.0 - front.0).hypot_p(back.1 - front.1) < 1e-12);
        }
        assert!((poses[3].yaw_rad - (0.3 + 0.4 - 0.7 + 1.0)).abs() < 1e-12);
    }
}
