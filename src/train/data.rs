//! train: the trainer's view of a dataset split — decoded frames (u8, NHWC) with their episode, frame index,
//! head pose, link poses and action — and the [`ImageSource`] that scales them to the model's input.
//! Reads the dataset's Parquet shards (thin adapter: the column names come from [`crate::schema::dataset`];
//! the shared reader in [`crate::dataset`] can replace [`load_split`] without touching the trainer).

use std::ops::Range;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray, FixedSizeListArray, RecordBatch};
use arrow::datatypes::{Float32Type, Int64Type};
use ndarray::{Array2, Array4, s};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;

use super::fit::ImageSource;
use crate::schema::dataset as col;

/// One split's frames, in dataset order (episode by episode, frames in order).
#[derive(Debug, Clone)]
pub struct Frames {
    /// `[N, H, W, 3]` RGB.
    pub images: Array4<u8>,
    pub episode_index: Vec<i64>,
    pub frame_index: Vec<i64>,
    /// `[N, 3]`: head x_m, y_m, yaw_rad.
    pub head_pose: Array2<f32>,
    /// `[N, 3·L]`: every link's x_m, y_m, yaw_rad, head first.
    pub link_poses: Array2<f32>,
    /// `[N, K]`: the gait command.
    pub action: Array2<f32>,
}

impl Frames {
    /// Number of frames.
    #[must_use]
    pub fn len(&self) -> usize {
        self.episode_index.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.episode_index.is_empty()
    }

    /// Native image side in pixels.
    #[must_use]
    pub fn image_size(&self) -> usize {
        self.images.dim().1
    }

    /// Row ranges of consecutive frames of one episode.
    #[must_use]
    pub fn episodes(&self) -> Vec<Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 1..=self.len() {
            if i == self.len() || self.episode_index[i] != self.episode_index[start] {
                out.push(start..i);
                start = i;
            }
        }
        out
    }

    /// The frames as model input of side `size` (the native side divided by a whole factor, area-averaged).
    #[must_use]
    pub fn at_size(&self, size: usize) -> ScaledFrames<'_> {
        ScaledFrames { frames: self, size }
    }
}

/// [`Frames`] scaled to a model's input size.
#[derive(Debug, Clone, Copy)]
pub struct ScaledFrames<'a> {
    pub frames: &'a Frames,
    pub size: usize,
}

impl ImageSource for ScaledFrames<'_> {
    fn len(&self) -> usize {
        self.frames.len()
    }

    fn fill(&self, indices: &[usize], out: &mut Array4<f32>) {
        let native = self.frames.image_size();
        let f = (native / self.size).max(1);
        let norm = 1.0 / (255.0 * (f * f) as f32);
        out.outer_iter_mut()
            .into_par_iter()
            .zip(indices.par_iter())
            .for_each(|(mut dst, &i)| {
                let src = self.frames.images.slice(s![i, .., .., ..]);
                for c in 0..3 {
                    for y in 0..self.size {
                        for x in 0..self.size {
                            let mut acc = 0u32;
                            for dy in 0..f {
                                for dx in 0..f {
                                    acc += u32::from(src[[y * f + dy, x * f + dx, c]]);
                                }
                            }
                            dst[[c, y, x]] = acc as f32 * norm;
                        }
                    }
                }
            });
    }
}

/// Which episodes to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitName {
    Train,
    Validation,
}

impl SplitName {
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            SplitName::Train => "train",
            SplitName::Validation => "validation",
        }
    }
}

/// Errors reading a dataset for training.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a readable Parquet file")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: cannot decode record batch")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    #[error("{path}: column {column} is missing or has an unexpected type")]
    Column { path: PathBuf, column: &'static str },
    #[error("{path}: row {row}: the image is not a decodable PNG")]
    Image {
        path: PathBuf,
        row: usize,
        #[source]
        source: image::ImageError,
    },
    #[error(
        "{path}: row {row}: image is {got}×{got}, expected {expected}×{expected} like the first frame"
    )]
    ImageSize {
        path: PathBuf,
        row: usize,
        got: u32,
        expected: u32,
    },
    #[error("{root}: no frames of the {split} split")]
    Empty { root: PathBuf, split: &'static str },
}

fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = fs_err::read_dir(&d).map_err(|source| DataError::Io {
            path: d.clone(),
            source,
        })?;
        for entry in entries {
            let path = entry
                .map_err(|source| DataError::Io {
                    path: d.clone(),
                    source,
                })?
                .path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn read_batches(path: &Path) -> Result<Vec<RecordBatch>, DataError> {
    let file = fs_err::File::open(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file.into_parts().0)
        .and_then(ParquetRecordBatchReaderBuilder::build)
        .map_err(|source| DataError::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
    reader
        .collect::<Result<Vec<_>, _>>()
        .map_err(|source| DataError::Arrow {
            path: path.to_path_buf(),
            source,
        })
}

/// Episodes of `split` according to `meta/episodes/**.parquet` (column `split`).
fn split_episodes(root: &Path, split: SplitName) -> Result<Vec<i64>, DataError> {
    let mut out = Vec::new();
    for path in parquet_files(&root.join("meta").join("episodes"))? {
        for batch in read_batches(&path)? {
            let missing = |column| DataError::Column {
                path: path.clone(),
                column,
            };
            let ep = batch
                .column_by_name(col::EPISODE_INDEX)
                .and_then(|c| c.as_primitive_opt::<Int64Type>());
            let sp = batch
                .column_by_name("split")
                .and_then(|c| c.as_string_opt::<i32>());
            let (ep, sp) = (
                ep.ok_or_else(|| missing(col::EPISODE_INDEX))?,
                sp.ok_or_else(|| missing("split"))?,
            );
            out.extend(
                (0..batch.num_rows())
                    .filter(|&r| sp.value(r) == split.as_str())
                    .map(|r| ep.value(r)),
            );
        }
    }
    out.sort_unstable();
    Ok(out)
}

fn fixed_f32(
    batch: &RecordBatch,
    path: &Path,
    column: &'static str,
) -> Result<(usize, Vec<f32>), DataError> {
    let list: &FixedSizeListArray = batch
        .column_by_name(column)
        .and_then(|c| c.as_fixed_size_list_opt())
        .ok_or_else(|| DataError::Column {
            path: path.to_path_buf(),
            column,
        })?;
    let width = list.value_length() as usize;
    let values = list
        .values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| DataError::Column {
            path: path.to_path_buf(),
            column,
        })?;
    let start = list.offset() * width;
    Ok((
        width,
        values.values()[start..start + list.len() * width].to_vec(),
    ))
}

/// Reads every frame of `split` from the dataset at `root`, decoding the PNGs in parallel.
pub fn load_split(root: &Path, split: SplitName) -> Result<Frames, DataError> {
    let wanted = split_episodes(root, split)?;
    let (mut pngs, mut ep, mut fr) = (Vec::new(), Vec::new(), Vec::new());
    let (mut head, mut links, mut action) = (Vec::new(), Vec::new(), Vec::new());
    let (mut link_w, mut action_w) = (0, 0);
    let mut origin: Vec<(PathBuf, usize)> = Vec::new();
    for path in parquet_files(&root.join("data"))? {
        for batch in read_batches(&path)? {
            let missing = |column| DataError::Column {
                path: path.clone(),
                column,
            };
            let e = batch
                .column_by_name(col::EPISODE_INDEX)
                .and_then(|c| c.as_primitive_opt::<Int64Type>())
                .ok_or_else(|| missing(col::EPISODE_INDEX))?;
            let f = batch
                .column_by_name(col::FRAME_INDEX)
                .and_then(|c| c.as_primitive_opt::<Int64Type>())
                .ok_or_else(|| missing(col::FRAME_INDEX))?;
            let img = batch
                .column_by_name(col::IMAGE)
                .and_then(|c| c.as_struct_opt())
                .ok_or_else(|| missing(col::IMAGE))?;
            let bytes = img
                .column_by_name("bytes")
                .and_then(|c| c.as_binary_opt::<i32>())
                .ok_or_else(|| missing(col::IMAGE))?;
            let (_, h) = fixed_f32(&batch, &path, col::HEAD_POSE)?;
            let (lw, l) = fixed_f32(&batch, &path, col::LINK_POSES)?;
            let (aw, a) = fixed_f32(&batch, &path, col::ACTION)?;
            (link_w, action_w) = (lw, aw);
            for r in 0..batch.num_rows() {
                if wanted.binary_search(&e.value(r)).is_ok() {
                    pngs.push(bytes.value(r).to_vec());
                    origin.push((path.clone(), r));
                    ep.push(e.value(r));
                    fr.push(f.value(r));
                    head.extend_from_slice(&h[r * 3..r * 3 + 3]);
                    links.extend_from_slice(&l[r * lw..(r + 1) * lw]);
                    action.extend_from_slice(&a[r * aw..(r + 1) * aw]);
                }
            }
        }
    }
    if pngs.is_empty() {
        return Err(DataError::Empty {
            root: root.to_path_buf(),
            split: split.as_str(),
        });
    }
    let decoded: Vec<Result<image::RgbImage, DataError>> = pngs
        .par_iter()
        .zip(origin.par_iter())
        .map(|(png, (path, row))| {
            image::load_from_memory_with_format(png, image::ImageFormat::Png)
                .map(|i| i.to_rgb8())
                .map_err(|source| DataError::Image {
                    path: path.clone(),
                    row: *row,
                    source,
                })
        })
        .collect();
    let n = pngs.len();
    let first = decoded[0].as_ref().map_or(0, image::RgbImage::width) as usize;
    let mut images = Array4::<u8>::zeros((n, first, first, 3));
    for (i, (img, (path, row))) in decoded.into_iter().zip(&origin).enumerate() {
        let img = img?;
        if img.width() as usize != first || img.height() as usize != first {
            return Err(DataError::ImageSize {
                path: path.clone(),
                row: *row,
                got: img.width(),
                expected: first as u32,
            });
        }
        images
            .slice_mut(s![i, .., .., ..])
            .as_slice_mut()
            .expect("invariant: standard layout")
            .copy_from_slice(img.as_raw());
    }
    // Order by (episode, frame): shards are written that way, but nothing downstream should depend on it.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| (ep[i], fr[i]));
    let take = |v: &[i64]| order.iter().map(|&i| v[i]).collect::<Vec<_>>();
    let rows = |v: &[f32], w: usize| Array2::from_shape_fn((n, w), |(r, c)| v[order[r] * w + c]);
    let images = if order.windows(2).all(|w| w[0] < w[1]) {
        images
    } else {
        images.select(ndarray::Axis(0), &order)
    };
    Ok(Frames {
        images,
        episode_index: take(&ep),
        frame_index: take(&fr),
        head_pose: rows(&head, 3),
        link_poses: rows(&links, link_w),
        action: rows(&action, action_w),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_averages_whole_pixel_blocks() {
        let mut images = Array4::<u8>::zeros((1, 4, 4, 3));
        images[[0, 0, 0, 0]] = 255;
        images[[0, 1, 1, 0]] = 255;
        images.slice_mut(s![0, 2.., 2.., 1]).fill(51);
        let frames = Frames {
            images,
            episode_index: vec![0],
            frame_index: vec![0],
            head_pose: Array2::zeros((1, 3)),
            link_poses: Array2::zeros((1, 3)),
            action: Array2::zeros((1, 1)),
        };
        let mut out = Array4::zeros((1, 3, 2, 2));
        frames.at_size(2).fill(&[0], &mut out);
        assert!((out[[0, 0, 0, 0]] - 0.5).abs() < 1e-6);
        assert!((out[[0, 1, 1, 1]] - 0.2).abs() < 1e-6);
        assert!(out[[0, 0, 1, 1]].abs() < 1e-9);
    }

    #[test]
    fn episodes_are_runs_of_one_index() {
        let n = 5;
        let frames = Frames {
            images: Array4::zeros((n, 1, 1, 3)),
            episode_index: vec![0, 0, 3, 3, 4],
            frame_index: vec![0, 1, 0, 1, 0],
            head_pose: Array2::zeros((n, 3)),
            link_poses: Array2::zeros((n, 3)),
            action: Array2::zeros((n, 1)),
        };
        assert_eq!(frames.episodes(), vec![0..2, 2..4, 4..5]);
    }
}
