//! Episode tests: locomotion, steering, waypoints, arena containment, joint tracking, determinism.

use std::f64::consts::PI;

use rayon::prelude::*;

use super::*;
use crate::sim::arena::Arena;
use crate::sim::gait::{body_heading_rad, serpenoid, wrap_angle};

/// The default snake on a floor so large that no wall is reached in the test's time.
fn open_floor() -> SimConfig {
    let mut config = SimConfig::default();
    config.arena.length_m = 40.0;
    config.arena.width_m = 40.0;
    config.arena.start_margin_m = 18.0;
    config
}

fn heading(state: &FrameState) -> f64 {
    body_heading_rad(state.links.iter().map(|p| p.yaw_rad))
}

/// Mean position of the links: unlike the head it does not swing with the gait.
fn centre(state: &FrameState) -> (f64, f64) {
    let n = state.links.len() as f64;
    let (x, y) = state
        .links
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.x_m, y + p.y_m));
    (x / n, y / n)
}

fn run(episode: &mut Episode, frames: u32) -> FrameState {
    for _ in 0..frames {
        episode.advance_frame();
    }
    episode.state()
}

#[test]
fn frame_zero_is_the_start_pose() {
    let config = SimConfig::default();
    let episode = Episode::new(&config, 11).unwrap();
    let state = episode.state();
    assert_eq!((state.frame_index, state.sim_time_ns), (0, 0));
    assert_eq!(state.links.len(), 9);
    assert_eq!(state.joint_angles_rad.len(), 8);
    for (i, angle) in state.joint_angles_rad.iter().enumerate() {
        let (target, _) = serpenoid(
            &GaitCommand {
                offset_rad: 0.0,
                ..state.command
            },
            0.0,
            i,
        );
        assert!(
            (angle - target).abs() < 1e-5,
            "joint {i}: {angle} vs {target}"
        );
    }
    assert_eq!(
        state.command.amplitude_rad.to_bits(),
        config.gait.amplitude_rad.to_bits()
    );
    let mut episode = episode;
    episode.advance_frame();
    let state = episode.state();
    assert_eq!((state.frame_index, state.sim_time_ns), (1, 50_000_000));
}

#[test]
fn moves_head_first_at_a_plausible_speed() {
    let config = open_floor();
    for seed in [1, 2, 3] {
        let mut episode = Episode::new(&config, seed).unwrap();
        episode.set_fixed_offset(0.0);
        let start = episode.state();
        let end = run(&mut episode, 400); // 20 s
        let (x0, y0) = centre(&start);
        let (x1, y1) = centre(&end);
        let (dx, dy) = (x1 - x0, y1 - y0);
        let distance_m = dx.hypot(dy);
        let speed_m_per_s = distance_m / 20.0;
        assert!(
            (0.1..=0.3).contains(&speed_m_per_s),
            "seed {seed}: {speed_m_per_s} m/s"
        );
        // Head first: the displacement points the way the body (and the head) faced at the start.
        let h = heading(&start);
        let along = (dx * h.cos() + dy * h.sin()) / distance_m;
        assert!(
            along > 0.9,
            "seed {seed}: cos(displacement, heading) = {along}"
        );
        let head = start.head();
        let head_along = (end.head().x_m - head.x_m) * head.yaw_rad.cos()
            + (end.head().y_m - head.y_m) * head.yaw_rad.sin();
        assert!(
            head_along > 0.5 * distance_m,
            "seed {seed}: head moved {head_along} m along its yaw"
        );
    }
}

#[test]
fn turns_the_way_the_offset_says() {
    let config = open_floor();
    let mut turns = Vec::new();
    for offset_deg in [8.0_f64, -8.0] {
        let mut episode = Episode::new(&config, 5).unwrap();
        episode.set_fixed_offset(offset_deg.to_radians());
        let mut previous = heading(&episode.state());
        let mut turned_rad = 0.0;
        for _ in 0..200 {
            episode.advance_frame();
            let now = heading(&episode.state());
            turned_rad += wrap_angle(now - previous);
            previous = now;
        }
        turns.push(turned_rad);
    }
    // Positive offset: clockwise (negative heading change); negative: counter-clockwise. ≥ 30° in 10 s.
    assert!(turns[0] < -30f64.to_radians(), "{turns:?}");
    assert!(turns[1] > 30f64.to_radians(), "{turns:?}");
}

