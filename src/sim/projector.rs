//! Projector: reads a [`FrameState`], an episode's drawn camera pose, look and distractors, writes the RGB8
//! image of one camera that sees the planar world in 3-D.
//!
//! How a frame is made (a documented approximation of a 3-D render, cheap enough to run per frame):
//! - The static world is ray cast once per episode (2×2 samples per pixel, so edges are anti-aliased): the
//!   floor plane z = 0 (textured inside the walls, `outside_rgb` beyond), the walls as boxes
//!   [`WALL_HEIGHT_M`] high and the distractors as boxes and upright cylinders of their drawn heights, side
//!   faces shaded by a fixed light. Rays that hit nothing see `outside_rgb`. A camera carried by the head
//!   moves, so its background is ray cast every frame with one sample per pixel.
//! - The snake is flat on the floor (z = 0): each link is a capsule outline projected through the camera
//!   (clipped at the near plane), filled anti-aliased by tiny-skia. Because it lies on the floor, a pixel
//!   shows it only where that pixel's ray first hits the floor; elsewhere (walls and objects in front) the
//!   background is put back, weighted by the fraction of the pixel's samples that hit the floor.
//! - The overhead camera without a drawn pose is orthographic, as today's camera (then only the tops of the
//!   walls and objects are seen); with a drawn pose every camera is a pinhole camera.
//! - The light (colour temperature, brightness, contrast) is applied to the colours drawn; blur, sensor noise
//!   and a per-frame image shift (jitter, bilinear) are applied to the finished frame.

// Ray and projection formulas read best in their textbook letters (o, d, t, a, b, c).
#![allow(clippy::many_single_char_names)]

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Transform};

use super::arena::{Arena, Rect};
use super::config::SimConfig;
use super::draws::{Appearance, CameraDraw};
use super::look::{Look, round_to_u8};
use super::raster::{PixelRect, shift_bilinear};
use super::rig::{CameraKind, WALL_HEIGHT_M};
use super::scene::{Distractor, DistractorKind};
use super::solid::Solid;
use crate::schema::frame::{FrameState, Pose2};

type V3 = [f64; 3];

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Points closer to a pinhole camera than this (along its axis) are clipped.
const NEAR_M: f64 = 0.02;
/// How much wider than its corners' projections a solid's image rectangle is (rounding, with room to spare).
const RECT_MARGIN_PX: f64 = 1.0;
/// Points per half circle of a link's capsule outline.
const CAP_POINTS: usize = 7;

/// How world points map to pixels.
#[derive(Debug, Clone, Copy)]
enum Lens {
    /// Straight down; pixel = centre + scale·(x, −y).
    Ortho { scale_px_per_m: f64 },
    /// A pinhole camera at `eye` with forward/right/up axes.
    Pinhole {
        eye: V3,
        forward: V3,
        right: V3,
        up: V3,
        focal_px: f64,
    },
}

/// One camera's renderer for one episode.
pub(crate) struct Projector {
    draw: CameraDraw,
    look: Look,
    width_px: u32,
    height_px: u32,
    view_m: f64,
    floor: Rect,
    solids: Vec<Solid>,
    link_length_m: f64,
    link_radius_m: f64,
    body_rgb: [u8; 3],
    head_rgb: [u8; 3],
    /// Moves with the head: the background is cast every frame.
    carried: bool,
    background: Pixmap,
    /// Per pixel: the fraction (of 255) of the samples whose ray first hit the floor plane.
    ground_coverage: Vec<u8>,
    /// Pixels with coverage below 255, where the background is put back over the snake, in pixel order.
    occluded: Vec<(u32, u8)>,
    /// Per image row, the index of its first entry in `occluded` (one more entry than rows).
    occluded_rows: Vec<u32>,
    /// The background as packed RGB8 rows.
    background_rgb: Vec<u8>,
    /// The frame before jitter, blur and noise, as packed RGB8 rows: the background with the snake.
    clean_rgb: Vec<u8>,
    /// The pixels the snake was drawn on in the last frame (its projected outline's bounding box, widened):
    /// the only ones of `frame` and `clean_rgb` that differ from the background.
    drawn: Option<PixelRect>,
    /// The pixels the snake is drawn on in this frame, grown by `add_capsule`.
    drawing: Option<PixelRect>,
    /// Every pixel of `frame` and `clean_rgb` must be made again (the first frame, a new background).
    repaint_all: bool,
    frame: Pixmap,
    rgb: Vec<u8>,
    scratch: Vec<u8>,
    jitter_rng: ChaCha8Rng,
    /// Reused by `cast_background`: per solid, a lower bound of its distance from the eye.
    near_m: Vec<f64>,
    outline: Vec<V3>,
    clipped: Vec<V3>,
    path_builder: Option<PathBuilder>,
}

