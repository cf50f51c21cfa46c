//! Arena: reads the arena config, writes four fixed wall colliders into a rapier2d world.

use rapier2d::prelude::{
    ColliderBuilder, Group, InteractionGroups, InteractionTestMode, PhysicsWorld, Vector,
};

use super::config::ArenaConfig;

/// Collision group of the walls.
pub(crate) const WALL_GROUP: Group = Group::GROUP_1;
/// Collision group of the snake's links.
pub(crate) const SNAKE_GROUP: Group = Group::GROUP_2;

/// An axis-aligned rectangle in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub min_x_m: f64,
    pub min_y_m: f64,
    pub max_x_m: f64,
    pub max_y_m: f64,
}

impl Rect {
    /// Whether the point lies inside (boundary included).
    #[must_use]
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        (self.min_x_m..=self.max_x_m).contains(&x_m) && (self.min_y_m..=self.max_y_m).contains(&y_m)
    }

    /// The rectangle shrunk by `margin_m` on every side.
    #[must_use]
    pub(crate) fn shrunk(&self, margin_m: f64) -> Rect {
        Rect {
            min_x_m: self.min_x_m + margin_m,
            min_y_m: self.min_y_m + margin_m,
            max_x_m: self.max_x_m - margin_m,
            max_y_m: self.max_y_m - margin_m,
        }
    }
}

/// The walled rectangle, centred on the world origin.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Arena {
    config: ArenaConfig,
}

impl Arena {
    #[must_use]
    pub fn new(config: &ArenaConfig) -> Self {
        Self {
            config: config.clone(),
        }
    }

    /// The floor inside the walls (wall face to wall face).
    #[must_use]
    pub(crate) fn inner(&self) -> Rect {
        let hx = 0.5 * self.config.length_m;
        let hy = 0.5 * self.config.width_m;
        Rect {
            min_x_m: -hx,
            min_y_m: -hy,
            max_x_m: hx,
            max_y_m: hy,
        }
    }

    /// The walls' outer boundary.
    #[must_use]
    pub(crate) fn outer(&self) -> Rect {
        self.inner().shrunk(-self.config.wall_thickness_m)
    }

    /// The four walls as (centre x, centre y, half extent x, half extent y), in metres. The long walls (along x)
    /// cover the corners.
    #[must_use]
    pub(crate) fn wall_boxes(&self) -> [[f64; 4]; 4] {
        let t = self.config.wall_thickness_m;
        let hx = 0.5 * self.config.length_m;
        let hy = 0.5 * self.config.width_m;
        [
            [0.0, hy + 0.5 * t, hx + t, 0.5 * t],
            [0.0, -hy - 0.5 * t, hx + t, 0.5 * t],
            [hx + 0.5 * t, 0.0, 0.5 * t, hy],
            [-hx - 0.5 * t, 0.0, 0.5 * t, hy],
        ]
    }

    /// Inserts the walls as fixed (bodiless) cuboid colliders.
    pub(crate) fn insert_into(&self, world: &mut PhysicsWorld) {
        let groups = InteractionGroups::new(WALL_GROUP, SNAKE_GROUP, InteractionTestMode::And);
        for [x, y, hx, hy] in self.wall_boxes() {
            let collider = ColliderBuilder::cuboid(hx as f32, hy as f32)
                .translation(Vector::new(x as f32, y as f32))
                .friction(0.3)
                .restitution(0.0)
                .collision_groups(groups);
            world.colliders.insert(collider);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walls_surround_the_inner_rectangle() {
        let arena = Arena::new(&ArenaConfig::default());
        let inner = arena.inner();
        assert_eq!(
            (inner.min_x_m, inner.max_x_m, inner.min_y_m, inner.max_y_m),
            (-3.0, 3.0, -2.0, 2.0)
        );
        let outer = arena.outer();
        assert!((outer.max_x_m - 3.1).abs() < 1e-12 && (outer.min_y_m + 2.1).abs() < 1e-12);
        for [x, y, hx, hy] in arena.wall_boxes() {
            // Every wall touches the inner rectangle with one face and stays inside the outer one.
            let touches = (x.abs() - hx - 3.0).abs() < 1e-12 || (y.abs() - hy - 2.0).abs() < 1e-12;
            assert!(touches, "wall at ({x}, {y})");
            assert!(x.abs() + hx <= outer.max_x_m + 1e-12 && y.abs() + hy <= outer.max_y_m + 1e-12);
        }
        let mut world = PhysicsWorld::new();
        arena.insert_into(&mut world);
        assert_eq!(world.colliders.len(), 4);
    }
}
