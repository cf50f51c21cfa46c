//! Solid: the walls and distractor objects as the projector's rays see them (boxes and upright cylinders on
//! the floor), with a conservative bounding test and the nearest hit with its shaded colour.

// Ray formulas read best in their textbook letters (o, d, t, a, b, c).
#![allow(clippy::many_single_char_names)]

use super::scene::{Distractor, DistractorKind};

type V3 = [f64; 3];

/// Direction toward the light in the floor plane (side faces facing it are brighter).
const LIGHT_XY: [f64; 2] = [0.6, 0.8];

/// A solid the rays can hit.
#[derive(Debug, Clone, Copy)]
pub(super) struct Solid {
    pub shape: DistractorKind,
    pub x_m: f64,
    pub y_m: f64,
    pub cos: f64,
    pub sin: f64,
    pub half_x_m: f64,
    pub half_y_m: f64,
    pub height_m: f64,
    pub rgb: [f64; 3],
    /// Its footprint's bounding box in the floor plane, widened by [`BOUNDS_MARGIN_M`]: min x, max x, min y,
    /// max y (set by [`Solid::bounded`]).
    pub bounds: [f64; 4],
}

/// How much wider than the footprint a solid's bounding box is: a ray that passes outside it cannot hit the
/// solid whatever the rounding of [`Solid::hit`], so the test only skips work.
const BOUNDS_MARGIN_M: f64 = 1e-6;

impl Solid {
    /// The solid with its [`Solid::bounds`].
    pub fn bounded(mut self) -> Self {
        let (ex, ey) = match self.shape {
            DistractorKind::Box => (
                self.cos.abs() * self.half_x_m + self.sin.abs() * self.half_y_m,
                self.sin.abs() * self.half_x_m + self.cos.abs() * self.half_y_m,
            ),
            DistractorKind::Cylinder => (self.half_x_m, self.half_x_m),
        };
        let (ex, ey) = (ex + BOUNDS_MARGIN_M, ey + BOUNDS_MARGIN_M);
        self.bounds = [self.x_m - ex, self.x_m + ex, self.y_m - ey, self.y_m + ey];
        self
    }

    /// Whether the ray from `o` along `d` may hit the solid before `t_max`: false when, over the stretch of
    /// the ray between the floor and the solid's top (a hit is there), the ray stays outside its bounding box.
    /// `inv_dz` is 1 / `d[2]` (unused when `d[2]` is all but 0): a multiplication instead of two divisions
    /// per solid and ray, whose rounding the widened bounding box absorbs.
    pub fn may_hit(&self, o: V3, d: V3, inv_dz: f64, t_max: f64) -> bool {
        let (t_lo, t_hi) = if d[2].abs() < 1e-12 {
            if o[2] < 0.0 || o[2] > self.height_m {
                return false;
            }
            (0.0, t_max)
        } else {
            let (a, b) = (-o[2] * inv_dz, (self.height_m - o[2]) * inv_dz);
            let (a, b) = if a > b { (b, a) } else { (a, b) };
            (a.max(0.0), b.min(t_max))
        };
        if t_lo > t_hi {
            return false;
        }
        if !t_hi.is_finite() {
            return true;
        }
        let (xa, xb) = (o[0] + t_lo * d[0], o[0] + t_hi * d[0]);
        let (ya, yb) = (o[1] + t_lo * d[1], o[1] + t_hi * d[1]);
        let [x0, x1, y0, y1] = self.bounds;
        xa.max(xb) >= x0 && xa.min(xb) <= x1 && ya.max(yb) >= y0 && ya.min(yb) <= y1
    }

    pub fn from_distractor(d: &Distractor) -> Self {
        Self {
            shape: d.kind,
            x_m: d.x_m,
            y_m: d.y_m,
            cos: d.yaw_rad.cos(),
            sin: d.yaw_rad.sin(),
            half_x_m: d.half_x_m,
            half_y_m: d.half_y_m,
            height_m: d.height_m,
            rgb: d.rgb.map(f64::from),
            bounds: [0.0; 4],
        }
        .bounded()
    }

    /// Nearest hit in front of `o` along `d`: (distance parameter, shaded colour).
    pub fn hit(&self, o: V3, d: V3) -> Option<(f64, [f64; 3])> {
        let (ox, oy) = (o[0] - self.x_m, o[1] - self.y_m);
        let shade = |normal: [f64; 2]| {
            let lambert = (normal[0] * LIGHT_XY[0] + normal[1] * LIGHT_XY[1]).max(0.0);
            let f = 0.55 + 0.35 * lambert;
            self.rgb.map(|c| c * f)
        };
        match self.shape {
            DistractorKind::Box => {
                // Into the box frame.
                let lo = [
                    ox * self.cos + oy * self.sin,
                    -ox * self.sin + oy * self.cos,
                    o[2],
                ];
                let ld = [
                    d[0] * self.cos + d[1] * self.sin,
                    -d[0] * self.sin + d[1] * self.cos,
                    d[2],
                ];
                let bounds = [
                    [-self.half_x_m, self.half_x_m],
                    [-self.half_y_m, self.half_y_m],
                    [0.0, self.height_m],
                ];
                let (mut t_in, mut t_out, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
                for k in 0..3 {
                    if ld[k].abs() < 1e-12 {
                        if lo[k] < bounds[k][0] || lo[k] > bounds[k][1] {
                            return None;
                        }
                        continue;
                    }
                    let (mut a, mut b) = (
                        (bounds[k][0] - lo[k]) / ld[k],
                        (bounds[k][1] - lo[k]) / ld[k],
                    );
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                    }
                    if a > t_in {
                        t_in = a;
                        axis = k;
                    }
                    t_out = t_out.min(b);
                }
                if t_in > t_out || t_in <= 1e-9 {
                    return None;
                }
                let colour = match axis {
                    2 => self.rgb,
                    0 => {
                        let s = -ld[0].signum();
                        shade([s * self.cos, s * self.sin])
                    }
                    _ => {
                        let s = -ld[1].signum();
                        shade([-s * self.sin, s * self.cos])
                    }
                };
                Some((t_in, colour))
            }
            DistractorKind::Cylinder => {
                let r = self.half_x_m;
                let mut best: Option<(f64, [f64; 3])> = None;
                let a = d[0] * d[0] + d[1] * d[1];
                if a > 1e-12 {
                    let b = 2.0 * (ox * d[0] + oy * d[1]);
                    let c = ox * ox + oy * oy - r * r;
                    let disc = b * b - 4.0 * a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        let z = o[2] + t * d[2];
                        if t > 1e-9 && (0.0..=self.height_m).contains(&z) {
                            let n = [(ox + t * d[0]) / r, (oy + t * d[1]) / r];
                            best = Some((t, shade(n)));
                        }
                    }
                }
                if d[2] < 0.0 {
                    let t = (self.height_m - o[2]) / d[2];
                    let (px, py) = (ox + t * d[0], oy + t * d[1]);
                    if t > 1e-9 && px * px + py * py <= r * r && best.is_none_or(|(b, _)| t < b) {
                        best = Some((t, self.rgb));
                    }
                }
                best
            }
        }
    }
}