impl std::fmt::Debug for Projector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Projector")
            .field("camera", &self.draw.spec.name)
            .field("pose", &self.draw.pose)
            .finish_non_exhaustive()
    }
}

impl Projector {
    /// A renderer for `camera` in an episode with `appearance` (today's look when `None`) and `distractors`.
    /// `sim` must be valid (checked by the farm). Casts the background of a static camera.
    #[must_use]
    pub fn new(
        sim: &SimConfig,
        camera: &CameraDraw,
        appearance: Option<&Appearance>,
        distractors: &[Distractor],
    ) -> Self {
        let fixed = Appearance::fixed(sim);
        let look = Look::new(appearance.unwrap_or(&fixed));
        let arena = Arena::new(&sim.arena);
        let wall = look.appearance().wall_rgb.map(f64::from);
        let mut solids: Vec<Solid> = arena
            .wall_boxes()
            .iter()
            .map(|&[x, y, hx, hy]| {
                Solid {
                    shape: DistractorKind::Box,
                    x_m: x,
                    y_m: y,
                    cos: 1.0,
                    sin: 0.0,
                    half_x_m: hx,
                    half_y_m: hy,
                    height_m: WALL_HEIGHT_M,
                    rgb: wall,
                    bounds: [0.0; 4],
                }
                .bounded()
            })
            .collect();
        solids.extend(distractors.iter().map(Solid::from_distractor));
        let (w, h) = (sim.camera.width_px, sim.camera.height_px);
        let pixels = w as usize * h as usize;
        let background = Pixmap::new(w, h).expect("invariant: validated image size");
        let mut projector = Self {
            body_rgb: look.lit(look.appearance().body_rgb),
            head_rgb: look.lit(look.appearance().head_rgb),
            draw: camera.clone(),
            look,
            width_px: w,
            height_px: h,
            view_m: sim.camera.view_m,
            floor: arena.inner(),
            solids,
            link_length_m: sim.snake.link_length_m,
            link_radius_m: sim.snake.link_radius_m,
            carried: camera.spec.kind == CameraKind::Head,
            frame: background.clone(),
            background,
            ground_coverage: vec![255; pixels],
            occluded: Vec::new(),
            occluded_rows: vec![0; h as usize + 1],
            background_rgb: vec![0; pixels * 3],
            clean_rgb: vec![0; pixels * 3],
            drawn: None,
            drawing: None,
            repaint_all: true,
            rgb: vec![0; pixels * 3],
            scratch: Vec::new(),
            jitter_rng: ChaCha8Rng::seed_from_u64(camera.jitter_seed),
            near_m: Vec::new(),
            outline: Vec::with_capacity(2 * CAP_POINTS),
            clipped: Vec::with_capacity(2 * CAP_POINTS + 2),
            path_builder: Some(PathBuilder::new()),
        };
        if !projector.carried {
            let lens = projector.lens(None);
            projector.cast_background(lens, 2);
        }
        projector
    }

    /// The lens at this frame (`head`: the head link's pose, for a carried camera).
    fn lens(&self, head: Option<Pose2>) -> Lens {
        let p = self.draw.pose;
        if !self.draw.randomised && self.draw.spec.kind == CameraKind::Overhead {
            return Lens::Ortho {
                scale_px_per_m: f64::from(self.width_px) / self.view_m,
            };
        }
        let (x_m, y_m, yaw_rad) = match (self.carried, head) {
            (true, Some(head)) => {
                let (sin, cos) = head.yaw_rad.sin_cos();
                (
                    head.x_m + p.x_m * cos - p.y_m * sin,
                    head.y_m + p.x_m * sin + p.y_m * cos,
                    head.yaw_rad + p.yaw_rad,
                )
            }
            _ => (p.x_m, p.y_m, p.yaw_rad),
        };
        let (sy, cy) = yaw_rad.sin_cos();
        let (sp, cp) = p.pitch_rad.sin_cos();
        let forward = [cy * cp, sy * cp, -sp];
        let right = [sy, -cy, 0.0];
        Lens::Pinhole {
            eye: [x_m, y_m, p.height_m],
            forward,
            right,
            up: cross(right, forward),
            focal_px: 0.5 * f64::from(self.width_px) / (0.5 * p.fov_rad).tan(),
        }
    }

