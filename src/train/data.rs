//! train (data): the trainer's view of a dataset split — the per-frame ground truth (episode, frame index, head
//! pose, link poses, action: a few floats per frame, held in memory) and an [`ImageSource`] that streams the
//! frames as model input. Reads the dataset through [`crate::dataset`] (shuffled batches across shards with a
//! buffer, PNG decoded in parallel on the pool, the next batch prefetched while the current one trains); the
//! images are never all in memory. [`Frames`] is the in-memory source for tests and small experiments.

use std::ops::Range;
use std::path::PathBuf;
use std::sync::Arc;

use ndarray::{Array2, Array4, s};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::background::{BackgroundMode, EpisodeBackgrounds, UnknownEpisode, median_picks};
use super::model::IMAGE_CHANNELS;
use crate::dataset::{
    Dataset, DatasetError, ImageScale, LoaderConfig, OrderedIter, ShuffleLoader, TensorSpec,
    prefetch,
};
use crate::layout::Split;
use crate::layout::columns as col;

/// Batches of frames, `[b, 3, size, size]` in [0, 1], or the error that ended the stream.
pub(crate) type Batches<'a> = Box<dyn Iterator<Item = Result<Array4<f32>, DataError>> + 'a>;

/// Frames a trainer can draw batches from, as NCHW floats in [0, 1] at the model's input size: streamed from
/// a dataset ([`DatasetImages`]) or held in memory ([`Frames`]).
pub trait ImageSource {
    /// Number of frames.
    fn len(&self) -> usize;
    /// Whether there is no frame.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// One epoch's training batches: full batches of `batch` frames, each frame at most once, in an order that
    /// depends only on `seed` and `epoch`.
    fn shuffled(&self, batch: usize, seed: u64, epoch: usize) -> Batches<'_>;
    /// The first `limit` frames in dataset order, in batches of `batch` (the last one may be short).
    fn ordered(&self, batch: usize, limit: usize) -> Batches<'_>;
}

/// Epoch `epoch`'s order of `n` frames: a permutation that depends only on the seed and the epoch.
#[must_use]
pub(crate) fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ epoch as u64);
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut rng);
    order
}

/// Errors reading a dataset for training.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{root}: no frames in the {split} split")]
    Empty { root: PathBuf, split: &'static str },
    #[error(
        "{root}: the {feature} images are {native}×{native} pixels; a {size}×{size} model needs images of {size}² or {}²",
        2 * size
    )]
    ImageSize {
        root: PathBuf,
        feature: String,
        native: usize,
        size: usize,
    },
    #[error(
        "{root}: no image feature {asked}; the dataset's image features: {}",
        list(available)
    )]
    NoSuchImageFeature {
        root: PathBuf,
        asked: String,
        available: Vec<String>,
    },
    #[error(
        "{root}: no {} and {} image features ({}): choose the one to train on (`train --camera NAME` reads \
         observation.images.NAME, `--image-feature KEY` any)",
        col::IMAGE,
        available.len(),
        list(available)
    )]
    SeveralImageFeatures {
        root: PathBuf,
        available: Vec<String>,
    },
    #[error("{root}: the dataset has no image feature")]
    NoImageFeature { root: PathBuf },
    #[error("{root}: the {split} split: {source}")]
    Background {
        root: PathBuf,
        split: &'static str,
        #[source]
        source: UnknownEpisode,
    },
    #[error("{root}: the {split} split yielded {got} frames, its episode table says {expected}")]
    RowCount {
        root: PathBuf,
        split: &'static str,
        got: usize,
        expected: usize,
    },
}

fn list(names: &[String]) -> String {
    if names.is_empty() {
        "none".to_owned()
    } else {
        names.join(", ")
    }
}

/// The image feature to train on: `asked` when given (one of the dataset's image features), else
/// `observation.image` when the dataset has it, else its only image feature; an error that lists the
/// dataset's image features otherwise.
pub fn image_feature(ds: &Dataset, asked: Option<&str>) -> Result<String, DataError> {
    let available: Vec<String> = ds
        .info()
        .image_features()
        .into_iter()
        .map(str::to_owned)
        .collect();
    let root = ds.root().to_path_buf();
    match asked {
        Some(a) if available.iter().any(|f| f == a) => Ok(a.to_owned()),
        Some(a) => Err(DataError::NoSuchImageFeature {
            root,
            asked: a.to_owned(),
            available,
        }),
        None if available.iter().any(|f| f == col::IMAGE) => Ok(col::IMAGE.to_owned()),
        None => match available.as_slice() {
            [only] => Ok(only.clone()),
            [] => Err(DataError::NoImageFeature { root }),
            _ => Err(DataError::SeveralImageFeatures { root, available }),
        },
    }
}

