//! Scene: reads the scene ranges, the arena and the snake's start pose, writes static distractor objects
//! (boxes and cylinders) placed so that the start pose is free, and inserts them as fixed rapier colliders the
//! snake collides with.

use crate::sim::portable::Portable as _;
use rand::Rng;
use rapier2d::prelude::{
    ColliderBuilder, InteractionGroups, InteractionTestMode, PhysicsWorld, Vector,
};

use super::arena::{Rect, SNAKE_GROUP, WALL_GROUP};
use super::domain::SceneRanges;
use crate::schema::frame::Pose2;

/// Placement attempts per object before it is left out.
const PLACEMENT_TRIES: u32 = 200;
/// Smallest gap between two objects, and between an object and a wall.
const OBJECT_GAP_M: f64 = 0.1;

/// The shape of a distractor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DistractorKind {
    /// A cuboid with half extents `half_x_m` × `half_y_m` in its own frame, turned by `yaw_rad`.
    Box,
    /// An upright cylinder of radius `half_x_m`.
    Cylinder,
}

impl DistractorKind {
    /// The spelling in the episode metadata.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            DistractorKind::Box => "box",
            DistractorKind::Cylinder => "cylinder",
        }
    }
}

/// One static object on the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distractor {
    pub kind: DistractorKind,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub half_x_m: f64,
    pub half_y_m: f64,
    pub height_m: f64,
    pub rgb: [u8; 3],
}

impl Distractor {
    /// Radius of the smallest disc about the centre that holds the footprint.
    #[must_use]
    pub(crate) fn bounding_radius_m(&self) -> f64 {
        match self.kind {
            DistractorKind::Box => self.half_x_m.hypot_p(self.half_y_m),
            DistractorKind::Cylinder => self.half_x_m,
        }
    }

    /// Inserts the object as a fixed (bodiless) collider in the walls' collision group.
    pub(crate) fn insert_into(&self, world: &mut PhysicsWorld) {
        let groups = InteractionGroups::new(WALL_GROUP, SNAKE_GROUP, InteractionTestMode::And);
        let builder = match self.kind {
            DistractorKind::Box => {
                ColliderBuilder::cuboid(self.half_x_m as f32, self.half_y_m as f32)
            }
            DistractorKind::Cylinder => ColliderBuilder::ball(self.half_x_m as f32),
        };
        let collider = builder
            .translation(Vector::new(self.x_m as f32, self.y_m as f32))
            .rotation(self.yaw_rad as f32)
            .friction(0.3)
            .restitution(0.0)
            .collision_groups(groups);
        world.colliders.insert(collider);
    }
}

/// Distance from a point to the nearest capsule of a chain (negative inside one).
#[must_use]
pub(crate) fn distance_to_chain_m(
    x_m: f64,
    y_m: f64,
    poses: &[Pose2],
    link_length_m: f64,
    radius_m: f64,
) -> f64 {
    let half = 0.5 * link_length_m;
    poses
        .iter()
        .map(|pose| {
            let (sin, cos) = pose.yaw_rad.sin_cos_p();
            let along = ((x_m - pose.x_m) * cos + (y_m - pose.y_m) * sin).clamp(-half, half);
            let (px, py) = (pose.x_m + along * cos, pose.y_m + along * sin);
            (x_m - px).hypot_p(y_m - py) - radius_m
        })
        .fold(f64::INFINITY, f64::min)
}

fn uniform(rng: &mut impl Rng, [lo, hi]: [f64; 2]) -> f64 {
    lo + rng.random::<f64>() * (hi - lo)
}