    /// The ray through the continuous pixel position (px, py) (pixel (c, r) covers [c, c+1] × [r, r+1]).
    fn ray(&self, lens: Lens, px: f64, py: f64) -> (V3, V3) {
        let (hw, hh) = (
            0.5 * f64::from(self.width_px),
            0.5 * f64::from(self.height_px),
        );
        match lens {
            Lens::Ortho { scale_px_per_m } => (
                [
                    (px - hw) / scale_px_per_m,
                    -(py - hh) / scale_px_per_m,
                    100.0,
                ],
                [0.0, 0.0, -1.0],
            ),
            Lens::Pinhole {
                eye,
                forward,
                right,
                up,
                focal_px,
            } => {
                let (a, b) = ((px - hw) / focal_px, -(py - hh) / focal_px);
                (
                    eye,
                    [0, 1, 2].map(|k| forward[k] + a * right[k] + b * up[k]),
                )
            }
        }
    }

    /// The colour a ray sees (before the light) and whether it hit the floor plane first. `near_m[i]` is a
    /// lower bound of the distance from a pinhole camera's eye to solid `i` (empty for other lenses): a solid
    /// farther than the floor hit is not tested.
    /// `seen[i]` false says that solid `i` cannot be hit by this ray (it projects elsewhere in the image); an
    /// empty `seen` tests every solid.
    fn trace(&self, o: V3, d: V3, near_m: &[f64], seen: &[bool]) -> ([f64; 3], bool) {
        let outside = self.look.appearance().outside_rgb.map(f64::from);
        let (mut best_t, mut colour, mut ground) = (f64::INFINITY, outside, false);
        if d[2] < 0.0 {
            let t = -o[2] / d[2];
            let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
            best_t = t;
            ground = true;
            if self.floor.contains(x, y) {
                colour = self.look.floor_at(x, y);
            }
        }
        let ground_m = best_t * dot(d, d).sqrt();
        let inv_dz = 1.0 / d[2];
        for (i, solid) in self.solids.iter().enumerate() {
            if !seen.get(i).copied().unwrap_or(true)
                || near_m.get(i).is_some_and(|&near| near >= ground_m)
                || !solid.may_hit(o, d, inv_dz, best_t)
            {
                continue;
            }
            if let Some((t, c)) = solid.hit(o, d)
                && t < best_t
            {
                best_t = t;
                colour = c;
                ground = false;
            }
        }
        (colour, ground)
    }

