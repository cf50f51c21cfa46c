//! train (background): what the trainer takes for the empty scene a frame is seen against. By default the
//! whole dataset's (the per-pixel median of training frames, which the keypoint encoder subtracts and the
//! decoder paints over): right for a fixed arena and camera. With a scene drawn per episode (`generate
//! --randomise`: floor, walls, light, camera, distractors) that median is no episode's scene, so
//! [`BackgroundMode::Episode`] estimates each episode's own — the per-pixel median of up to
//! [`BACKGROUND_FRAMES`] evenly spaced frames of that episode, images only, no labels, so a validation
//! episode's comes from its own frames — and every frame is shown to the network as its difference from it
//! over a uniform grey (`NEUTRAL + x − background`, clamped to [0, 1]). The robot moves and the scene does
//! not, so the median is the scene and what is left is the robot (and what changes from frame to frame:
//! sensor noise, a jittering camera).

use std::collections::HashMap;

use ndarray::{Array3, Array4, ArrayView4, s};
use serde::{Deserialize, Serialize};

use super::model::IMAGE_CHANNELS;

/// Which empty scene the frames are seen against (see the module documentation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackgroundMode {
    /// The frames as they are; the model's background is the training frames' per-pixel median.
    #[default]
    Dataset,
    /// Each frame minus its episode's per-pixel median, over [`NEUTRAL`] grey.
    Episode,
}

impl BackgroundMode {
    /// Whether this is the default (configs leave it out then, so that they read as before it existed).
    #[must_use]
    pub fn is_dataset(&self) -> bool {
        *self == BackgroundMode::Dataset
    }
}

/// Frames (evenly spaced) whose per-pixel median is a background: the training split's, or an episode's.
pub const BACKGROUND_FRAMES: usize = 255;

/// The grey a frame's difference from its episode's background is drawn over.
pub const NEUTRAL: f32 = 0.5;

/// The per-pixel median of `frames` (`[n, 3, h, w]`, n ≥ 1): `[3, h, w]`. For an even `n`, the upper of the two
/// middle values.
#[must_use]
pub fn median_image(frames: ArrayView4<'_, f32>) -> Array3<f32> {
    let (n, c, h, w) = frames.dim();
    assert!(n > 0, "the median of no frame");
    let mut out = Array3::zeros((c, h, w));
    let mut column = Vec::with_capacity(n);
    for ((ch, y, x), v) in out.indexed_iter_mut() {
        column.clear();
        column.extend(frames.slice(s![.., ch, y, x]).iter().copied());
        let (_, median, _) = column.select_nth_unstable_by(n / 2, f32::total_cmp);
        *v = *median;
    }
    out
}

/// Positions (within a run of `len` frames: a split, or one episode) of the up to [`BACKGROUND_FRAMES`] evenly
/// spaced frames whose per-pixel median is its background.
#[must_use]
pub fn median_picks(len: usize) -> Vec<usize> {
    let n = len.min(BACKGROUND_FRAMES);
    (0..n).map(|i| i * len / n).collect()
}

/// Every episode's background, by episode index, at the model's input size.
#[derive(Debug, Clone, Default)]
pub struct EpisodeBackgrounds {
    by_episode: HashMap<i64, Array3<f32>>,
}

/// A frame whose episode has no background.
#[derive(Debug, thiserror::Error)]
#[error("no background was estimated for episode {episode_index}")]
pub struct UnknownEpisode {
    pub episode_index: i64,
}

impl EpisodeBackgrounds {
    /// Records episode `episode_index`'s background, the median of `frames` (see [`median_picks`]).
    pub fn insert(&mut self, episode_index: i64, frames: ArrayView4<'_, f32>) {
        self.by_episode.insert(episode_index, median_image(frames));
    }

    /// Episodes with a background.
    #[must_use]
    pub fn len(&self) -> usize {
        self.by_episode.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.by_episode.is_empty()
    }

    /// Episode `episode_index`'s background, `[3, h, w]`.
    #[must_use]
    pub fn get(&self, episode_index: i64) -> Option<&Array3<f32>> {
        self.by_episode.get(&episode_index)
    }

