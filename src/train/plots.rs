//! train (plots): loss curves, inputs next to reconstructions, true vs predicted head trajectory, a 2-D PCA
//! embedding of the codes coloured by position, and code distance against cartesian distance. Reads the numbers
//! of a run, writes PNGs (plotters draws into an RGB buffer; the `image` crate encodes it).
//!
//! Text needs a TrueType font. [`font_available`] registers the first of a few standard system fonts (DejaVu,
//! Liberation, Arial) at run time; without one the plots are drawn without captions and tick labels, and the
//! report says so — nothing fails on a machine without fonts.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ndarray::{Array2, ArrayView2, ArrayView4, Axis};
use plotters::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Errors writing a plot.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("cannot draw {path}: {message}")]
    Draw { path: PathBuf, message: String },
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/Library/Fonts/Arial.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "C:\\Windows\\Fonts\\arial.ttf",
];

/// Registers a system TrueType font as "sans-serif" once; whether one was found.
pub(crate) fn font_available() -> bool {
    static FOUND: OnceLock<bool> = OnceLock::new();
    *FOUND.get_or_init(|| {
        for path in FONT_PATHS {
            if let Ok(bytes) = fs_err::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// Points, colour, and whether they are joined by a line (else drawn as dots).
type Series = (Vec<(f64, f64)>, RGBColor, bool);

const W: u32 = 800;
const H: u32 = 600;

fn draw_err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn save(path: &Path, buf: Vec<u8>, w: u32, h: u32) -> Result<(), PlotError> {
    let img = image::RgbImage::from_raw(w, h, buf).expect("invariant: buffer is w·h·3");
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| PlotError::Write {
            path: path.to_path_buf(),
            source,
        })
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// A scatter/line chart with optional text. `series` is a list of (points, colour, as_line).
fn chart(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series],
    point_colours: Option<&[RGBColor]>,
) -> Result<(), PlotError> {
    let text = font_available();
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let (x0, x1) = range(series.iter().flat_map(|s| s.0.iter().map(|p| p.0)));
        let (y0, y1) = range(series.iter().flat_map(|s| s.0.iter().map(|p| p.1)));
        let mut builder = ChartBuilder::on(&root);
        builder.margin(20);
        if text {
            builder
                .caption(title, ("sans-serif", 24))
                .x_label_area_size(40)
                .y_label_area_size(70);
        }
        let mut ch = builder
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| draw_err(path, e))?;
        if text {
            ch.configure_mesh()
                .x_desc(x_desc)
                .y_desc(y_desc)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        } else {
            ch.configure_mesh()
                .x_labels(0)
                .y_labels(0)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        }
        for (points, colour, line) in series {
            if *line {
                ch.draw_series(LineSeries::new(
                    points.iter().copied(),
                    colour.stroke_width(2),
                ))
                .map_err(|e| draw_err(path, e))?;
            } else {
                let colours = point_colours.unwrap_or(&[]);
                ch.draw_series(points.iter().enumerate().map(|(i, &p)| {
                    let c = colours.get(i).copied().unwrap_or(*colour);
                    Circle::new(p, 2, c.filled())
                }))
                .map_err(|e| draw_err(path, e))?;
            }
        }
        root.present().map_err(|e| draw_err(path, e))?;
    }
    save(path, buf, W, H)
}

/// Batch loss per step (blue) and eval-mode validation MSE per epoch (red), log-free.
pub(crate) fn loss_curves(
    path: &Path,
    batch_losses: &[f64],
    steps_per_epoch: usize,
    validation: &[f64],
) -> Result<(), PlotError> {
    let train: Vec<(f64, f64)> = batch_losses
        .iter()
        .enumerate()
        .map(|(i, &l)| (i as f64, l))
        .collect();
    let val: Vec<(f64, f64)> = validation
        .iter()
        .enumerate()
        .map(|(e, &m)| (((e + 1) * steps_per_epoch) as f64, m))
        .collect();
    chart(
        path,
        "loss (blue: train batches, red: validation per epoch)",
        "step",
        "MSE",
        &[
            (train, BLUE, true),
            (val.clone(), RED, true),
            (val, RED, false),
        ],
        None,
    )
}

/// Top row inputs, bottom row reconstructions (NCHW in [0, 1]).
pub fn reconstructions(
    path: &Path,
    inputs: &ArrayView4<'_, f32>,
    outputs: &ArrayView4<'_, f32>,
) -> Result<(), PlotError> {
    let (n, _, h, w) = inputs.dim();
    let mut img = image::RgbImage::new((n * w) as u32, (2 * h) as u32);
    for (row, batch) in [inputs, outputs].into_iter().enumerate() {
        for b in 0..n {
            for y in 0..h {
                for x in 0..w {
                    let px = [0, 1, 2]
                        .map(|c| (batch[[b, c, y, x]].clamp(0.0, 1.0) * 255.0).round() as u8);
                    img.put_pixel((b * w + x) as u32, (row * h + y) as u32, image::Rgb(px));
                }
            }
        }
    }
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| PlotError::Write {
            path: path.to_path_buf(),
            source,
        })
}

