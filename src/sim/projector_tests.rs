//! Projector tests: the orthographic overhead view agrees with today's camera, pinhole cameras look where
//! their pose says, objects hide the snake behind them, the head camera moves with the head.

use super::*;
use crate::sim::camera::Camera;
use crate::sim::domain::RandomisationConfig;
use crate::sim::draws::EpisodeDraws;
use crate::sim::rig::{CameraSpec, default_cameras};

/// A straight snake along +x with its head at (head_x_m, y_m).
fn straight_snake(sim: &SimConfig, head_x_m: f64, y_m: f64) -> FrameState {
    let l = sim.snake.link_length_m;
    FrameState {
        links: (0..sim.snake.links)
            .map(|i| Pose2 {
                x_m: head_x_m - l * f64::from(i),
                y_m,
                yaw_rad: 0.0,
            })
            .collect(),
        ..FrameState::default()
    }
}

fn draw_for(sim: &SimConfig, spec: CameraSpec) -> CameraDraw {
    let draws = EpisodeDraws::draw(sim, &RandomisationConfig::default(), &[spec], 1);
    draws.cameras[0].clone()
}

fn pixel(rgb: &[u8], width_px: u32, col: usize, row: usize) -> [u8; 3] {
    let i = (row * width_px as usize + col) * 3;
    [rgb[i], rgb[i + 1], rgb[i + 2]]
}

#[test]
fn the_orthographic_overhead_view_matches_todays_camera() {
    let sim = SimConfig::default();
    let camera = draw_for(&sim, default_cameras().remove(0));
    let mut projector = Projector::new(&sim, &camera, None, &[]);
    let mut legacy = Camera::new(&sim).unwrap();
    let state = straight_snake(&sim, 0.9, 0.51);
    let ours = projector.render(&state).to_vec();
    let theirs = legacy.render(&state).to_vec();
    // Same geometry, different anti-aliasing: nearly all pixels agree exactly, none by much.
    let same = ours
        .chunks(3)
        .zip(theirs.chunks(3))
        .filter(|(a, b)| a == b)
        .count();
    assert!(same * 100 > 128 * 128 * 97, "{same} equal pixels");
    let (col, row) = legacy.pixel_from_world(state.links[0].x_m, 0.51);
    assert_eq!(
        pixel(&ours, 128, col.round() as usize, row.round() as usize),
        sim.camera.head_rgb
    );
    let (col, row) = legacy.pixel_from_world(state.links[4].x_m, 0.51);
    assert_eq!(
        pixel(&ours, 128, col.round() as usize, row.round() as usize),
        sim.camera.body_rgb
    );
}

#[test]
fn the_oblique_camera_looks_at_the_arena_centre_and_sees_the_walls() {
    let sim = SimConfig::default();
    let camera = draw_for(&sim, CameraSpec::of_kind("side", CameraKind::Oblique));
    let mut projector = Projector::new(&sim, &camera, None, &[]);
    let empty = projector.render(&FrameState::default()).to_vec();
    // The image centre is the arena centre: floor.
    assert_eq!(pixel(&empty, 128, 64, 64), sim.camera.floor_rgb);
    // The far wall's inner face is seen, shaded, above the centre.
    let column: Vec<[u8; 3]> = (0..64).map(|row| pixel(&empty, 128, 64, row)).collect();
    assert!(
        column
            .iter()
            .any(|p| *p != sim.camera.floor_rgb && *p != sim.camera.outside_rgb),
        "{column:?}"
    );
    // A snake across the centre shows up there, and only near the image centre.
    let state = straight_snake(&sim, 0.9, 0.0);
    let with_snake = projector.render(&state).to_vec();
    let changed = changed_pixels(&empty, &with_snake);
    assert!(changed.len() > 20, "{}", changed.len());
    assert!(
        changed
            .iter()
            .all(|&(col, row)| (40..90).contains(&col) && (56..72).contains(&row))
    );
}

