//! train (evaluation): the paper's three properties of a representation, measured with the dataset's ground
//! truth — expressive (linear probes from the code to the head position and to every link position), simple
//! dynamics (a least-squares fit of z(t+1) = A z(t) + B u(t) + c) and neighbourhood (pose distance of the
//! nearest neighbour in code space against random pairs). Reads per-frame codes, poses and actions of both
//! splits (fit on train, scored on validation), writes the numbers that go into `report.json`.

use std::ops::Range;

use ndarray::{Array2, ArrayView2, Axis, concatenate, s};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::linalg::{columns, r2, ridge};

/// Ridge penalty of the probes and the dynamics fit (relative to the mean input variance).
pub(crate) const RIDGE: f64 = 1e-6;

/// One split's per-frame evaluation inputs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SplitView<'a> {
    /// `[N, latent]`.
    pub codes: ArrayView2<'a, f32>,
    /// `[N, 3]` head x_m, y_m, yaw_rad.
    pub head_pose: ArrayView2<'a, f32>,
    /// `[N, 3L]`.
    pub link_poses: ArrayView2<'a, f32>,
    /// `[N, K]`.
    pub action: ArrayView2<'a, f32>,
    pub episodes: &'a [Range<usize>],
}

/// The x and y columns (every third from 0 and 1) of a flattened pose matrix.
fn xy_columns(width: usize) -> Vec<usize> {
    (0..width).filter(|c| c % 3 != 2).collect()
}

/// Linear probes: code → head position and code → every link position, fit on train, scored on validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Probe {
    pub head_position_r2: f64,
    pub link_poses_r2: f64,
    /// Mean distance between the probed and the true head position.
    pub head_position_cm: f64,
    /// Mean distance between the probed and the true link positions, over all links.
    pub link_positions_cm: f64,
}

fn mean_distance_cm(pred: &Array2<f64>, truth: &Array2<f64>) -> f64 {
    let mut sum = 0.0;
    let points = pred.ncols() / 2;
    for (p, t) in pred.outer_iter().zip(truth.outer_iter()) {
        for j in 0..points {
            sum += (p[2 * j] - t[2 * j]).hypot(p[2 * j + 1] - t[2 * j + 1]);
        }
    }
    100.0 * sum / (pred.nrows() * points) as f64
}

#[must_use]
pub fn probe(train: &SplitView<'_>, validation: &SplitView<'_>) -> Probe {
    let (xt, xv) = (
        train.codes.mapv(f64::from),
        validation.codes.mapv(f64::from),
    );
    let fit_score = |yt: Array2<f64>, yv: Array2<f64>| {
        let fit = ridge(&xt.view(), &yt.view(), RIDGE);
        let pred = fit.predict(&xv.view());
        (r2(&yv.view(), &pred.view()), mean_distance_cm(&pred, &yv))
    };
    let head = [0, 1];
    let (head_position_r2, head_position_cm) = fit_score(
        columns(&train.head_pose, &head),
        columns(&validation.head_pose, &head),
    );
    let links = xy_columns(train.link_poses.ncols());
    let (link_poses_r2, link_positions_cm) = fit_score(
        columns(&train.link_poses, &links),
        columns(&validation.link_poses, &links),
    );
    Probe {
        head_position_r2,
        link_poses_r2,
        head_position_cm,
        link_positions_cm,
    }
}

/// Linear dynamics in code space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(clippy::struct_field_names)] // the names are the report's JSON keys
pub struct Dynamics {
    /// R² of z(t+1) predicted from z(t), u(t) on validation.
    pub one_step_r2: f64,
    /// R² of z(t+10) from rolling the model out 10 steps from z(t) with the recorded u.
    pub ten_step_r2: f64,
    /// R² of the trivial model z(t+1) = z(t), for scale.
    pub one_step_persistence_r2: f64,
}

/// Rows `t` of each episode such that `t + horizon` is in the same episode.
fn pairs(episodes: &[Range<usize>], horizon: usize) -> Vec<usize> {
    episodes
        .iter()
        .flat_map(|e| e.start..e.end.saturating_sub(horizon).max(e.start))
        .collect()
}

