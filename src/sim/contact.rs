//! Contact sheet: reads a generate config, writes a PNG with the first frame of the run's first 16 episodes in
//! a 4-column grid (each cell shows every camera side by side), so the effect of the randomisation ranges can
//! be seen before a long run.

use std::path::Path;

use image::ImageEncoder as _;
use rayon::prelude::*;

use super::draws::EpisodeDraws;
use super::farm::{FarmError, GenerateConfig};
use super::views::EpisodeViews;

/// Episodes on a contact sheet (fewer when the run has fewer).
pub(crate) const SHEET_EPISODES: u64 = 16;
/// Cells per row.
const COLUMNS: u64 = 4;
/// Pixels between two cameras of a cell, and between cells.
const GAP_PX: u32 = 2;
const CELL_GAP_PX: u32 = 6;
/// Colour of the gaps.
const GAP_RGB: [u8; 3] = [255, 255, 255];

/// Size of a written sheet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SheetSize {
    pub episodes: u64,
    pub width_px: u32,
    pub height_px: u32,
}

/// Renders frame 0 of episodes 0.. (at most [`SHEET_EPISODES`]) on the current rayon pool and writes the PNG.
pub fn write_contact_sheet(config: &GenerateConfig, path: &Path) -> Result<SheetSize, FarmError> {
    config.validate()?;
    let episodes = config.episodes.min(SHEET_EPISODES);
    let indices: Vec<u64> = (0..episodes).collect();
    let cells: Vec<Vec<Vec<u8>>> = indices
        .into_par_iter()
        .with_max_len(1)
        .map(|episode_index| {
            let seed = config.episode_seed(episode_index);
            let draws =
                EpisodeDraws::draw(&config.sim, &config.randomisation, &config.cameras, seed);
            let mut views =
                EpisodeViews::new(&config.sim, &draws, seed).map_err(|source| FarmError::Sim {
                    episode_index,
                    source,
                })?;
            let state = views.episode.state();
            Ok(views.render_all(&state))
        })
        .collect::<Result<_, FarmError>>()?;
    let (w, h) = (config.sim.camera.width_px, config.sim.camera.height_px);
    let cameras = config.cameras.len() as u32;
    let cell_w = cameras * w + (cameras - 1) * GAP_PX;
    let columns = episodes.min(COLUMNS) as u32;
    let rows = episodes.div_ceil(COLUMNS) as u32;
    let sheet_w = columns * cell_w + (columns + 1) * CELL_GAP_PX;
    let sheet_h = rows * h + (rows + 1) * CELL_GAP_PX;
    let mut sheet = GAP_RGB.repeat(sheet_w as usize * sheet_h as usize);
    for (i, images) in cells.iter().enumerate() {
        let (col, row) = (i as u32 % columns, i as u32 / columns);
        let x0 = CELL_GAP_PX + col * (cell_w + CELL_GAP_PX);
        let y0 = CELL_GAP_PX + row * (h + CELL_GAP_PX);
        for (c, image) in images.iter().enumerate() {
            let x = x0 + c as u32 * (w + GAP_PX);
            for line in 0..h {
                let src = &image[(line * w * 3) as usize..((line + 1) * w * 3) as usize];
                let start = (((y0 + line) * sheet_w + x) * 3) as usize;
                sheet[start..start + src.len()].copy_from_slice(src);
            }
        }
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&sheet, sheet_w, sheet_h, image::ExtendedColorType::Rgb8)
        .map_err(|source| FarmError::ContactSheet {
            path: path.to_owned(),
            source,
        })?;
    fs_err::write(path, png)?;
    Ok(SheetSize {
        episodes,
        width_px: sheet_w,
        height_px: sheet_h,
    })
}