    /// The rectangle of the image (left, right, top, bottom in pixels, widened by [`RECT_MARGIN_PX`]) that
    /// holds every point of `solid` as `lens` sees it: the bounding box of its bounding box's 8 corners
    /// projected (the projection of a box in front of a pinhole camera lies in the convex hull of its
    /// corners'). `None` when a corner is not in front of the camera: then every ray is tested.
    fn image_rect(&self, lens: Lens, solid: &Solid) -> Option<[f64; 4]> {
        let (hw, hh) = (
            0.5 * f64::from(self.width_px),
            0.5 * f64::from(self.height_px),
        );
        let [x0, x1, y0, y1] = solid.bounds;
        let mut rect = [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for (x, y, z) in [x0, x1]
            .into_iter()
            .flat_map(|x| [y0, y1].map(|y| (x, y)))
            .flat_map(|(x, y)| [0.0, solid.height_m].map(|z| (x, y, z)))
        {
            let (px, py) = match lens {
                Lens::Ortho { scale_px_per_m } => {
                    (hw + scale_px_per_m * x, hh - scale_px_per_m * y)
                }
                Lens::Pinhole {
                    eye,
                    forward,
                    right,
                    up,
                    focal_px,
                } => {
                    let d = [x - eye[0], y - eye[1], z - eye[2]];
                    let depth = dot(d, forward);
                    if depth <= NEAR_M {
                        return None;
                    }
                    (
                        hw + focal_px * dot(d, right) / depth,
                        hh - focal_px * dot(d, up) / depth,
                    )
                }
            };
            rect = [
                rect[0].min(px),
                rect[1].max(px),
                rect[2].min(py),
                rect[3].max(py),
            ];
        }
        Some([
            rect[0] - RECT_MARGIN_PX,
            rect[1] + RECT_MARGIN_PX,
            rect[2] - RECT_MARGIN_PX,
            rect[3] + RECT_MARGIN_PX,
        ])
    }

    /// Ray casts the static world into the background with `samples`² rays per pixel.
    fn cast_background(&mut self, lens: Lens, samples: u32) {
        let n = f64::from(samples * samples);
        self.occluded.clear();
        let mut near_m = std::mem::take(&mut self.near_m);
        near_m.clear();
        if let Lens::Pinhole { eye, .. } = lens {
            // The distance in the floor plane from the eye to the solid's footprint.
            near_m.extend(self.solids.iter().map(|s| {
                let (ex, ey) = (eye[0] - s.x_m, eye[1] - s.y_m);
                match s.shape {
                    DistractorKind::Box => {
                        let lx = (ex * s.cos + ey * s.sin).abs() - s.half_x_m;
                        let ly = (-ex * s.sin + ey * s.cos).abs() - s.half_y_m;
                        lx.max(0.0).hypot(ly.max(0.0))
                    }
                    DistractorKind::Cylinder => (ex.hypot(ey) - s.half_x_m).max(0.0),
                }
            }));
        }
        let rects: Vec<Option<[f64; 4]>> = self
            .solids
            .iter()
            .map(|s| self.image_rect(lens, s))
            .collect();
        let mut seen = vec![true; rects.len()];
        for row in 0..self.height_px {
            self.occluded_rows[row as usize] = self.occluded.len() as u32;
            let (top, bottom) = (f64::from(row), f64::from(row + 1));
            for col in 0..self.width_px {
                let (left, right) = (f64::from(col), f64::from(col + 1));
                for (seen, rect) in seen.iter_mut().zip(&rects) {
                    *seen = rect.is_none_or(|[x0, x1, y0, y1]| {
                        right >= x0 && left <= x1 && bottom >= y0 && top <= y1
                    });
                }
                let mut sum = [0.0; 3];
                let mut on_ground = 0u32;
                for sy in 0..samples {
                    for sx in 0..samples {
                        let px = f64::from(col) + (f64::from(sx) + 0.5) / f64::from(samples);
                        let py = f64::from(row) + (f64::from(sy) + 0.5) / f64::from(samples);
                        let (o, d) = self.ray(lens, px, py);
                        let (c, g) = self.trace(o, d, &near_m, &seen);
                        for k in 0..3 {
                            sum[k] += c[k];
                        }
                        on_ground += u32::from(g);
                    }
                }
                let rgb = self.look.lit_f64(sum.map(|s| s / n));
                let i = (row * self.width_px + col) as usize;
                self.background.data_mut()[4 * i..4 * i + 4]
                    .copy_from_slice(&[rgb[0], rgb[1], rgb[2], 255]);
                self.background_rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
                let coverage = round_to_u8(255.0 * f64::from(on_ground) / n);
                self.ground_coverage[i] = coverage;
                if coverage < 255 {
                    self.occluded.push((i as u32, coverage));
                }
            }
        }
        self.occluded_rows[self.height_px as usize] = self.occluded.len() as u32;
        self.near_m = near_m;
        self.repaint_all = true;
    }

    /// Renders the frame; returns packed RGB8 rows, top row first.
    ///
    /// Only the pixels the snake covers change from frame to frame (for a static camera): the last frame's
    /// snake is wiped by putting the background back in its rectangle, the new one is filled, and only the
    /// union of the two rectangles is blended with the occluders and packed to RGB. The result is the same
    /// as repainting the whole frame (tested): outside those rectangles the frame is the background, and the
    /// occlusion blend leaves a pixel equal to the background unchanged.
    pub fn render(&mut self, state: &FrameState) -> &[u8] {
        let lens = self.lens(state.links.first().copied());
        if self.carried {
            self.cast_background(lens, 1);
        }
        let full = PixelRect {
            x0: 0,
            y0: 0,
            x1: self.width_px as usize,
            y1: self.height_px as usize,
        };
        let wiped = if self.repaint_all {
            Some(full)
        } else {
            self.drawn
        };
        if let Some(rect) = wiped {
            self.restore(rect);
        }
        self.drawing = None;
        if let Some((head, body)) = state.links.split_first() {
            let mut builder = self.path_builder.take().unwrap_or_default();
            for link in body {
                self.add_capsule(&mut builder, lens, *link);
            }
            builder = self.fill(builder, self.body_rgb);
            self.add_capsule(&mut builder, lens, *head);
            self.path_builder = Some(self.fill(builder, self.head_rgb));
        }
        let changed = PixelRect::union(wiped, self.drawing);
        if let Some(rect) = changed {
            self.blend_occluders(rect);
            self.pack(rect);
        }
        self.drawn = self.drawing;
        self.repaint_all = false;
        let width = self.width_px as usize;
        if self.draw.jitter_px > 0.0 {
            self.shift();
            self.look
                .post(&mut self.rgb, width, state.frame_index, &mut self.scratch);
        } else if self.look.post_is_identity() {
            return &self.clean_rgb;
        } else {
            self.look.post_into(
                &self.clean_rgb,
                &mut self.rgb,
                width,
                state.frame_index,
                &mut self.scratch,
            );
        }
        &self.rgb
    }

    /// Puts the background back into `rect` of the RGBA frame.
    fn restore(&mut self, rect: PixelRect) {
        let row_bytes = 4 * self.width_px as usize;
        let (frame, background) = (self.frame.data_mut(), self.background.data());
        for row in rect.y0..rect.y1 {
            let span = row * row_bytes + 4 * rect.x0..row * row_bytes + 4 * rect.x1;
            frame[span.clone()].copy_from_slice(&background[span]);
        }
    }

    /// Puts the background back over the snake where a wall or an object hides the floor, in `rect`.
    fn blend_occluders(&mut self, rect: PixelRect) {
        let width = self.width_px as usize;
        let (frame, background) = (self.frame.data_mut(), self.background.data());
        for row in rect.y0..rect.y1 {
            let entries = &self.occluded
                [self.occluded_rows[row] as usize..self.occluded_rows[row + 1] as usize];
            let (lo, hi) = (
                (row * width + rect.x0) as u32,
                (row * width + rect.x1) as u32,
            );
            let from = entries.partition_point(|&(i, _)| i < lo);
            for &(i, coverage) in entries[from..].iter().take_while(|&&(i, _)| i < hi) {
                let i = 4 * i as usize;
                let cov = u32::from(coverage);
                for k in i..i + 3 {
                    let (f, b) = (u32::from(frame[k]), u32::from(background[k]));
                    frame[k] = ((f * cov + b * (255 - cov) + 127) / 255) as u8;
                }
            }
        }
    }

    /// Packs `rect` of the RGBA frame into the RGB frame (every colour drawn is opaque, so premultiplied RGBA
    /// is straight RGBA).
    fn pack(&mut self, rect: PixelRect) {
        let width = self.width_px as usize;
        let rgba = self.frame.data();
        for row in rect.y0..rect.y1 {
            let (a, b) = (row * width + rect.x0, row * width + rect.x1);
            for (rgb, px) in self.clean_rgb[3 * a..3 * b]
                .chunks_exact_mut(3)
                .zip(rgba[4 * a..4 * b].chunks_exact(4))
            {
                rgb.copy_from_slice(&px[..3]);
            }
        }
    }

    /// The finished frame before blur and noise: the packed frame shifted by this frame's jitter (bilinear,
    /// edges clamped). Only with jitter.
    fn shift(&mut self) {
        let mut normal = || {
            let u1 = 1.0 - self.jitter_rng.random::<f64>();
            let u2 = self.jitter_rng.random::<f64>();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let (dx, dy) = (
            normal() * self.draw.jitter_px,
            normal() * self.draw.jitter_px,
        );
        let (fx, fy) = (dx.floor(), dy.floor());
        let weights = (((dx - fx) * 256.0) as u32, ((dy - fy) * 256.0) as u32);
        shift_bilinear(
            &self.clean_rgb,
            &mut self.rgb,
            (self.width_px as usize, self.height_px as usize),
            (fx as i64, fy as i64),
            weights,
        );
    }

    /// Adds a link's capsule outline (on the floor), projected and clipped, as a closed sub-path.
    fn add_capsule(&mut self, builder: &mut PathBuilder, lens: Lens, link: Pose2) {
        let half = 0.5 * self.link_length_m;
        let r = self.link_radius_m;
        let (sin, cos) = link.yaw_rad.sin_cos();
        self.outline.clear();
        for (centre, from) in [
            (half, -std::f64::consts::FRAC_PI_2),
            (-half, std::f64::consts::FRAC_PI_2),
        ] {
            for k in 0..CAP_POINTS {
                let a = from + std::f64::consts::PI * k as f64 / (CAP_POINTS - 1) as f64;
                let (lx, ly) = (centre + r * a.cos(), r * a.sin());
                self.outline.push([
                    link.x_m + lx * cos - ly * sin,
                    link.y_m + lx * sin + ly * cos,
                    0.0,
                ]);
            }
        }
        let (hw, hh) = (
            0.5 * f64::from(self.width_px),
            0.5 * f64::from(self.height_px),
        );
        self.clipped.clear();
        match lens {
            Lens::Ortho { scale_px_per_m } => {
                self.clipped.extend(
                    self.outline
                        .iter()
                        .map(|p| [hw + scale_px_per_m * p[0], hh - scale_px_per_m * p[1], 0.0]),
                );
            }
            Lens::Pinhole {
                eye,
                forward,
                right,
                up,
                focal_px,
            } => {
                // Into camera coordinates (right, up, depth), then clip depth ≥ NEAR_M (Sutherland–Hodgman).
                let n = self.outline.len();
                let cam = |p: V3| {
                    let d = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
                    [dot(d, right), dot(d, up), dot(d, forward)]
                };
                for i in 0..n {
                    let (a, b) = (cam(self.outline[i]), cam(self.outline[(i + 1) % n]));
                    let (a_in, b_in) = (a[2] >= NEAR_M, b[2] >= NEAR_M);
                    if a_in {
                        self.clipped.push(a);
                    }
                    if a_in != b_in {
                        let t = (NEAR_M - a[2]) / (b[2] - a[2]);
                        self.clipped
                            .push([0, 1, 2].map(|k| a[k] + t * (b[k] - a[k])));
                    }
                }
                for p in &mut self.clipped {
                    *p = [
                        hw + focal_px * p[0] / p[2],
                        hh - focal_px * p[1] / p[2],
                        0.0,
                    ];
                }
            }
        }
        // A polygon of fewer than 3 corners (a link all but behind a pinhole camera) covers no pixel, nor does
        // one wholly outside the image (a link just past the near plane projects far off it). Neither is added:
        // clamped, such a polygon can collapse onto one line, and a path that is only that (the head camera's
        // view of the body below it) is one tiny-skia refuses to fill, with a warning. The pixels are the same.
        if self.clipped.len() < 3 || self.outside_image() {
            return;
        }
        // Far outside the image tiny-skia gains nothing; keep coordinates in a range f32 handles well.
        let limit = 16.0 * f64::from(self.width_px.max(self.height_px));
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for (i, p) in self.clipped.iter().enumerate() {
            let (x, y) = (
                p[0].clamp(-limit, limit) as f32,
                p[1].clamp(-limit, limit) as f32,
            );
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x), hi[1].max(y)];
            if i == 0 {
                builder.move_to(x, y);
            } else {
                builder.line_to(x, y);
            }
        }
        builder.close();
        let rect = PixelRect::around(lo, hi, self.width_px as usize, self.height_px as usize);
        self.drawing = PixelRect::union(self.drawing, rect);
    }

    /// Whether the projected polygon in `clipped` (pixel coordinates) lies wholly outside the image: its
    /// bounding box does not overlap the image's interior.
    fn outside_image(&self) -> bool {
        let (w, h) = (f64::from(self.width_px), f64::from(self.height_px));
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &self.clipped {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        hi[0] <= 0.0 || lo[0] >= w || hi[1] <= 0.0 || lo[1] >= h
    }

    /// Fills the path in `builder` (pixel coordinates) and hands the emptied builder back.
    fn fill(&mut self, builder: PathBuilder, rgb: [u8; 3]) -> PathBuilder {
        match builder.finish() {
            Some(path) => {
                let mut paint = Paint::default();
                paint.set_color(Color::from_rgba8(rgb[0], rgb[1], rgb[2], 255));
                paint.anti_alias = true;
                self.frame.fill_path(
                    &path,
                    &paint,
                    FillRule::Winding,
                    Transform::identity(),
                    None,
                );
                path.clear()
            }
            None => PathBuilder::new(),
        }
    }
}

#[cfg(test)]
#[path = "projector_tests.rs"]
mod tests;