#[test]
fn reaches_successive_waypoints() {
    let config = SimConfig::default();
    let mut reached = 0;
    let mut timed_out = 0;
    for seed in [21, 22] {
        let mut episode = Episode::new(&config, seed).unwrap();
        let mut state = episode.state();
        for _ in 0..2400 {
            let before = state.command;
            episode.advance_frame();
            episode.state_into(&mut state);
            if state.command.waypoint_index != before.waypoint_index {
                let head = state.head();
                let distance_m = (head.x_m - before.target_x_m).hypot(head.y_m - before.target_y_m);
                if distance_m <= config.gait.waypoint_reached_m + 0.05 {
                    reached += 1;
                } else {
                    timed_out += 1;
                }
            }
        }
    }
    // 2 × 120 s: waypoints ≥ 1 m apart at ≈ 0.2 m/s are reached every 10–30 s.
    assert!(reached >= 6, "reached {reached}, timed out {timed_out}");
    assert!(
        timed_out * 3 <= reached,
        "reached {reached}, timed out {timed_out}"
    );
}

#[test]
fn never_leaves_the_arena_and_stays_finite() {
    let config = SimConfig::default();
    let floor = Arena::new(&config.arena).inner();
    // A cap centre may come as close as one radius to a wall face, minus a little contact penetration.
    let allowed = floor.shrunk(0.5 * config.snake.link_radius_m);
    // Centres of the capsules' end caps.
    let half = 0.5 * config.snake.link_length_m - config.snake.link_radius_m;
    let mut state = FrameState::default();
    for seed in 100..104 {
        let mut episode = Episode::new(&config, seed).unwrap();
        for frame in 0..2000 {
            episode.state_into(&mut state);
            for (i, link) in state.links.iter().enumerate() {
                assert!(link.x_m.is_finite() && link.y_m.is_finite() && link.yaw_rad.is_finite());
                for sign in [-1.0, 1.0] {
                    let x = link.x_m + sign * half * link.yaw_rad.cos();
                    let y = link.y_m + sign * half * link.yaw_rad.sin();
                    assert!(
                        allowed.contains(x, y),
                        "seed {seed} frame {frame} link {i} at ({x}, {y})"
                    );
                }
            }
            assert!(state.joint_angles_rad.iter().all(|a| a.is_finite()));
            episode.advance_frame();
        }
    }
}

#[test]
fn joints_track_their_targets() {
    let config = open_floor();
    let mut episode = Episode::new(&config, 9).unwrap();
    episode.set_fixed_offset(5f64.to_radians());
    let mut state = FrameState::default();
    let mut worst_rad: f64 = 0.0;
    for frame in 0..400 {
        episode.advance_frame();
        if frame < 20 {
            // The start shape has no offset; the first second eases it in.
            continue;
        }
        episode.state_into(&mut state);
        let t_s = state.sim_time_ns as f64 * 1e-9;
        for (i, angle) in state.joint_angles_rad.iter().enumerate() {
            let (target, _) = serpenoid(&state.command, t_s, i);
            worst_rad = worst_rad.max((angle - target).abs());
        }
    }
    assert!(
        worst_rad < 3f64.to_radians(),
        "worst tracking error {}°",
        worst_rad.to_degrees()
    );
}

fn trajectory(seed: u64, frames: u32) -> Vec<u64> {
    let config = SimConfig::default();
    let mut episode = Episode::new(&config, seed).unwrap();
    let mut bits = Vec::new();
    let mut state = FrameState::default();
    for _ in 0..frames {
        episode.state_into(&mut state);
        for link in &state.links {
            bits.extend([
                link.x_m.to_bits(),
                link.y_m.to_bits(),
                link.yaw_rad.to_bits(),
            ]);
        }
        bits.extend(state.joint_angles_rad.iter().map(|a| f64::to_bits(*a)));
        bits.extend([
            state.command.offset_rad.to_bits(),
            state.command.target_x_m.to_bits(),
        ]);
        episode.advance_frame();
    }
    bits
}

#[test]
fn same_seed_is_bit_identical_also_on_rayon_threads() {
    let reference = trajectory(42, 300);
    assert_eq!(trajectory(42, 300), reference);
    let parallel: Vec<Vec<u64>> = (0..4)
        .into_par_iter()
        .map(|_| trajectory(42, 300))
        .collect();
    for run in parallel {
        assert!(run == reference, "a rayon worker diverged");
    }
}

#[test]
fn different_seeds_give_different_start_poses() {
    let config = SimConfig::default();
    let floor = Arena::new(&config.arena)
        .inner()
        .shrunk(config.arena.start_margin_m);
    let heads: Vec<Pose2> = (0..16)
        .map(|seed| Episode::new(&config, seed).unwrap().state().head())
        .collect();
    for (i, a) in heads.iter().enumerate() {
        assert!(floor.contains(a.x_m, a.y_m));
        for b in &heads[..i] {
            assert!(
                (a.x_m - b.x_m).hypot(a.y_m - b.y_m) > 1e-3 || (a.yaw_rad - b.yaw_rad).abs() > 1e-3
            );
        }
    }
    // The headings cover the circle: some point left (|yaw| > π/2) and some right.
    assert!(heads.iter().any(|h| h.yaw_rad.abs() > PI / 2.0));
    assert!(heads.iter().any(|h| h.yaw_rad.abs() < PI / 2.0));
}