    /// Replaces every frame of `images` (`[b, 3, h, w]`, frame i of episode `episodes[i]`) by
    /// `NEUTRAL + frame − its episode's background`, clamped to [0, 1].
    pub fn subtract(
        &self,
        images: &mut Array4<f32>,
        episodes: &[i64],
    ) -> Result<(), UnknownEpisode> {
        assert_eq!(images.dim().0, episodes.len(), "one episode per frame");
        for (mut frame, &episode_index) in images.outer_iter_mut().zip(episodes) {
            let background = self
                .by_episode
                .get(&episode_index)
                .ok_or(UnknownEpisode { episode_index })?;
            assert_eq!(frame.dim(), background.dim(), "frame and background sizes");
            debug_assert_eq!(frame.dim().0, IMAGE_CHANNELS);
            frame.zip_mut_with(background, |v, &b| *v = (NEUTRAL + *v - b).clamp(0.0, 1.0));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two episodes of 9 frames on floors of different colours, each with a bright pixel that moves.
    fn two_floors() -> (Array4<f32>, Vec<i64>) {
        let mut frames = Array4::zeros((18, 3, 4, 4));
        let mut episodes = Vec::new();
        for (i, mut frame) in frames.outer_iter_mut().enumerate() {
            let e = i / 9;
            let floor = [[0.2, 0.6, 0.3], [0.7, 0.1, 0.9]][e];
            for (c, &value) in floor.iter().enumerate() {
                frame.slice_mut(s![c, .., ..]).fill(value);
            }
            let t = i % 9;
            frame.slice_mut(s![.., t / 4 % 4, t % 4]).fill(1.0);
            episodes.push(e as i64);
        }
        (frames, episodes)
    }

    #[test]
    fn the_median_of_an_episode_is_its_floor_and_the_difference_is_the_robot_over_grey() {
        let (frames, episodes) = two_floors();
        let mut backgrounds = EpisodeBackgrounds::default();
        for e in 0..2 {
            let picks: Vec<usize> = median_picks(9).iter().map(|p| e * 9 + p).collect();
            let picked = frames.select(ndarray::Axis(0), &picks);
            backgrounds.insert(e as i64, picked.view());
        }
        assert_eq!(backgrounds.len(), 2);
        assert!((backgrounds.get(1).expect("episode 1")[[2, 3, 3]] - 0.9).abs() < 1e-6);
        let mut seen = frames.clone();
        backgrounds
            .subtract(&mut seen, &episodes)
            .expect("known episodes");
        for (i, frame) in seen.outer_iter().enumerate() {
            let t = i % 9;
            let (ry, rx) = (t / 4 % 4, t % 4);
            for ((c, y, x), &v) in frame.indexed_iter() {
                let floor = frames[[i, c, (ry + 1) % 4, rx]];
                if (y, x) == (ry, rx) {
                    let expected = (NEUTRAL + 1.0 - floor).min(1.0);
                    assert!((v - expected).abs() < 1e-6, "robot pixel of frame {i}");
                } else {
                    assert!(
                        (v - NEUTRAL).abs() < 1e-6,
                        "floor of frame {i} at {c},{y},{x}: {v}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_frame_of_an_unknown_episode_is_an_error() {
        let (mut frames, _) = two_floors();
        let err = EpisodeBackgrounds::default()
            .subtract(&mut frames, &[7; 18])
            .expect_err("no backgrounds");
        assert_eq!(err.episode_index, 7);
    }

    #[test]
    fn the_picks_are_evenly_spaced_and_capped() {
        assert_eq!(median_picks(4), vec![0, 1, 2, 3]);
        let long = median_picks(1000);
        assert_eq!(long.len(), BACKGROUND_FRAMES);
        assert_eq!(long[0], 0);
        assert!(
            long.windows(2)
                .all(|w| w[1] - w[0] == 3 || w[1] - w[0] == 4)
        );
    }

    #[test]
    fn the_median_matches_sorting() {
        let frames = Array4::from_shape_fn((6, 3, 2, 2), |(n, c, y, x)| {
            ((n * 7 + c * 3 + y * 5 + x) % 11) as f32
        });
        let median = median_image(frames.view());
        for ((c, y, x), &m) in median.indexed_iter() {
            let mut column: Vec<f32> = frames.slice(s![.., c, y, x]).to_vec();
            column.sort_unstable_by(f32::total_cmp);
            assert_eq!(m.to_bits(), column[3].to_bits());
        }
    }
}