#[must_use]
pub fn dynamics(train: &SplitView<'_>, validation: &SplitView<'_>) -> Dynamics {
    let design = |v: &SplitView<'_>, idx: &[usize]| {
        let z = v.codes.select(Axis(0), idx).mapv(f64::from);
        let u = v.action.select(Axis(0), idx).mapv(f64::from);
        concatenate(Axis(1), &[z.view(), u.view()]).expect("invariant: equal rows")
    };
    let next = |v: &SplitView<'_>, idx: &[usize], h: usize| {
        v.codes
            .select(Axis(0), &idx.iter().map(|t| t + h).collect::<Vec<_>>())
            .mapv(f64::from)
    };
    let it = pairs(train.episodes, 1);
    let fit = ridge(
        &design(train, &it).view(),
        &next(train, &it, 1).view(),
        RIDGE,
    );
    let iv = pairs(validation.episodes, 1);
    let truth1 = next(validation, &iv, 1);
    let one_step_r2 = r2(
        &truth1.view(),
        &fit.predict(&design(validation, &iv).view()).view(),
    );
    let persistence = validation.codes.select(Axis(0), &iv).mapv(f64::from);
    let one_step_persistence_r2 = r2(&truth1.view(), &persistence.view());
    let latent = validation.codes.ncols();
    let i10 = pairs(validation.episodes, 10);
    let mut z = validation.codes.select(Axis(0), &i10).mapv(f64::from);
    for h in 0..10 {
        let u = validation
            .action
            .select(Axis(0), &i10.iter().map(|t| t + h).collect::<Vec<_>>())
            .mapv(f64::from);
        let x = concatenate(Axis(1), &[z.view(), u.view()]).expect("invariant: equal rows");
        z = fit.predict(&x.view()).slice(s![.., ..latent]).to_owned();
    }
    let ten_step_r2 = r2(&next(validation, &i10, 10).view(), &z.view());
    Dynamics {
        one_step_r2,
        ten_step_r2,
        one_step_persistence_r2,
    }
}

/// Neighbourhood: does closeness in code space mean closeness in pose?
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Neighbourhood {
    /// Validation frames queried.
    pub queries: usize,
    /// Mean link-position distance between a validation frame and its nearest training frame in code space.
    pub nearest_neighbour_cm: f64,
    /// Mean link-position distance between random pairs of the same frames.
    pub random_pair_cm: f64,
    /// nearest_neighbour_cm / random_pair_cm (smaller is better; 1 means no structure).
    pub ratio: f64,
}

fn pose_distance_cm(a: ArrayView2<'_, f32>, i: usize, b: ArrayView2<'_, f32>, j: usize) -> f64 {
    let links = a.ncols() / 3;
    let sum: f64 = (0..links)
        .map(|l| {
            f64::from(a[[i, 3 * l]] - b[[j, 3 * l]])
                .hypot(f64::from(a[[i, 3 * l + 1]] - b[[j, 3 * l + 1]]))
        })
        .sum();
    100.0 * sum / links as f64
}