/// Draws the objects: the count, then per object its kind, size, height, yaw, colour and a position inside
/// `floor` that keeps `clearance_m` from the start chain and a gap from the walls and earlier objects. An
/// object that finds no place in [`PLACEMENT_TRIES`] draws is left out (the metadata records those placed).
pub fn place(
    ranges: &SceneRanges,
    floor: Rect,
    start: &[Pose2],
    link_length_m: f64,
    link_radius_m: f64,
    rng: &mut impl Rng,
) -> Vec<Distractor> {
    let count = rng.random_range(ranges.count[0]..=ranges.count[1]);
    let mut placed: Vec<Distractor> = Vec::with_capacity(count as usize);
    for _ in 0..count {
        let kind = if rng.random::<f64>() < ranges.cylinder_fraction {
            DistractorKind::Cylinder
        } else {
            DistractorKind::Box
        };
        let half_x_m = uniform(rng, ranges.size_m);
        let half_y_m = match kind {
            DistractorKind::Box => uniform(rng, ranges.size_m),
            DistractorKind::Cylinder => half_x_m,
        };
        let height_m = uniform(rng, ranges.height_m);
        let yaw_rad = uniform(rng, [-std::f64::consts::PI, std::f64::consts::PI]);
        let rgb = [0; 3].map(|_: u8| rng.random_range(40..=230));
        let mut object = Distractor {
            kind,
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad,
            half_x_m,
            half_y_m,
            height_m,
            rgb,
        };
        let radius_m = object.bounding_radius_m();
        let room = floor.shrunk(radius_m + OBJECT_GAP_M);
        if room.min_x_m >= room.max_x_m || room.min_y_m >= room.max_y_m {
            continue;
        }
        for _ in 0..PLACEMENT_TRIES {
            let x_m = uniform(rng, [room.min_x_m, room.max_x_m]);
            let y_m = uniform(rng, [room.min_y_m, room.max_y_m]);
            let free_of_snake = distance_to_chain_m(x_m, y_m, start, link_length_m, link_radius_m)
                > radius_m + ranges.clearance_m;
            let free_of_others = placed.iter().all(|o| {
                (o.x_m - x_m).hypot_p(o.y_m - y_m) > o.bounding_radius_m() + radius_m + OBJECT_GAP_M
            });
            if free_of_snake && free_of_others {
                object.x_m = x_m;
                object.y_m = y_m;
                placed.push(object);
                break;
            }
        }
    }
    placed
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::sim::arena::Arena;
    use crate::sim::config::ArenaConfig;

    #[test]
    fn objects_keep_clear_of_the_start_pose_the_walls_and_each_other() {
        let floor = Arena::new(&ArenaConfig::default()).inner();
        let start: Vec<Pose2> = (0..9)
            .map(|i| Pose2 {
                x_m: 0.8 - 0.2 * f64::from(i),
                y_m: 0.1,
                yaw_rad: 0.0,
            })
            .collect();
        let ranges = SceneRanges {
            count: [8, 8],
            ..SceneRanges::default()
        };
        for seed in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let objects = place(&ranges, floor, &start, 0.2, 0.05, &mut rng);
            assert_eq!(objects.len(), 8, "seed {seed}");
            for (i, o) in objects.iter().enumerate() {
                let r = o.bounding_radius_m();
                let d = distance_to_chain_m(o.x_m, o.y_m, &start, 0.2, 0.05);
                assert!(d > r + ranges.clearance_m, "seed {seed}: {o:?} at {d} m");
                assert!(floor.shrunk(r).contains(o.x_m, o.y_m), "{o:?}");
                for p in &objects[..i] {
                    assert!((o.x_m - p.x_m).hypot_p(o.y_m - p.y_m) > r + p.bounding_radius_m());
                }
            }
        }
    }

    #[test]
    fn chain_distance_is_zero_on_the_surface() {
        let chain = [Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        }];
        assert!((distance_to_chain_m(0.0, 0.05, &chain, 0.2, 0.05)).abs() < 1e-12);
        assert!((distance_to_chain_m(0.3, 0.0, &chain, 0.2, 0.05) - 0.15).abs() < 1e-12);
    }

    #[test]
    fn objects_become_colliders() {
        let mut world = PhysicsWorld::new();
        let object = Distractor {
            kind: DistractorKind::Cylinder,
            x_m: 1.0,
            y_m: 0.5,
            yaw_rad: 0.0,
            half_x_m: 0.2,
            half_y_m: 0.2,
            height_m: 0.3,
            rgb: [1, 2, 3],
        };
        object.insert_into(&mut world);
        assert_eq!(world.colliders.len(), 1);
    }
}
