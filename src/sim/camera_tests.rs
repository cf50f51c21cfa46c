//! Camera tests: image size, background colours, where the snake is drawn.

use super::*;
use crate::sim::episode::Episode;

fn pixel(rgb: &[u8], width_px: u32, col: f64, row: f64) -> [u8; 3] {
    let (col, row) = (col.round() as usize, row.round() as usize);
    let i = (row * width_px as usize + col) * 3;
    [rgb[i], rgb[i + 1], rgb[i + 2]]
}

/// A straight snake lying along +x with its head at `head_x_m`.
fn straight_snake(config: &SimConfig, head_x_m: f64, y_m: f64) -> FrameState {
    let l = config.snake.link_length_m;
    FrameState {
        links: (0..config.snake.links)
            .map(|i| Pose2 {
                x_m: head_x_m - l * f64::from(i),
                y_m,
                yaw_rad: 0.0,
            })
            .collect(),
        ..FrameState::default()
    }
}

#[test]
fn image_size_follows_the_config() {
    let mut config = SimConfig::default();
    config.camera.width_px = 64;
    config.camera.height_px = 48;
    let mut camera = Camera::new(&config).unwrap();
    assert_eq!((camera.width_px(), camera.height_px()), (64, 48));
    let episode = Episode::new(&config, 3).unwrap();
    assert_eq!(camera.render(&episode.state()).len(), 64 * 48 * 3);
}

#[test]
fn pixel_from_world_puts_the_centre_in_the_middle() {
    let config = SimConfig::default();
    let camera = Camera::new(&config).unwrap();
    assert_eq!(camera.pixel_from_world(0.0, 0.0), (63.5, 63.5));
    // +x right, +y up; the view covers 6.4 m across 128 px.
    let (col, row) = camera.pixel_from_world(3.2, 3.2);
    assert!(
        (col - 127.5).abs() < 1e-9 && (row + 0.5).abs() < 1e-9,
        "({col}, {row})"
    );
    assert!((camera.scale_px_per_m() - 20.0).abs() < 1e-12);
}

#[test]
fn background_shows_floor_walls_and_outside() {
    let config = SimConfig::default();
    let cam = config.camera.clone();
    let mut camera = Camera::new(&config).unwrap();
    let empty = FrameState::default();
    let rgb = camera.render(&empty).to_vec();
    let at = |x_m: f64, y_m: f64| {
        let (col, row) = camera.pixel_from_world(x_m, y_m);
        pixel(&rgb, cam.width_px, col, row)
    };
    for (x, y) in [(0.0, 0.0), (2.5, 1.5), (-2.5, -1.5), (1.0, -1.8)] {
        assert_eq!(at(x, y), cam.floor_rgb, "floor at ({x}, {y})");
    }
    // 0.1 m walls are 2 px at 20 px/m: the pixel centred in a wall is pure wall colour.
    for (x, y) in [(0.0, 2.05), (0.0, -2.05), (3.05, 0.0), (-3.05, 0.5)] {
        assert_eq!(at(x, y), cam.wall_rgb, "wall at ({x}, {y})");
    }
    assert_eq!(at(0.0, 3.0), cam.outside_rgb);
    assert_eq!(pixel(&rgb, cam.width_px, 0.0, 0.0), cam.outside_rgb);
    // Every pixel is one of the three colours or a blend at a boundary: count the pure ones.
    let pure = rgb
        .chunks_exact(3)
        .filter(|p| {
            [cam.floor_rgb, cam.wall_rgb, cam.outside_rgb]
                .iter()
                .any(|c| c == p)
        })
        .count();
    assert!(pure * 10 > 128 * 128 * 9, "{pure} pure pixels");
}

#[test]
fn the_snake_is_drawn_where_its_links_are() {
    let mut config = SimConfig::default();
    // 256 px over 6.4 m: 40 px/m, the body is 4 px wide.
    config.camera.width_px = 256;
    config.camera.height_px = 256;
    let cam = config.camera.clone();
    let mut camera = Camera::new(&config).unwrap();
    // Off the pixel grid (y = 0.51 m), so the body's long edges are blended.
    let state = straight_snake(&config, 0.9, 0.51);
    let rgb = camera.render(&state).to_vec();
    let at = |x_m: f64, y_m: f64| {
        let (col, row) = camera.pixel_from_world(x_m, y_m);
        pixel(&rgb, cam.width_px, col, row)
    };
    assert_eq!(at(state.links[0].x_m, 0.51), cam.head_rgb);
    for link in &state.links[1..] {
        assert_eq!(
            at(link.x_m, link.y_m),
            cam.body_rgb,
            "link at x = {}",
            link.x_m
        );
    }
    // Beyond the body's radius (0.05 m) the floor shows again.
    assert_eq!(at(0.0, 0.51 + 0.1), cam.floor_rgb);
    assert_eq!(at(0.0, 0.51 - 0.1), cam.floor_rgb);
    assert_eq!(at(1.0 + 0.1, 0.51), cam.floor_rgb);
    // Anti-aliased: the body's edge has blended pixels, neither floor nor body.
    let blended = rgb
        .chunks_exact(3)
        .filter(|p| {
            ![
                cam.floor_rgb,
                cam.wall_rgb,
                cam.outside_rgb,
                cam.body_rgb,
                cam.head_rgb,
            ]
            .iter()
            .any(|c| c == p)
        })
        .count();
    assert!(blended > 100, "{blended} blended pixels");
}

#[test]
fn at_128_px_the_snake_differs_from_floor_and_walls() {
    let config = SimConfig::default();
    let cam = config.camera.clone();
    let mut camera = Camera::new(&config).unwrap();
    let episode = Episode::new(&config, 8).unwrap();
    let state = episode.state();
    let rgb = camera.render(&state).to_vec();
    for link in &state.links {
        let (col, row) = camera.pixel_from_world(link.x_m, link.y_m);
        let p = pixel(&rgb, cam.width_px, col, row);
        assert!(
            p != cam.floor_rgb && p != cam.wall_rgb,
            "link at ({}, {}) is {p:?}",
            link.x_m,
            link.y_m
        );
    }
    // Rendering reuses the background: an empty state afterwards shows no snake.
    let empty = camera.render(&FrameState::default()).to_vec();
    let snake_pixels = empty
        .chunks_exact(3)
        .filter(|p| *p == cam.body_rgb || *p == cam.head_rgb)
        .count();
    assert_eq!(snake_pixels, 0);
}