/// Up to `queries` validation frames (evenly spaced) against every training frame.
#[must_use]
pub(crate) fn neighbourhood(
    train: &SplitView<'_>,
    validation: &SplitView<'_>,
    queries: usize,
    seed: u64,
) -> Neighbourhood {
    let n = validation.codes.nrows();
    let step = n.div_ceil(queries.max(1)).max(1);
    let picks: Vec<usize> = (0..n).step_by(step).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut nn_sum, mut rand_sum) = (0.0, 0.0);
    for &q in &picks {
        let zq = validation.codes.row(q);
        let (mut best, mut best_d) = (0, f32::INFINITY);
        for (j, zt) in train.codes.outer_iter().enumerate() {
            let d: f32 = zq
                .iter()
                .zip(zt.iter())
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            if d < best_d {
                (best, best_d) = (j, d);
            }
        }
        nn_sum += pose_distance_cm(validation.link_poses, q, train.link_poses, best);
        let r = rng.random_range(0..train.codes.nrows());
        rand_sum += pose_distance_cm(validation.link_poses, q, train.link_poses, r);
    }
    let m = picks.len() as f64;
    let (nearest_neighbour_cm, random_pair_cm) = (nn_sum / m, rand_sum / m);
    Neighbourhood {
        queries: picks.len(),
        nearest_neighbour_cm,
        random_pair_cm,
        ratio: nearest_neighbour_cm / random_pair_cm,
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array2;

    use super::*;

    #[test]
    fn dynamics_fit_recovers_a_known_linear_system() {
        // z(t+1) = A z(t) + B u(t), 2-d state, 1-d input, random inputs.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (len, eps) = (200, 4);
        let n = len * eps;
        let mut z = Array2::<f32>::zeros((n, 2));
        let u = Array2::from_shape_fn((n, 1), |_| rng.random_range(-1.0..1.0f32));
        for e in 0..eps {
            z[[e * len, 0]] = 1.0;
            for t in e * len..(e + 1) * len - 1 {
                let (a, b) = (z[[t, 0]], z[[t, 1]]);
                z[[t + 1, 0]] = 0.9 * a - 0.2 * b + 0.5 * u[[t, 0]];
                z[[t + 1, 1]] = 0.1 * a + 0.8 * b - 0.3 * u[[t, 0]];
            }
        }
        let episodes: Vec<Range<usize>> = (0..eps).map(|e| e * len..(e + 1) * len).collect();
        let poses = Array2::zeros((n, 3));
        let view = SplitView {
            codes: z.view(),
            head_pose: poses.view(),
            link_poses: poses.view(),
            action: u.view(),
            episodes: &episodes,
        };
        let d = dynamics(&view, &view);
        assert!(d.one_step_r2 > 0.999_99, "{d:?}");
        assert!(d.ten_step_r2 > 0.999_9, "{d:?}");
        assert!(d.one_step_persistence_r2 < d.one_step_r2);
    }

    #[test]
    fn probe_recovers_a_linear_encoding_of_the_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 400;
        let links = Array2::from_shape_fn((n, 6), |_| rng.random_range(-2.0..2.0f32));
        let head = links.slice(s![.., ..3]).to_owned();
        // Codes: an invertible linear map of the link x/y values plus two nuisance dimensions.
        let codes = Array2::from_shape_fn((n, 6), |(i, c)| match c {
            0 => links[[i, 0]] + links[[i, 1]],
            1 => links[[i, 0]] - links[[i, 1]],
            2 => 2.0 * links[[i, 3]],
            3 => links[[i, 4]] - 0.5 * links[[i, 3]],
            _ => rng.random_range(-1.0..1.0),
        });
        let action = Array2::zeros((n, 1));
        let episodes = vec![0..n];
        let view = SplitView {
            codes: codes.view(),
            head_pose: head.view(),
            link_poses: links.view(),
            action: action.view(),
            episodes: &episodes,
        };
        let p = probe(&view, &view);
        assert!(
            p.head_position_r2 > 0.999_9 && p.link_poses_r2 > 0.999_9,
            "{p:?}"
        );
        assert!(
            p.head_position_cm < 0.1 && p.link_positions_cm < 0.1,
            "{p:?}"
        );
    }

    #[test]
    fn neighbourhood_of_an_exact_code_is_zero_distance() {
        let n = 50;
        let links = Array2::from_shape_fn((n, 6), |(i, c)| (i * 7 + c) as f32 * 0.1);
        let codes = links.clone();
        let action = Array2::zeros((n, 1));
        let episodes = vec![0..n];
        let view = SplitView {
            codes: codes.view(),
            head_pose: links.view(),
            link_poses: links.view(),
            action: action.view(),
            episodes: &episodes,
        };
        let nb = neighbourhood(&view, &view, 10, 0);
        assert_eq!(nb.queries, 10);
        assert!(nb.nearest_neighbour_cm.abs() < 1e-9);
        assert!(nb.random_pair_cm > 10.0);
    }
}
