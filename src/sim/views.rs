//! Views: reads a generate config, an episode's draws and its seed, writes the episode's world (with its
//! drawn physics and distractors) and one renderer per camera.
//!
//! The overhead camera uses today's renderer ([`Camera`], orthographic tiny-skia strokes) whenever nothing
//! visual is randomised, so such runs keep their bytes; otherwise, and for every other camera, the
//! [`Projector`].

use super::camera::Camera;
use super::config::SimConfig;
use super::draws::EpisodeDraws;
use super::episode::Episode;
use super::error::SimError;
use super::projector::Projector;
use super::rig::{CameraSpec, OVERHEAD_NAME};
use crate::schema::frame::FrameState;

/// One camera's renderer.
#[derive(Debug)]
pub(crate) enum View {
    /// Today's overhead renderer.
    Fixed(Box<Camera>),
    Projected(Box<Projector>),
}

impl View {
    /// Renders one frame as packed RGB8 rows.
    pub fn render(&mut self, state: &FrameState) -> &[u8] {
        match self {
            View::Fixed(camera) => camera.render(state),
            View::Projected(projector) => projector.render(state),
        }
    }
}

/// An episode's world and its cameras.
#[derive(Debug)]
pub struct EpisodeViews {
    pub episode: Episode,
    overhead: View,
    extras: Vec<(CameraSpec, View)>,
}

impl EpisodeViews {
    /// The world of the episode with seed `episode_seed` under `sim` and a renderer per camera the draws give.
    pub fn new(
        sim_config: &SimConfig,
        draws: &EpisodeDraws,
        episode_seed: u64,
    ) -> Result<Self, SimError> {
        let sim = draws.apply_physics(sim_config);
        let episode = Episode::in_scene(&sim, episode_seed, draws.distractor_list())?;
        let mut overhead = None;
        let mut extras = Vec::new();
        for camera in &draws.cameras {
            let view =
                if camera.spec.name == OVERHEAD_NAME && draws.looks_fixed() && !camera.randomised {
                    View::Fixed(Box::new(Camera::new(sim_config)?))
                } else {
                    View::Projected(Box::new(Projector::new(
                        sim_config,
                        camera,
                        draws.appearance.as_ref(),
                        draws.distractor_list(),
                    )))
                };
            if camera.spec.name == OVERHEAD_NAME {
                overhead = Some(view);
            } else {
                extras.push((camera.spec.clone(), view));
            }
        }
        let overhead = overhead.ok_or_else(|| SimError::InvalidConfig {
            problems: vec![super::error::ConfigProblem::new(
                "cameras",
                format!("must hold a camera named {OVERHEAD_NAME:?}"),
            )],
        })?;
        Ok(Self {
            episode,
            overhead,
            extras,
        })
    }

    /// The cameras besides the overhead one, in config order.
    #[must_use]
    pub(crate) fn extra_cameras(&self) -> Vec<CameraSpec> {
        self.extras.iter().map(|(spec, _)| spec.clone()).collect()
    }

    /// The overhead camera's image of `state`.
    pub fn render_overhead(&mut self, state: &FrameState) -> &[u8] {
        self.overhead.render(state)
    }

    /// Extra camera `index`'s image of `state`.
    pub fn render_extra(&mut self, index: usize, state: &FrameState) -> &[u8] {
        self.extras[index].1.render(state)
    }

    /// Every camera's image of `state` (overhead first, then config order), copied.
    pub(crate) fn render_all(&mut self, state: &FrameState) -> Vec<Vec<u8>> {
        let mut out = vec![self.overhead.render(state).to_vec()];
        for (_, view) in &mut self.extras {
            out.push(view.render(state).to_vec());
        }
        out
    }
}
