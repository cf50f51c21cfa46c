//! Layout: the on-disk dataset format — what each file of a dataset directory is called, what it holds and in
//! which Arrow types, for every profile. It reads and writes nothing itself and imports nothing else of the
//! crate: `convert` and `merge` write through it, `dataset` (and through it `check`, `merge` and `train`) reads
//! through it. The format is written down in `docs/dataset-format.md`; each file here cites its section.
//!
//! | file | what |
//! |---|---|
//! | [`profile`] | profiles, the file tree and its paths, the profile → extension rule, `hf` file names |
//! | [`split`] | [`Split`] and its names |
//! | [`columns`] | frame columns and their Arrow types, [`FrameLayout`], `timestamp = frame_index / fps` |
//! | [`episodes`] | `meta/episodes` rows ([`EpisodeRow`]) and `meta/tasks`, with their Arrow schemas |
//! | [`info`] | `meta/info.json` ([`InfoJson`]) and the LeRobot features of a layout |
//! | [`stats`] | `meta/stats.json` ([`FeatureStats`]) |
//! | [`manifest`] | `manifest.json` ([`Manifest`]) with the recorded config and [`DataFile`] entries |
//! | [`parquet`] | the Parquet writer settings of data files and tables |
//! | [`png`] | a PNG's size from its header |

pub mod columns;
pub mod episodes;
pub mod info;
pub mod manifest;
pub mod parquet;
pub mod png;
pub mod profile;
pub mod split;
pub mod stats;

pub use columns::FrameLayout;
pub use episodes::EpisodeRow;
pub use info::InfoJson;
pub use manifest::{DataFile, Manifest};
pub use profile::Profile;
pub use split::Split;
pub use stats::FeatureStats;