/// One split's ground truth, in dataset order (episode by episode, frames in order): row `i` is the `i`-th
/// frame the split's [`ImageSource`] yields in order.
#[derive(Debug, Clone, Default)]
pub struct Truth {
    pub episode_index: Vec<i64>,
    pub frame_index: Vec<i64>,
    /// `[N, 3]`: head x_m, y_m, yaw_rad.
    pub head_pose: Array2<f32>,
    /// `[N, 3·L]`: every link's x_m, y_m, yaw_rad, head first.
    pub link_poses: Array2<f32>,
    /// `[N, K]`: the gait command.
    pub action: Array2<f32>,
}

impl Truth {
    /// Number of frames.
    #[must_use]
    pub fn len(&self) -> usize {
        self.episode_index.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.episode_index.is_empty()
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
}

/// A split of a dataset on disk: its ground truth and its frames as model input.
pub struct DatasetSplit<'p> {
    pub truth: Truth,
    pub images: DatasetImages<'p>,
}

impl DatasetSplit<'_> {
    /// Shows the network every frame against `mode`'s background from now on. For
    /// [`BackgroundMode::Episode`], streams the split once in order to estimate each episode's background
    /// from its own frames (see [`crate::train::background`]).
    pub fn see_against(&mut self, mode: BackgroundMode) -> Result<(), DataError> {
        self.images.backgrounds = None;
        if mode == BackgroundMode::Dataset {
            return Ok(());
        }
        // One pass in order, holding one episode's picks at a time: all the split's picks at once
        // (`fit::pick_frames`) would hold 255 frames of every episode.
        let episodes = self.truth.episodes();
        let mut backgrounds = EpisodeBackgrounds::default();
        let (mut row, mut episode) = (0usize, 0usize);
        let mut picked: Vec<Array4<f32>> = Vec::new();
        let mut picks = median_picks(episodes.first().map_or(0, ExactSizeIterator::len));
        for batch in self.images.ordered(256, self.truth.len()) {
            let batch = batch?;
            for frame in 0..batch.dim().0 {
                let range = &episodes[episode];
                if picks.binary_search(&(row - range.start)).is_ok() {
                    picked.push(batch.slice(s![frame..=frame, .., .., ..]).to_owned());
                }
                row += 1;
                if row == range.end {
                    let views: Vec<_> = picked.iter().map(|f| f.view()).collect();
                    let frames = ndarray::concatenate(ndarray::Axis(0), &views)
                        .expect("invariant: frames of one size");
                    backgrounds.insert(self.truth.episode_index[range.start], frames.view());
                    picked.clear();
                    episode += 1;
                    picks = median_picks(episodes.get(episode).map_or(0, ExactSizeIterator::len));
                }
            }
        }
        self.images.backgrounds = Some(Arc::new(backgrounds));
        Ok(())
    }
}

