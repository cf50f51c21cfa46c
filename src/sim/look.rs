//! Look: reads an episode's drawn [`Appearance`], writes floor texture colours, the light's per-channel lookup
//! table (colour temperature, brightness, contrast) and the sensor's per-frame blur and noise.
//!
//! The light is applied to colours before they are drawn (the background once per episode, the robot's two
//! colours once), so it costs nothing per frame; blur and noise run on every frame. The noise is a table of
//! 65,536 Gaussian values per episode, read from an offset drawn per frame: deterministic and cheap.

use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use super::domain::Texture;
use super::draws::{Appearance, NEUTRAL_K};

/// Size of the sensor-noise table (a power of two, larger than any frame of the default size).
const NOISE_TABLE_LEN: usize = 1 << 16;

/// The drawn appearance made ready for rendering.
#[derive(Debug, Clone)]
pub(crate) struct Look {
    appearance: Appearance,
    /// Output value per input value, per channel.
    lut: [[u8; 256]; 3],
    /// Blur weight of each of the 4 neighbours' rows/columns in 1/256 (0: no blur).
    blur_q8: u32,
    noise: Vec<i8>,
    /// The stripes' direction: `texture_angle_rad.sin_cos()`.
    stripe_sin_cos: (f64, f64),
}

/// `x.floor()`, the same value (but for the sign of a zero result) without a call: the baseline x86-64 target
/// has no rounding instruction, so `f64::floor` is a library call, and the ray cast takes several per ray.
#[must_use]
pub(crate) fn floor_f64(x: f64) -> f64 {
    // Every float of magnitude 2⁵² or more is an integer; below, the truncation is exact.
    if x.abs() < 4_503_599_627_370_496.0 {
        let t = x as i64 as f64;
        if t > x { t - 1.0 } else { t }
    } else {
        x
    }
}

/// `c.round().clamp(0.0, 255.0) as u8` without a call to `round` (see [`floor_f64`]): the same byte for
/// every `c`, NaN included.
#[must_use]
pub(crate) fn round_to_u8(c: f64) -> u8 {
    if c.is_nan() || c <= 0.0 {
        return 0;
    }
    if c >= 255.0 {
        return 255;
    }
    // 0 < c < 255: truncation and its remainder are exact; round() rounds halves away from zero.
    let t = c as u32;
    (t + u32::from(c - f64::from(t) >= 0.5)) as u8
}

/// splitmix64: a well-mixed hash of one word.
#[must_use]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The colour of a black body at `kelvin` as RGB in 0–255 (T. Helland's fit of the CIE data).
fn kelvin_rgb(kelvin: f64) -> [f64; 3] {
    let t = kelvin / 100.0;
    let r = if t <= 66.0 {
        255.0
    } else {
        329.698_727_446 * (t - 60.0).powf(-0.133_204_759_2)
    };
    let g = if t <= 66.0 {
        99.470_802_586_1 * t.ln() - 161.119_568_166_1
    } else {
        288.122_169_528_3 * (t - 60.0).powf(-0.075_514_849_2)
    };
    let b = if t >= 66.0 {
        255.0
    } else if t <= 19.0 {
        0.0
    } else {
        138.517_731_223_1 * (t - 10.0).ln() - 305.044_792_730_7
    };
    [r, g, b].map(|c| c.clamp(1.0, 255.0))
}

