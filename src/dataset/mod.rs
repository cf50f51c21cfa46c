//! Dataset reader: a dataset written by `convert` (profiles `lerobot`, `hf`, `arrow`) → metadata, episodes,
//! projected Arrow `RecordBatch`es of a split or an episode, shuffled / ordered batches and ndarray tensors.
//! The format it reads is [`crate::layout`]'s (`docs/dataset-format.md`); it imports nothing else of the crate.
//!
//! | file | entry | what |
//! |---|---|---|
//! | [`reader`] | [`Dataset::open`] | detect the profile, read `meta/` (or rebuild the episode table for `hf`), map the data files |
//! | [`shard`] | [`Shard`] | one memory-mapped Parquet / Arrow IPC file, projected row ranges |
//! | [`meta`] | [`Info`], [`Stats`], [`Episode`] | `info.json`, `stats.json`, the episode table |
//! | [`dir`] | [`DatasetDir`] | the directory as written: manifest, data files unit by unit, `meta/episodes` rows (`check`, `merge`) |
//! | [`loader`] | [`ShuffleLoader`], [`OrderedIter`], [`prefetch`] | training / evaluation batches |
//! | [`tensor`] | [`TensorSpec`], [`Tensors`] | PNG → `Array4<f32>` NCHW in parallel, lists → `Array2<f32>` |
//! | [`normalize`] | [`Normalizer`] | `(x − mean) / std` from `stats.json` |
//!
//! Nothing loads the whole dataset: a split is read one row group (an episode, or a part of one above the row
//! group bytes) at a time, with only the projected columns decoded. Images are decoded on the caller's rayon pool (run inside `pool.install`);
//! [`prefetch`] runs the next batch as a task on the pool you pass. No thread is spawned behind your back.
//!
//! # Example: a training loop
//! ```no_run
//! use snakefarm::layout::Split;
//! use snakefarm::dataset::{Dataset, ImageScale, LoaderConfig, ShuffleLoader, TensorSpec, prefetch};
//! use snakefarm::layout::columns as cols;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let ds = Dataset::open("/data/snake")?;
//! println!("{} fps, {} train frames", ds.fps().unwrap_or(20), ds.split_rows(Split::Train));
//! let spec = TensorSpec {
//!     image: Some(ImageScale::Half), // 128² → 64²
//!     image_column: None,             // observation.image
//!     floats: vec![cols::HEAD_POSE.into(), cols::ACTION.into()],
//! };
//! let loader = ShuffleLoader::new(&ds, Split::Train, LoaderConfig {
//!     batch_size: 64,
//!     buffer_rows: 4096,
//!     seed: 7,
//!     drop_last: true,
//!     columns: spec.columns().into_iter().map(String::from).collect(),
//! })?;
//! let action = ds.stats().expect("lerobot profile").normalizer(cols::ACTION)?;
//! let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build()?;
//! for epoch in 0..10 {
//!     let spec = spec.clone();
//!     // Batch k + 1 is read and decoded on `pool` while batch k trains.
//!     let batches = loader.epoch(epoch).map(move |b| b.and_then(|b| spec.tensors(&b)));
//!     for t in prefetch(batches, &pool) {
//!         let mut t = t?;
//!         let images = t.images.as_ref().expect("asked for images"); // 64 × 3 × 64 × 64 in [0, 1]
//!         let actions = t.floats.get_mut(cols::ACTION).expect("asked for it"); // 64 × 8
//!         action.normalize(actions)?;
//!         // … forward / backward on `images`, `actions`, t.episode_index, t.frame_index …
//!         # let _ = images;
//!     }
//! }
//! // Evaluation: every validation row once, in order; one episode as a RecordBatch.
//! let cols_read = spec.columns();
//! for b in snakefarm::dataset::OrderedIter::new(&ds, Split::Validation, &cols_read, 256, false)? {
//!     let t = pool.install(|| spec.tensors(&b?))?;
//!     # let _ = t;
//! }
//! let first = ds.episode(0, &[cols::HEAD_POSE, cols::FRAME_INDEX])?;
//! # let _ = first;
//! # Ok(()) }
//! ```

pub mod dir;
pub mod error;
pub mod loader;
pub mod meta;
pub mod normalize;
pub mod reader;
pub mod shard;
pub mod tensor;

pub use dir::DatasetDir;
pub use error::DatasetError;
pub use loader::{LoaderConfig, OrderedIter, Prefetch, ShuffleIter, ShuffleLoader, prefetch};
pub use meta::{Episode, Info, Stats};
pub use normalize::Normalizer;
pub use reader::{Dataset, ShardFile, SplitStream};
pub use shard::{Format, Shard};
pub use tensor::{ImageScale, TensorSpec, Tensors, float_matrix, images_nchw, int64_column};