/// (col, row) of the pixels of 128-wide images that differ.
fn changed_pixels(a: &[u8], b: &[u8]) -> Vec<(usize, usize)> {
    a.chunks(3)
        .zip(b.chunks(3))
        .enumerate()
        .filter(|(_, (p, q))| p != q)
        .map(|(i, _)| (i % 128, i / 128))
        .collect()
}

#[test]
fn a_box_in_front_hides_the_snake_behind_it() {
    let sim = SimConfig::default();
    let camera = draw_for(&sim, CameraSpec::of_kind("side", CameraKind::Oblique));
    let state = straight_snake(&sim, 0.9, 0.0);
    let empty = Projector::new(&sim, &camera, None, &[])
        .render(&FrameState::default())
        .to_vec();
    let open = Projector::new(&sim, &camera, None, &[])
        .render(&state)
        .to_vec();
    let wall = Distractor {
        kind: DistractorKind::Box,
        x_m: 0.0,
        y_m: -1.2,
        yaw_rad: 0.0,
        half_x_m: 1.5,
        half_y_m: 0.1,
        height_m: 2.5,
        rgb: [10, 200, 10],
    };
    let mut walled = Projector::new(&sim, &camera, None, &[wall]);
    let walled_empty = walled.render(&FrameState::default()).to_vec();
    let hidden = walled.render(&state).to_vec();
    assert!(changed_pixels(&empty, &open).len() > 20);
    assert_eq!(changed_pixels(&walled_empty, &hidden), []);
    assert_ne!(walled_empty, empty, "the box is seen");
}

#[test]
fn the_head_camera_moves_with_the_head() {
    let sim = SimConfig::default();
    let camera = draw_for(&sim, CameraSpec::of_kind("head", CameraKind::Head));
    let mut projector = Projector::new(&sim, &camera, None, &[]);
    let a = projector.render(&straight_snake(&sim, 0.0, 0.0)).to_vec();
    let b = projector.render(&straight_snake(&sim, 1.5, 0.0)).to_vec();
    assert_ne!(
        a, b,
        "closer to the +x wall, the wall fills more of the view"
    );
    let wall_rows = |rgb: &[u8]| {
        (0..128)
            .filter(|&row| pixel(rgb, 128, 64, row) != sim.camera.floor_rgb)
            .count()
    };
    assert!(
        wall_rows(&b) > wall_rows(&a),
        "{} vs {}",
        wall_rows(&b),
        wall_rows(&a)
    );
    // The lower half of the view is the floor in front of the head.
    assert_eq!(pixel(&a, 128, 64, 120), sim.camera.floor_rgb);
}

#[test]
fn skipping_solids_beyond_the_floor_hit_changes_no_pixel() {
    let sim = SimConfig::default();
    let objects: Vec<Distractor> = (0..6)
        .map(|i| Distractor {
            kind: if i % 2 == 0 {
                DistractorKind::Box
            } else {
                DistractorKind::Cylinder
            },
            x_m: -2.0 + 0.8 * f64::from(i),
            y_m: if i % 3 == 0 { 1.0 } else { -0.8 },
            yaw_rad: 0.3 * f64::from(i),
            half_x_m: 0.15,
            half_y_m: 0.1,
            height_m: 0.2 + 0.1 * f64::from(i),
            rgb: [20 * i as u8 + 40, 90, 160],
        })
        .collect();
    for kind in [CameraKind::Head, CameraKind::Oblique] {
        let camera = draw_for(&sim, CameraSpec::of_kind("x", kind));
        let mut projector = Projector::new(&sim, &camera, None, &objects);
        let head = Pose2 {
            x_m: -2.5,
            y_m: -0.2,
            yaw_rad: 0.1,
        };
        let lens = projector.lens(Some(head));
        projector.cast_background(lens, 1);
        let fast = projector.background.data().to_vec();
        let mut slow = Vec::new();
        for row in 0..128 {
            for col in 0..128 {
                let (o, d) = projector.ray(lens, f64::from(col) + 0.5, f64::from(row) + 0.5);
                slow.push(projector.look.lit_f64(projector.trace(o, d, &[], &[]).0));
            }
        }
        let fast: Vec<[u8; 3]> = fast.chunks(4).map(|p| [p[0], p[1], p[2]]).collect();
        assert_eq!(fast, slow, "{kind:?}");
        let mut bare = Projector::new(&sim, &camera, None, &[]);
        bare.cast_background(lens, 1);
        let bare: Vec<[u8; 3]> = bare
            .background
            .data()
            .chunks(4)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        let seen = bare.iter().zip(&slow).filter(|(a, b)| a != b).count();
        assert!(seen > 50, "{kind:?}: the objects cover {seen} pixels");
    }
}