impl Look {
    #[must_use]
    pub fn new(appearance: &Appearance) -> Self {
        let light = kelvin_rgb(appearance.colour_temperature_k);
        let neutral = kelvin_rgb(NEUTRAL_K);
        let mut lut = [[0u8; 256]; 3];
        for (channel, table) in lut.iter_mut().enumerate() {
            let gain = light[channel] / neutral[channel];
            for (v, out) in table.iter_mut().enumerate() {
                let lit =
                    (v as f64 * gain - 128.0) * appearance.contrast + 128.0 + appearance.brightness;
                *out = lit.round().clamp(0.0, 255.0) as u8;
            }
        }
        let noise = if appearance.noise_std > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(appearance.noise_seed);
            (0..NOISE_TABLE_LEN)
                .map(|_| {
                    // Box–Muller: one normal value per pair of uniforms.
                    let u1 = 1.0 - rng.random::<f64>();
                    let u2 = rng.random::<f64>();
                    let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    (normal * appearance.noise_std).round().clamp(-127.0, 127.0) as i8
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            appearance: appearance.clone(),
            lut,
            blur_q8: (appearance.blur * 256.0).round() as u32,
            noise,
            stripe_sin_cos: appearance.texture_angle_rad.sin_cos(),
        }
    }

    #[must_use]
    pub fn appearance(&self) -> &Appearance {
        &self.appearance
    }

    /// A colour under this episode's light.
    #[must_use]
    pub(crate) fn lit(&self, rgb: [u8; 3]) -> [u8; 3] {
        [
            self.lut[0][rgb[0] as usize],
            self.lut[1][rgb[1] as usize],
            self.lut[2][rgb[2] as usize],
        ]
    }

    /// A colour given as floats in 0–255 under this episode's light.
    #[must_use]
    pub(crate) fn lit_f64(&self, rgb: [f64; 3]) -> [u8; 3] {
        self.lit(rgb.map(round_to_u8))
    }

    /// The floor's colour (before the light) at a world point.
    #[must_use]
    pub(crate) fn floor_at(&self, x_m: f64, y_m: f64) -> [f64; 3] {
        let a = &self.appearance;
        let shade = match a.texture {
            Texture::Plain => 0.0,
            Texture::Checker => {
                let (i, j) = (
                    floor_f64(x_m / a.texture_scale_m) as i64,
                    floor_f64(y_m / a.texture_scale_m) as i64,
                );
                ((i + j) & 1) as f64
            }
            Texture::Stripes => {
                let (sin, cos) = self.stripe_sin_cos;
                (floor_f64((x_m * cos + y_m * sin) / a.texture_scale_m) as i64 & 1) as f64
            }
            Texture::Noise => {
                let s = a.texture_scale_m;
                (2.0 * value_noise(x_m / s, y_m / s, a.texture_seed)
                    + value_noise(2.0 * x_m / s, 2.0 * y_m / s, a.texture_seed ^ 1))
                    / 3.0
            }
        };
        let factor = 1.0 - a.texture_contrast * shade;
        a.floor_rgb.map(|c| f64::from(c) * factor)
    }

    /// Blur and sensor noise of frame `frame_index`, in place on packed RGB8 rows; `scratch` is reused.
    pub(crate) fn post(
        &self,
        rgb: &mut [u8],
        width_px: usize,
        frame_index: u64,
        scratch: &mut Vec<u8>,
    ) {
        if self.blur_q8 > 0 {
            blur_rows(rgb, width_px, self.blur_q8, scratch);
            blur_columns(scratch, rgb, width_px, self.blur_q8);
        }
        self.add_noise(rgb, frame_index);
    }

    /// The sensor noise of frame `frame_index`, in place.
    fn add_noise(&self, rgb: &mut [u8], frame_index: u64) {
        for (image, table) in self.noise_runs(rgb.len(), frame_index) {
            for (v, n) in rgb[image].iter_mut().zip(&self.noise[table]) {
                *v = (i16::from(*v) + i16::from(*n)).clamp(0, 255) as u8;
            }
        }
    }

    /// Like [`Look::post`], reading `src` and writing `dst` (as long): the same bytes as copying `src` to
    /// `dst` and posting it in place, without the copy.
    pub(crate) fn post_into(
        &self,
        src: &[u8],
        dst: &mut [u8],
        width_px: usize,
        frame_index: u64,
        scratch: &mut Vec<u8>,
    ) {
        if self.blur_q8 > 0 {
            blur_rows(src, width_px, self.blur_q8, scratch);
            blur_columns(scratch, dst, width_px, self.blur_q8);
            self.add_noise(dst, frame_index);
            return;
        }
        if self.noise.is_empty() {
            dst.copy_from_slice(src);
            return;
        }
        for (image, table) in self.noise_runs(src.len(), frame_index) {
            for ((v, s), n) in dst[image.clone()]
                .iter_mut()
                .zip(&src[image])
                .zip(&self.noise[table])
            {
                *v = (i16::from(*s) + i16::from(*n)).clamp(0, 255) as u8;
            }
        }
    }

    /// Whether [`Look::post`] leaves every frame as it is (no blur, no noise).
    pub(crate) fn post_is_identity(&self) -> bool {
        self.blur_q8 == 0 && self.noise.is_empty()
    }

    /// The noise of frame `frame_index` over `len` bytes: (bytes of the image, entries of the table) in runs,
    /// the table read from an offset drawn per frame on, wrapping around (runs the compiler vectorises).
    /// None without noise.
    fn noise_runs(
        &self,
        len: usize,
        frame_index: u64,
    ) -> impl Iterator<Item = (std::ops::Range<usize>, std::ops::Range<usize>)> {
        let mut offset =
            mix64(self.appearance.noise_seed ^ mix64(frame_index)) as usize & (NOISE_TABLE_LEN - 1);
        let mut done = if self.noise.is_empty() { len } else { 0 };
        std::iter::from_fn(move || {
            if done >= len {
                return None;
            }
            let run = (len - done).min(NOISE_TABLE_LEN - offset);
            let out = (done..done + run, offset..offset + run);
            done += run;
            offset = 0;
            Some(out)
        })
    }
}

/// Smooth value noise in [0, 1]: a random value per lattice point, interpolated with a smoothstep.
fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (x0, y0) = (floor_f64(x), floor_f64(y));
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let lattice = |i: i64, j: i64| {
        let h = mix64(seed ^ mix64((i as u64).wrapping_mul(0x9e37_79b9) ^ ((j as u64) << 32)));
        (h >> 11) as f64 / (1u64 << 53) as f64
    };
    let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (smooth(fx), smooth(fy));
    let top = lattice(ix, iy) * (1.0 - sx) + lattice(ix + 1, iy) * sx;
    let bottom = lattice(ix, iy + 1) * (1.0 - sx) + lattice(ix + 1, iy + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// A separable 3×3 blur with neighbour weight `w_q8`/256 (centre 1 − 2w per pass), edges clamped, in place;
/// `scratch` is reused.
#[cfg(test)]
fn blur3(rgb: &mut [u8], width_px: usize, w_q8: u32, scratch: &mut Vec<u8>) {
    blur_rows(rgb, width_px, w_q8, scratch);
    blur_columns(scratch, rgb, width_px, w_q8);
}

/// One pass of the blur (weights as in [`blur_rows`]): `out = mix(a, c, b)` per byte.
fn blur_mix(w_q8: u32) -> impl Fn(u8, u8, u8) -> u8 {
    // In u16 lanes (twice as many per vector as u32, and a native 16-bit multiply): with w ≤ 64 (blur ≤ 0.25)
    // the sum is at most 255 · 256 + 128 < 2¹⁶, so the wrapping operations never wrap and the result is the
    // exact one.
    assert!(w_q8 <= 64, "invariant: the blur weight is at most 0.25");
    let w = w_q8 as u16;
    let centre_q8 = 256 - 2 * w;
    move |a: u8, c: u8, b: u8| {
        (w.wrapping_mul(u16::from(a) + u16::from(b))
            .wrapping_add(centre_q8.wrapping_mul(u16::from(c)))
            .wrapping_add(128)
            >> 8) as u8
    }
}

/// The horizontal pass of a separable 3×3 blur with neighbour weight `w_q8`/256 (centre 1 − 2w), edges
/// clamped: `rgb` (packed RGB8 rows) into `out`. Written as zipped slices so that the compiler vectorises it.
fn blur_rows(rgb: &[u8], width_px: usize, w_q8: u32, out: &mut Vec<u8>) {
    let row_bytes = 3 * width_px;
    let mix = blur_mix(w_q8);
    out.resize(rgb.len(), 0);
    for (line, out) in rgb
        .chunks_exact(row_bytes)
        .zip(out.chunks_exact_mut(row_bytes))
    {
        if width_px == 1 {
            out.copy_from_slice(line);
            continue;
        }
        // Edge pixels: the missing neighbour is the pixel itself.
        for k in 0..3 {
            out[k] = mix(line[k], line[k], line[3 + k]);
            let last = row_bytes - 3 + k;
            out[last] = mix(line[last - 3], line[last], line[last]);
        }
        let n = row_bytes - 6;
        for (o, ((a, c), b)) in out[3..3 + n]
            .iter_mut()
            .zip(line[..n].iter().zip(&line[3..3 + n]).zip(&line[6..]))
        {
            *o = mix(*a, *c, *b);
        }
    }
}

/// The vertical pass of the blur: `rows` (the horizontal pass's output) into `rgb`.
fn blur_columns(rows: &[u8], rgb: &mut [u8], width_px: usize, w_q8: u32) {
    let row_bytes = 3 * width_px;
    let height_px = rgb.len() / row_bytes;
    let mix = blur_mix(w_q8);
    for row in 0..height_px {
        let up = row.saturating_sub(1) * row_bytes;
        let down = (row + 1).min(height_px - 1) * row_bytes;
        let here = row * row_bytes;
        let (u, c, d) = (
            &rows[up..up + row_bytes],
            &rows[here..here + row_bytes],
            &rows[down..down + row_bytes],
        );
        for (o, ((a, c), b)) in rgb[here..here + row_bytes]
            .iter_mut()
            .zip(u.iter().zip(c).zip(d))
        {
            *o = mix(*a, *c, *b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::config::SimConfig;

    #[test]
    fn the_fixed_look_is_the_identity() {
        let look = Look::new(&Appearance::fixed(&SimConfig::default()));
        for v in [0u8, 1, 77, 128, 254, 255] {
            assert_eq!(look.lit([v, v, v]), [v, v, v]);
        }
        let mut rgb = vec![10, 200, 30, 40, 50, 60];
        look.post(&mut rgb, 2, 3, &mut Vec::new());
        assert_eq!(rgb, [10, 200, 30, 40, 50, 60]);
    }

    #[test]
    fn the_call_free_floor_and_round_agree_with_the_library() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            0.499_999_999_999_999_94,
            254.5,
            254.499_999_999_999_97,
            255.0,
            255.4,
            255.5,
            -1e300,
            1e300,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
        ];
        let mut x = 0x1234_5678_u64;
        for _ in 0..20_000 {
            x = mix64(x);
            values.push((x >> 11) as f64 / (1u64 << 53) as f64 * 600.0 - 300.0);
        }
        for v in values {
            assert_eq!(round_to_u8(v), v.round().clamp(0.0, 255.0) as u8, "{v}");
            let (ours, theirs) = (floor_f64(v), v.floor());
            // The same value: equal bits, or both zeros (the sign of a zero may differ), or both NaN.
            assert!(
                ours.to_bits() == theirs.to_bits()
                    || (ours.abs().to_bits() == 0 && theirs.abs().to_bits() == 0)
                    || (ours.is_nan() && theirs.is_nan()),
                "{v}"
            );
        }
    }

    #[test]
    fn warm_light_is_red_and_cold_light_is_blue() {
        let mut appearance = Appearance::fixed(&SimConfig::default());
        appearance.colour_temperature_k = 3500.0;
        let warm = Look::new(&appearance).lit([128, 128, 128]);
        assert!(warm[0] > warm[2] + 20, "{warm:?}");
        appearance.colour_temperature_k = 10000.0;
        let cold = Look::new(&appearance).lit([128, 128, 128]);
        assert!(cold[2] > cold[0] + 10, "{cold:?}");
    }

    #[test]
    fn textures_alternate_and_noise_varies_smoothly() {
        let mut appearance = Appearance::fixed(&SimConfig::default());
        appearance.texture = Texture::Checker;
        appearance.texture_scale_m = 0.5;
        appearance.texture_contrast = 0.5;
        let look = Look::new(&appearance);
        let (a, b) = (look.floor_at(0.25, 0.25), look.floor_at(0.75, 0.25));
        assert!((a[0] - 2.0 * b[0]).abs() < 1e-9 || (b[0] - 2.0 * a[0]).abs() < 1e-9);
        assert_eq!(
            look.floor_at(0.25, 0.25).map(f64::to_bits),
            look.floor_at(1.25, 1.25).map(f64::to_bits)
        );
        for x in 0..50 {
            let v = value_noise(f64::from(x) * 0.1, 0.3, 9);
            let w = value_noise(f64::from(x) * 0.1 + 0.01, 0.3, 9);
            assert!((0.0..=1.0).contains(&v) && (v - w).abs() < 0.05);
        }
    }

    #[test]
    fn noise_has_its_standard_deviation_and_changes_per_frame() {
        let mut appearance = Appearance::fixed(&SimConfig::default());
        appearance.noise_std = 5.0;
        appearance.noise_seed = 42;
        let look = Look::new(&appearance);
        let mut a = vec![128u8; 3 * 64 * 64];
        let mut b = a.clone();
        look.post(&mut a, 64, 0, &mut Vec::new());
        look.post(&mut b, 64, 1, &mut Vec::new());
        assert_ne!(a, b);
        let var = a
            .iter()
            .map(|&v| (f64::from(v) - 128.0).powi(2))
            .sum::<f64>()
            / a.len() as f64;
        assert!((var.sqrt() - 5.0).abs() < 0.3, "std {}", var.sqrt());
    }

    #[test]
    fn posting_into_another_buffer_gives_the_bytes_of_posting_in_place() {
        let src: Vec<u8> = (0..3 * 40 * 30).map(|i| (i * 53 % 256) as u8).collect();
        for (noise_std, blur) in [(0.0, 0.0), (3.0, 0.0), (0.0, 0.2), (2.5, 0.1)] {
            let mut appearance = Appearance::fixed(&SimConfig::default());
            appearance.noise_std = noise_std;
            appearance.blur = blur;
            appearance.noise_seed = 9;
            let look = Look::new(&appearance);
            assert_eq!(look.post_is_identity(), noise_std == 0.0 && blur == 0.0);
            for frame in [0, 7] {
                let mut in_place = src.clone();
                look.post(&mut in_place, 40, frame, &mut Vec::new());
                let mut into = vec![0; src.len()];
                look.post_into(&src, &mut into, 40, frame, &mut Vec::new());
                assert_eq!(
                    into, in_place,
                    "noise {noise_std}, blur {blur}, frame {frame}"
                );
            }
        }
    }

    #[test]
    fn blur_spreads_a_point_and_keeps_flat_areas() {
        let mut rgb = vec![100u8; 3 * 5 * 5];
        let centre = (2 * 5 + 2) * 3;
        rgb[centre] = 250;
        blur3(&mut rgb, 5, 64, &mut Vec::new());
        assert!(rgb[centre] < 250 && rgb[centre + 3] > 100, "{rgb:?}");
        assert_eq!(rgb[1], 100);
        assert_eq!(rgb[0], 100);
    }
}