/// True (black) and predicted (red) head trajectory, metres.
pub fn trajectory(
    path: &Path,
    truth: &ArrayView2<'_, f32>,
    predicted: &ArrayView2<'_, f32>,
    k: usize,
) -> Result<(), PlotError> {
    let pts = |m: &ArrayView2<'_, f32>| {
        m.outer_iter()
            .map(|r| (f64::from(r[0]), f64::from(r[1])))
            .collect::<Vec<_>>()
    };
    chart(
        path,
        &format!("head position {k} frames ahead: true (black) vs predicted (red)"),
        "x (m)",
        "y (m)",
        &[(pts(truth), BLACK, true), (pts(predicted), RED, true)],
        None,
    )
}

/// The top two principal directions of `codes` (`[N, latent]`), by power iteration with deflation.
#[must_use]
pub(crate) fn pca2(codes: &ArrayView2<'_, f32>) -> Array2<f64> {
    let x = codes.mapv(f64::from);
    let xc = &x - &x.mean_axis(Axis(0)).expect("invariant: rows");
    let mut cov = xc.t().dot(&xc) / x.nrows().max(1) as f64;
    let d = cov.nrows();
    let mut out = Array2::zeros((x.nrows(), 2));
    for k in 0..2 {
        let mut v = ndarray::Array1::from_shape_fn(d, |i| 1.0 + i as f64 * 0.01);
        for _ in 0..200 {
            let nv = cov.dot(&v);
            let norm = nv.dot(&nv).sqrt().max(1e-300);
            v = nv / norm;
        }
        let lambda = v.dot(&cov.dot(&v));
        out.column_mut(k).assign(&xc.dot(&v));
        let vv = v.view().insert_axis(Axis(1));
        cov = &cov - &(vv.dot(&vv.t()) * lambda);
    }
    out
}

/// The codes' first two principal components, each point coloured by head position (x → red, y → blue).
pub fn embedding(
    path: &Path,
    codes: &ArrayView2<'_, f32>,
    head_xy: &ArrayView2<'_, f32>,
) -> Result<(), PlotError> {
    let pc = pca2(codes);
    let pts: Vec<(f64, f64)> = pc.outer_iter().map(|r| (r[0], r[1])).collect();
    let (x0, x1) = range(head_xy.column(0).iter().map(|&v| f64::from(v)));
    let (y0, y1) = range(head_xy.column(1).iter().map(|&v| f64::from(v)));
    let colours: Vec<RGBColor> = head_xy
        .outer_iter()
        .map(|r| {
            let u = ((f64::from(r[0]) - x0) / (x1 - x0) * 255.0) as u8;
            let v = ((f64::from(r[1]) - y0) / (y1 - y0) * 255.0) as u8;
            RGBColor(u, 80, v)
        })
        .collect();
    chart(
        path,
        "codes, first two principal components (colour: head x → red, y → blue)",
        "PC 1",
        "PC 2",
        &[(pts, BLACK, false)],
        Some(&colours),
    )
}

/// Code distance against head distance (cm) for `pairs` random pairs of frames.
pub fn distances(
    path: &Path,
    codes: &ArrayView2<'_, f32>,
    head_xy: &ArrayView2<'_, f32>,
    pairs: usize,
    seed: u64,
) -> Result<(), PlotError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = codes.nrows();
    let pts: Vec<(f64, f64)> = (0..pairs)
        .map(|_| {
            let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
            let dz: f32 = codes
                .row(i)
                .iter()
                .zip(codes.row(j).iter())
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            let dp = f64::from(head_xy[[i, 0]] - head_xy[[j, 0]])
                .hypot(f64::from(head_xy[[i, 1]] - head_xy[[j, 1]]));
            (100.0 * dp, f64::from(dz.sqrt()))
        })
        .collect();
    chart(
        path,
        "code distance vs head distance (random pairs)",
        "head distance (cm)",
        "code distance",
        &[(pts, BLUE, false)],
        None,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_finds_the_dominant_direction() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let codes = Array2::from_shape_fn((300, 3), |(i, c)| {
            let t = i as f32 / 30.0;
            [t, 2.0 * t, 0.0][c] + rng.random_range(-0.01..0.01)
        });
        let pc = pca2(&codes.view());
        // Variance of PC 1 ≈ var(t)·5, PC 2 tiny.
        let var = |k: usize| pc.column(k).mapv(|v| v * v).mean().expect("rows");
        assert!(var(0) > 1000.0 * var(1), "{} vs {}", var(0), var(1));
    }

    #[test]
    fn plots_are_written_as_png_with_or_without_a_font() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("loss.png");
        loss_curves(&path, &[0.3, 0.2, 0.1, 0.05], 2, &[0.25, 0.08]).expect("plot");
        let img = image::open(&path).expect("a PNG");
        assert_eq!((img.width(), img.height()), (W, H));
    }
}