#[test]
fn invalid_config_is_refused() {
    let mut config = SimConfig::default();
    config.snake.links = 0;
    assert!(matches!(
        Episode::new(&config, 0),
        Err(SimError::InvalidConfig { .. })
    ));
}

#[test]
fn episodes_and_cameras_can_move_to_worker_threads() {
    fn assert_send<T: Send>() {}
    assert_send::<Episode>();
    assert_send::<crate::sim::camera::Camera>();
    let config = SimConfig::default();
    let episode = Episode::new(&config, 77).unwrap();
    let expected = trajectory(77, 1);
    let handle = std::thread::spawn(move || episode.state());
    let state = handle.join().unwrap();
    assert_eq!(state.links[0].x_m.to_bits(), expected[0]);
}

/// Waypoints reached and timed out in `frames` frames of the episode with `seed`, with `distractors`.
fn waypoint_record(
    config: &SimConfig,
    seed: u64,
    frames: u32,
    distractors: &[crate::sim::scene::Distractor],
) -> (u32, u32) {
    let mut episode = Episode::in_scene(config, seed, distractors).unwrap();
    let mut state = episode.state();
    let (mut reached, mut timed_out) = (0, 0);
    for _ in 0..frames {
        let before = state.command;
        episode.advance_frame();
        episode.state_into(&mut state);
        if state.command.waypoint_index != before.waypoint_index {
            let head = state.head();
            let distance_m = (head.x_m - before.target_x_m).hypot(head.y_m - before.target_y_m);
            if distance_m <= config.gait.waypoint_reached_m + 0.05 {
                reached += 1;
            } else {
                timed_out += 1;
            }
        }
    }
    (reached, timed_out)
}

#[test]
fn the_gait_works_at_the_extremes_of_the_physics_ranges() {
    use crate::sim::domain::PhysicsRanges;
    let ranges = PhysicsRanges::default();
    // (tangential, normal, mass, stiffness, damping): 0 = the range's low end, 1 = its high end.
    let corners: [[usize; 5]; 6] = [
        [0, 0, 0, 0, 0],
        [1, 1, 1, 1, 1],
        // Weakest anisotropy (slides most) with the heaviest, softest joints.
        [1, 0, 1, 0, 0],
        // Strongest anisotropy with the lightest, stiffest joints.
        [0, 1, 0, 1, 1],
        [0, 0, 1, 0, 1],
        [1, 1, 0, 1, 0],
    ];
    let base = SimConfig::default();
    for corner in corners {
        let mut config = base.clone();
        let s = &mut config.snake;
        let pick = |range: [f64; 2], end: usize| range[end];
        s.friction_tangential_n_s_per_m *= pick(ranges.friction_tangential_scale, corner[0]);
        s.friction_normal_n_s_per_m *= pick(ranges.friction_normal_scale, corner[1]);
        s.link_mass_kg *= pick(ranges.link_mass_scale, corner[2]);
        s.joint_stiffness_per_s2 *= pick(ranges.joint_stiffness_scale, corner[3]);
        s.joint_damping_per_s *= pick(ranges.joint_damping_scale, corner[4]);
        let (mut reached, mut timed_out) = (0, 0);
        for seed in [31, 32] {
            let (r, t) = waypoint_record(&config, seed, 1200, &[]);
            reached += r;
            timed_out += t;
        }
        // 2 × 60 s; the default physics reaches a waypoint every 10–30 s.
        assert!(
            reached >= 4 && timed_out * 2 <= reached,
            "corner {corner:?}: reached {reached}, timed out {timed_out}"
        );
    }
}

#[test]
fn the_gait_reaches_waypoints_among_distractors() {
    use crate::sim::domain::RandomisationConfig;
    use crate::sim::draws::EpisodeDraws;
    let base = SimConfig::default();
    let ranges = RandomisationConfig::randomised();
    let cameras = crate::sim::rig::default_cameras();
    let (mut reached, mut timed_out, mut objects) = (0, 0, 0);
    for seed in 40..44 {
        let draws = EpisodeDraws::draw(&base, &ranges, &cameras, seed);
        let config = draws.apply_physics(&base);
        objects += draws.distractor_list().len();
        let (r, t) = waypoint_record(&config, seed, 1200, draws.distractor_list());
        reached += r;
        timed_out += t;
    }
    assert!(objects >= 4, "{objects} objects");
    assert!(
        reached >= 8 && timed_out * 2 <= reached,
        "reached {reached}, timed out {timed_out}"
    );
}