/// Opens `split` of `ds` for a model of input side `size` that reads the image feature `image` (see
/// [`image_feature`]); decoding runs on `pool` (the trainer's pool).
pub fn open_split<'p>(
    ds: &Dataset,
    split: Split,
    size: usize,
    image: &str,
    shuffle_buffer_rows: usize,
    pool: &'p rayon::ThreadPool,
) -> Result<DatasetSplit<'p>, DataError> {
    let name = split.as_str();
    let root = ds.root().to_path_buf();
    let spec = TensorSpec {
        image: None,
        image_column: None,
        floats: vec![
            col::HEAD_POSE.into(),
            col::LINK_POSES.into(),
            col::ACTION.into(),
        ],
    };
    let columns = spec.columns();
    let (mut truth, mut parts) = (Truth::default(), (Vec::new(), Vec::new(), Vec::new()));
    for batch in OrderedIter::new(ds, split, &columns, 4096, false)? {
        let mut t = spec.tensors(&batch?)?;
        truth.episode_index.append(&mut t.episode_index);
        truth.frame_index.append(&mut t.frame_index);
        let mut take = |name: &str| t.floats.remove(name).expect("invariant: in the spec");
        parts.0.push(take(col::HEAD_POSE));
        parts.1.push(take(col::LINK_POSES));
        parts.2.push(take(col::ACTION));
    }
    if truth.is_empty() {
        return Err(DataError::Empty { root, split: name });
    }
    let stack = |v: &[Array2<f32>]| {
        let views: Vec<_> = v.iter().map(|a| a.view()).collect();
        ndarray::concatenate(ndarray::Axis(0), &views).expect("invariant: same widths per column")
    };
    truth.head_pose = stack(&parts.0);
    truth.link_poses = stack(&parts.1);
    truth.action = stack(&parts.2);

    // The native side, from the first frame.
    let first = TensorSpec {
        image: Some(ImageScale::Full),
        image_column: Some(image.to_owned()),
        floats: Vec::new(),
    };
    let native = OrderedIter::new(ds, split, &first.columns(), 1, false)?
        .next()
        .transpose()?
        .map(|b| pool.install(|| first.tensors(&b)))
        .transpose()?
        .and_then(|t| t.images)
        .map_or(0, |i| i.dim().3);
    let scale = if native == size {
        ImageScale::Full
    } else if native == 2 * size {
        ImageScale::Half
    } else {
        return Err(DataError::ImageSize {
            root,
            feature: image.to_owned(),
            native,
            size,
        });
    };
    let images = DatasetImages {
        ds: ds.clone(),
        split,
        rows: truth.len(),
        spec: TensorSpec {
            image: Some(scale),
            image_column: Some(image.to_owned()),
            floats: Vec::new(),
        },
        shuffle_buffer_rows,
        pool,
        backgrounds: None,
    };
    let expected = usize::try_from(ds.split_rows(split)).unwrap_or(usize::MAX);
    if expected != truth.len() {
        return Err(DataError::RowCount {
            root,
            split: name,
            got: truth.len(),
            expected,
        });
    }
    Ok(DatasetSplit { truth, images })
}

/// A split's frames streamed from the dataset's shards.
pub struct DatasetImages<'p> {
    ds: Dataset,
    split: Split,
    rows: usize,
    spec: TensorSpec,
    shuffle_buffer_rows: usize,
    pool: &'p rayon::ThreadPool,
    /// With [`BackgroundMode::Episode`]: every frame is shown minus its episode's background.
    backgrounds: Option<Arc<EpisodeBackgrounds>>,
}

impl DatasetImages<'_> {
    /// Turns record batches into image tensors, decoded on the pool, one batch ahead of the consumer.
    fn images<I>(&self, batches: I) -> Batches<'_>
    where
        I: Iterator<Item = Result<arrow_array::RecordBatch, DatasetError>> + Send + 'static,
    {
        let spec = self.spec.clone();
        let backgrounds = self.backgrounds.clone();
        let (root, split) = (self.ds.root().to_path_buf(), self.split.as_str());
        let tensors = batches.map(move |b| {
            let t = b.and_then(|b| spec.tensors(&b)).map_err(DataError::from)?;
            let mut images = t.images.expect("invariant: the spec asks for images");
            if let Some(backgrounds) = &backgrounds {
                backgrounds
                    .subtract(&mut images, &t.episode_index)
                    .map_err(|source| DataError::Background {
                        root: root.clone(),
                        split,
                        source,
                    })?;
            }
            Ok(images)
        });
        Box::new(prefetch(tensors, self.pool))
    }
}

impl ImageSource for DatasetImages<'_> {
    fn len(&self) -> usize {
        self.rows
    }

    fn shuffled(&self, batch: usize, seed: u64, epoch: usize) -> Batches<'_> {
        let loader = ShuffleLoader::new(
            &self.ds,
            self.split,
            LoaderConfig {
                batch_size: batch,
                buffer_rows: self.shuffle_buffer_rows,
                seed,
                drop_last: true,
                columns: self.spec.columns().into_iter().map(String::from).collect(),
            },
        );
        match loader {
            Ok(loader) => self.images(loader.epoch(epoch as u64)),
            Err(e) => Box::new(std::iter::once(Err(e.into()))),
        }
    }

    fn ordered(&self, batch: usize, limit: usize) -> Batches<'_> {
        let columns = self.spec.columns();
        match OrderedIter::new(&self.ds, self.split, &columns, batch, false) {
            Ok(it) => {
                // Trim the batch that crosses `limit`, then stop.
                let mut left = limit;
                let trimmed = it.map_while(move |b| {
                    if left == 0 {
                        return None;
                    }
                    Some(b.map(|b| {
                        let n = b.num_rows().min(left);
                        left -= n;
                        b.slice(0, n)
                    }))
                });
                self.images(trimmed)
            }
            Err(e) => Box::new(std::iter::once(Err(e.into()))),
        }
    }
}