/// A snake that winds across the view and off it, frame by frame.
fn wandering_snake(sim: &SimConfig, frame: u32) -> FrameState {
    let t = f64::from(frame);
    let mut state = straight_snake(sim, -3.5 + 0.35 * t, 1.6 * (0.4 * t).sin());
    for (i, link) in state.links.iter_mut().enumerate() {
        link.yaw_rad = 0.3 * (0.7 * t + i as f64).sin();
    }
    state.frame_index = u64::from(frame);
    state
}

#[test]
fn redrawing_only_the_snakes_pixels_gives_the_frames_of_a_full_repaint() {
    let sim = SimConfig::default();
    let mut config = RandomisationConfig::randomised();
    config.camera.jitter_px = 0.0;
    let cameras = [
        default_cameras().remove(0),
        CameraSpec::of_kind("side", CameraKind::Oblique),
    ];
    for seed in 0..4 {
        let draws = EpisodeDraws::draw(&sim, &config, &cameras, seed);
        for camera in &draws.cameras {
            let new = || {
                Projector::new(
                    &sim,
                    camera,
                    draws.appearance.as_ref(),
                    draws.distractor_list(),
                )
            };
            let mut incremental = new();
            let mut drawn_once = 0;
            for frame in 0..24 {
                let state = wandering_snake(&sim, frame);
                let ours = incremental.render(&state).to_vec();
                drawn_once += usize::from(incremental.drawn.is_some());
                let full = new().render(&state).to_vec();
                assert!(
                    ours == full,
                    "seed {seed}, {:?}, frame {frame}",
                    camera.spec.name
                );
            }
            assert!(
                drawn_once > 5,
                "the snake is in view in {drawn_once} frames"
            );
        }
    }
}

#[test]
fn the_row_slice_shift_is_the_per_pixel_bilinear_shift() {
    let (w, h) = (9usize, 7usize);
    let src: Vec<u8> = (0..3 * w * h).map(|i| (i * 37 % 251) as u8).collect();
    for (ix, iy) in [(0, 0), (-1, -1), (2, -3), (-5, 4), (12, 0), (-12, -9)] {
        for (ax, ay) in [(0, 0), (77, 200), (255, 1)] {
            let mut fast = vec![0; src.len()];
            shift_bilinear(&src, &mut fast, (w, h), (ix, iy), (ax, ay));
            let at = |c: i64, r: i64, k: usize| {
                u32::from(
                    src[3
                        * (r.clamp(0, h as i64 - 1) as usize * w
                            + c.clamp(0, w as i64 - 1) as usize)
                        + k],
                )
            };
            for r in 0..h as i64 {
                for c in 0..w as i64 {
                    for k in 0..3 {
                        let (sc, sr) = (c - ix - 1, r - iy - 1);
                        let top = at(sc, sr, k) * ax + at(sc + 1, sr, k) * (256 - ax);
                        let bottom = at(sc, sr + 1, k) * ax + at(sc + 1, sr + 1, k) * (256 - ax);
                        let want = ((top * ay + bottom * (256 - ay) + (1 << 15)) >> 16) as u8;
                        assert_eq!(
                            fast[3 * (r as usize * w + c as usize) + k],
                            want,
                            "{ix} {iy} {ax} {ay} {c} {r}"
                        );
                    }
                }
            }
        }
    }
}
