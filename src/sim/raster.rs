//! Raster: pixel rectangles (where the projector's snake is drawn) and the bilinear image shift of the
//! per-frame camera jitter, on packed RGB8 rows.

/// A rectangle of pixels: columns `x0..x1`, rows `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct PixelRect {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

/// How far beyond a polygon's bounding box an anti-aliased fill may touch pixels, with room to spare.
const FILL_MARGIN_PX: f32 = 2.0;

impl PixelRect {
    /// The pixels a fill of a polygon with corners in `lo..hi` (pixel coordinates) may touch, inside a
    /// `width`×`height` image; `None` when that is no pixel.
    pub fn around(lo: [f32; 2], hi: [f32; 2], width: usize, height: usize) -> Option<Self> {
        let clamp = |v: f32, max: usize| v.clamp(0.0, max as f32) as usize;
        let rect = Self {
            x0: clamp((lo[0] - FILL_MARGIN_PX).floor(), width),
            y0: clamp((lo[1] - FILL_MARGIN_PX).floor(), height),
            x1: clamp((hi[0] + FILL_MARGIN_PX).ceil(), width),
            y1: clamp((hi[1] + FILL_MARGIN_PX).ceil(), height),
        };
        (rect.x0 < rect.x1 && rect.y0 < rect.y1).then_some(rect)
    }

    /// The smallest rectangle holding both.
    pub fn union(a: Option<Self>, b: Option<Self>) -> Option<Self> {
        match (a, b) {
            (Some(a), Some(b)) => Some(Self {
                x0: a.x0.min(b.x0),
                y0: a.y0.min(b.y0),
                x1: a.x1.max(b.x1),
                y1: a.y1.max(b.y1),
            }),
            (a, None) => a,
            (None, b) => b,
        }
    }
}

/// `dst` = `src` (packed RGB8, `width`×`height`) shifted by (`whole` + `weights`/256) pixels, bilinear, edges
/// clamped: out(c, r) = in(c − dx, r − dy), from the source columns c − ix − 1 and c − ix (weights ax and
/// 256 − ax) and rows r − iy − 1 and r − iy (ay and 256 − ay). The columns whose two sources are inside the
/// image are done on whole row slices (no clamping, no gather: the compiler vectorises it); the few others
/// per pixel.
pub(super) fn shift_bilinear(
    src: &[u8],
    dst: &mut [u8],
    (width, height): (usize, usize),
    (ix, iy): (i64, i64),
    (ax, ay): (u32, u32),
) {
    debug_assert!(ax < 256 && ay < 256);
    let (w, h) = (width as i64, height as i64);
    // In u16 (exact: the weights are at most 256 and each of `top` and `bottom` is at most 255·256) and then
    // u16 × u16 products summed in u32 (at most 255·256·256 + 2¹⁵ < 2³²): SSE2 multiplies 8 u16 lanes at
    // once, and wrapping operations keep overflow checks out of the loop.
    let (ax, ay) = (ax as u16, ay as u16);
    let (bx, by) = (256 - ax, 256 - ay);
    let row_bytes = 3 * width;
    let source_row = |r: i64| {
        let start = r.clamp(0, h - 1) as usize * row_bytes;
        &src[start..start + row_bytes]
    };
    // Output columns whose source columns c − ix − 1 and c − ix both lie in 0..w.
    let (lo, hi) = ((ix + 1).clamp(0, w), (w + ix).clamp(0, w));
    let (lo, hi) = (lo as usize, hi.max(lo) as usize);
    let mix = |ua: u8, ub: u8, da: u8, db: u8| {
        let top = u16::from(ua)
            .wrapping_mul(ax)
            .wrapping_add(u16::from(ub).wrapping_mul(bx));
        let bottom = u16::from(da)
            .wrapping_mul(ax)
            .wrapping_add(u16::from(db).wrapping_mul(bx));
        (u32::from(top)
            .wrapping_mul(u32::from(ay))
            .wrapping_add(u32::from(bottom).wrapping_mul(u32::from(by)))
            .wrapping_add(1 << 15)
            >> 16) as u8
    };
    for (r, out) in (0..h).zip(dst.chunks_exact_mut(row_bytes)) {
        let sr = r - iy - 1;
        let (up, down) = (source_row(sr), source_row(sr + 1));
        let edge = |c: i64| {
            let sc = c - ix - 1;
            (
                3 * sc.clamp(0, w - 1) as usize,
                3 * (sc + 1).clamp(0, w - 1) as usize,
            )
        };
        for c in (0..lo).chain(hi..width) {
            let (a, b) = edge(c as i64);
            for k in 0..3 {
                out[3 * c + k] = mix(up[a + k], up[b + k], down[a + k], down[b + k]);
            }
        }
        if lo < hi {
            let a = 3 * (lo as i64 - ix - 1) as usize;
            let n = 3 * (hi - lo);
            for (o, (((ua, ub), da), db)) in out[3 * lo..3 * hi].iter_mut().zip(
                up[a..a + n]
                    .iter()
                    .zip(&up[a + 3..a + 3 + n])
                    .zip(&down[a..a + n])
                    .zip(&down[a + 3..a + 3 + n]),
            ) {
                *o = mix(*ua, *ub, *da, *db);
            }
        }
    }
}
