//! Camera: reads a [`FrameState`], writes an anti-aliased RGB8 image (tiny-skia) from a fixed overhead camera
//! looking straight down at the arena centre (+x right, +y up in the image).

use tiny_skia::{Color, LineCap, LineJoin, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use super::arena::{Arena, Rect as WorldRect};
use super::config::{CameraConfig, SimConfig};
use super::error::{ConfigProblem, SimError};
use crate::schema::frame::{FrameState, Pose2};

/// The overhead camera with its pre-rendered background (floor, walls, outside) and reused buffers.
pub struct Camera {
    config: CameraConfig,
    link_length_m: f64,
    link_radius_m: f64,
    /// Pixels per metre.
    scale_px_per_m: f64,
    /// tiny-skia's pixel space from the world: pixel (col, row) covers [col, col+1] × [row, row+1].
    transform: Transform,
    background: Pixmap,
    frame: Pixmap,
    rgb: Vec<u8>,
    /// Reused between frames (None only while a path is being drawn).
    path_builder: Option<PathBuilder>,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("width_px", &self.config.width_px)
            .field("height_px", &self.config.height_px)
            .field("scale_px_per_m", &self.scale_px_per_m)
            .finish_non_exhaustive()
    }
}

fn colour([r, g, b]: [u8; 3]) -> Color {
    Color::from_rgba8(r, g, b, 255)
}

fn paint(rgb: [u8; 3]) -> Paint<'static> {
    let mut paint = Paint::default();
    paint.set_color(colour(rgb));
    paint.anti_alias = true;
    paint
}

impl Camera {
    /// A camera for `config`; pre-renders the static background.
    pub fn new(config: &SimConfig) -> Result<Camera, SimError> {
        config.validate()?;
        let cam = &config.camera;
        let invalid = |problem: &str| SimError::InvalidConfig {
            problems: vec![ConfigProblem::new("camera", problem)],
        };
        let scale = f64::from(cam.width_px) / cam.view_m;
        let transform = Transform::from_row(
            scale as f32,
            0.0,
            0.0,
            -scale as f32,
            0.5 * cam.width_px as f32,
            0.5 * cam.height_px as f32,
        );
        let mut background = Pixmap::new(cam.width_px, cam.height_px)
            .ok_or_else(|| invalid("cannot allocate an image of this size"))?;
        background.fill(colour(cam.outside_rgb));
        let arena = Arena::new(&config.arena);
        for (rect, rgb) in [
            (arena.outer(), cam.wall_rgb),
            (arena.inner(), cam.floor_rgb),
        ] {
            let rect = world_rect(rect).ok_or_else(|| invalid("the arena has no area"))?;
            background.fill_rect(rect, &paint(rgb), transform, None);
        }
        let frame = background.clone();
        let rgb = vec![0; cam.width_px as usize * cam.height_px as usize * 3];
        Ok(Camera {
            config: cam.clone(),
            link_length_m: config.snake.link_length_m,
            link_radius_m: config.snake.link_radius_m,
            scale_px_per_m: scale,
            transform,
            background,
            frame,
            rgb,
            path_builder: Some(PathBuilder::with_capacity(
                config.snake.links as usize + 2,
                config.snake.links as usize + 2,
            )),
        })
    }

    #[must_use]
    pub fn width_px(&self) -> u32 {
        self.config.width_px
    }

    #[must_use]
    pub fn height_px(&self) -> u32 {
        self.config.height_px
    }

    #[cfg(test)]
    /// Pixels per metre.
    #[must_use]
    pub(crate) fn scale_px_per_m(&self) -> f64 {
        self.scale_px_per_m
    }

    #[cfg(test)]
    /// World → pixel transform used by render: `(col, row)` with pixel centres at whole numbers, so
    /// `(col.round(), row.round())` is the pixel that contains the point; row 0 is the top row.
    #[must_use]
    pub(crate) fn pixel_from_world(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        (
            0.5 * f64::from(self.config.width_px) + self.scale_px_per_m * x_m - 0.5,
            0.5 * f64::from(self.config.height_px) - self.scale_px_per_m * y_m - 0.5,
        )
    }

    /// Renders the frame and returns it as tightly packed RGB8 rows (width·3 bytes per row, top row first).
    /// The body is one round-joined stroke through the link ends, the head link is drawn over it in its own
    /// colour. Reuses the image buffers and the path builder; only tiny-skia's stroker allocates internally.
    pub fn render(&mut self, state: &FrameState) -> &[u8] {
        self.frame
            .data_mut()
            .copy_from_slice(self.background.data());
        let half = 0.5 * self.link_length_m;
        let end = |pose: &Pose2, sign: f64| {
            (
                (pose.x_m + sign * half * pose.yaw_rad.cos()) as f32,
                (pose.y_m + sign * half * pose.yaw_rad.sin()) as f32,
            )
        };
        let stroke = Stroke {
            width: (2.0 * self.link_radius_m) as f32,
            line_cap: LineCap::Round,
            line_join: LineJoin::Round,
            ..Stroke::default()
        };
        if let Some(head) = state.links.first() {
            let mut builder = self.path_builder.take().unwrap_or_default();
            let (x, y) = end(head, 1.0);
            builder.move_to(x, y);
            // Through each joint: the midpoint of the two link ends that meet there (they differ only by the
            // joint's tracking error), then the tail's end.
            for pair in state.links.windows(2) {
                let (ax, ay) = end(&pair[0], -1.0);
                let (bx, by) = end(&pair[1], 1.0);
                builder.line_to(0.5 * (ax + bx), 0.5 * (ay + by));
            }
            let (x, y) = end(state.links.last().unwrap_or(head), -1.0);
            builder.line_to(x, y);
            self.path_builder = Some(self.draw(builder, &stroke, self.config.body_rgb));

            let mut builder = self.path_builder.take().unwrap_or_default();
            let (x, y) = end(head, 1.0);
            builder.move_to(x, y);
            let (x, y) = end(head, -1.0);
            builder.line_to(x, y);
            self.path_builder = Some(self.draw(builder, &stroke, self.config.head_rgb));
        }
        for (rgb, rgba) in self
            .rgb
            .chunks_exact_mut(3)
            .zip(self.frame.data().chunks_exact(4))
        {
            // Every colour drawn is opaque, so premultiplied RGBA equals straight RGBA.
            rgb.copy_from_slice(&rgba[..3]);
        }
        &self.rgb
    }

    /// Strokes the path in `builder` and hands the emptied builder back.
    fn draw(&mut self, builder: PathBuilder, stroke: &Stroke, rgb: [u8; 3]) -> PathBuilder {
        match builder.finish() {
            Some(path) => {
                self.frame
                    .stroke_path(&path, &paint(rgb), stroke, self.transform, None);
                path.clear()
            }
            None => PathBuilder::new(),
        }
    }

    /// The camera config (size, view, colours).
    #[must_use]
    pub fn config(&self) -> &CameraConfig {
        &self.config
    }
}

/// A world rectangle as a tiny-skia rectangle in world units (drawn through the camera transform).
fn world_rect(rect: WorldRect) -> Option<Rect> {
    Rect::from_ltrb(
        rect.min_x_m as f32,
        rect.min_y_m as f32,
        rect.max_x_m as f32,
        rect.max_y_m as f32,
    )
}

#[cfg(test)]
#[path = "camera_tests.rs"]
mod tests;