/// Frames held in memory: `[N, H, W, 3]` RGB, scaled to the model's side by whole-pixel area averaging.
/// For tests and experiments on synthetic data; [`DatasetImages`] is what `snakefarm train` uses.
#[derive(Debug, Clone)]
pub struct Frames {
    pub images: Array4<u8>,
    /// Model input side.
    pub size: usize,
}

impl Frames {
    /// Writes frames `indices` into `out` (`[indices.len(), 3, size, size]`).
    pub fn fill(&self, indices: &[usize], out: &mut Array4<f32>) {
        let native = self.images.dim().1;
        let f = (native / self.size).max(1);
        let norm = 1.0 / (255.0 * (f * f) as f32);
        out.outer_iter_mut()
            .into_par_iter()
            .zip(indices.par_iter())
            .for_each(|(mut dst, &i)| {
                let src = self.images.slice(s![i, .., .., ..]);
                for c in 0..IMAGE_CHANNELS {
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

    fn batch(&self, indices: &[usize]) -> Array4<f32> {
        let mut out = Array4::zeros((indices.len(), IMAGE_CHANNELS, self.size, self.size));
        self.fill(indices, &mut out);
        out
    }
}

impl ImageSource for Frames {
    fn len(&self) -> usize {
        self.images.dim().0
    }

    fn shuffled(&self, batch: usize, seed: u64, epoch: usize) -> Batches<'_> {
        let order = epoch_order(self.len(), seed, epoch);
        let batches: Vec<Vec<usize>> = order.chunks_exact(batch).map(<[usize]>::to_vec).collect();
        Box::new(batches.into_iter().map(move |idx| Ok(self.batch(&idx))))
    }

    fn ordered(&self, batch: usize, limit: usize) -> Batches<'_> {
        let n = self.len().min(limit);
        Box::new(
            (0..n).step_by(batch.max(1)).map(move |start| {
                Ok(self.batch(&(start..(start + batch).min(n)).collect::<Vec<_>>()))
            }),
        )
    }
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
        let frames = Frames { images, size: 2 };
        let mut out = Array4::zeros((1, 3, 2, 2));
        frames.fill(&[0], &mut out);
        assert!((out[[0, 0, 0, 0]] - 0.5).abs() < 1e-6);
        assert!((out[[0, 1, 1, 1]] - 0.2).abs() < 1e-6);
        assert!(out[[0, 0, 1, 1]].abs() < 1e-9);
    }

    #[test]
    fn in_memory_batches_cover_every_frame_once() {
        let n = 10;
        let images = Array4::from_shape_fn((n, 2, 2, 3), |(i, ..)| i as u8);
        let frames = Frames { images, size: 2 };
        let firsts = |b: &Array4<f32>| -> Vec<u8> {
            b.outer_iter()
                .map(|f| (f[[0, 0, 0]] * 255.0).round() as u8)
                .collect()
        };
        let shuffled: Vec<u8> = frames
            .shuffled(3, 1, 1)
            .flat_map(|b| firsts(&b.expect("in memory")))
            .collect();
        assert_eq!(shuffled.len(), 9, "full batches only");
        let mut sorted = shuffled.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 9, "no frame twice");
        let ordered: Vec<u8> = frames
            .ordered(4, 7)
            .flat_map(|b| firsts(&b.expect("in memory")))
            .collect();
        assert_eq!(ordered, (0..7).collect::<Vec<u8>>());
    }

    #[test]
    fn episodes_are_runs_of_one_index() {
        let n = 5;
        let truth = Truth {
            episode_index: vec![0, 0, 3, 3, 4],
            frame_index: vec![0, 1, 0, 1, 0],
            head_pose: Array2::zeros((n, 3)),
            link_poses: Array2::zeros((n, 3)),
            action: Array2::zeros((n, 1)),
        };
        assert_eq!(truth.episodes(), vec![0..2, 2..4, 4..5]);
    }
}
