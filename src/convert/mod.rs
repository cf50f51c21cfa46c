//! Convert: MCAP logs → sharded Parquet / Arrow IPC datasets in the LeRobot v3.0 layout with a Hugging Face
//! card, plus `merge`. Every file it writes is laid out as [`crate::layout`] says (`docs/dataset-format.md`).
//!
//! | file | stage |
//! |---|---|
//! | [`source`] | stream one MCAP file's records (sans-io `LinearReader`), damage → byte offset |
//! | [`chunks`] | an indexed MCAP file's chunk list; any run of its chunks read by offset |
//! | [`decode`] | protobuf → image / poses / joints / command, typed when the file's descriptor matches |
//! | [`numeric`] | any protobuf or JSON message of a `--numeric-topic` → its numeric fields, flattened |
//! | [`rosdecode`] | ROS messages (`sensor_msgs/Image`, poses, TF, odometry, joint states) → image / poses / joints |
//! | [`rosnumeric`] | any ROS message of a `--numeric-topic` → its numeric fields, flattened |
//! | [`stamp`] | `--time-source header_stamp`: decoded values re-ordered by their stamps before the join |
//! | [`roles`] | which channel feeds which role (image, pose, joints, …, numeric) and the decoder of each |
//! | [`topics`] | `--topics` ([`TopicMap`]: which topic feeds which column) and `--time-source` ([`TimeSource`]), held by the config and read by [`mapping`] |
//! | [`ingest`] | stages 1–3 of one recording (a file or a rosbag2 bag): records → decoded values → joined rows, in batches |
//! | [`join`] | as-of join on a fixed-fps grid, horizon targets, pieces (`--episode-seconds`) |
//! | [`mapping`] | `--mapping`: any robot's topics → LeRobot features (TOML, resampling, episodes), one
//! temporary Parquet file per recording like [`worker`]'s |
//! | [`split`] | SHA-256 of the episode uid → train / validation |
//! | [`worker`] | one input file → a temporary Parquet file, one row group per episode, several above 64 MiB (reading on its own thread
//! when the pool has more than one, a bounded channel ahead of PNG work and Parquet encoding) |
//! | [`ranges`] | one large indexed file (`--episode-seconds`) as time ranges on several threads, joined and
//! written like separate files, checked at every seam to equal the serial pass |
//! | [`assemble`] | episodes → split-aligned data files, column chunks copied (or left in place when one temporary file alone is a data file), indices rewritten |
//! | [`stats`], [`meta`] | `stats.json` (train only), `info.json`, tasks, episodes, card, manifest |
//! | [`quantile`] | q01..q99 of `stats.json` from bounded summaries that merge in any order |
//! | [`readback`] | those summaries of data files already written (a moved episode, `merge`) |
//! | [`timing`] | phases as `tracing` spans, time per stage (`snakefarm --timings convert`) |
//! | [`run`] | the whole conversion into a temporary directory renamed at the end |
//! | [`merge`] | datasets of separate workers → one |
//!
//! Rows without a future: a frame whose target `max(horizons)` frames ahead does not exist (the end of a
//! recording, or a dropped frame at the target slot) is not written; it is counted as `no_future`.

pub(crate) mod assemble;
pub mod chunks;
pub mod config;
pub mod decode;
pub mod error;
pub(crate) mod ingest;
pub mod join;
pub mod mapping;
pub mod merge;
pub mod meta;
pub mod numeric;
pub(crate) mod quantile;
pub mod ranges;
pub mod readback;
pub(crate) mod roles;
pub mod rosdecode;
pub(crate) mod rosnumeric;
pub mod run;
pub mod source;
pub mod split;
pub mod stamp;
pub mod stats;
pub(crate) mod timing;
pub mod topics;
pub mod worker;

pub use config::ConvertConfig;
pub use error::ConvertError;
pub use roles::detect_cameras;
pub use run::{ConvertReport, convert};
pub use topics::{CameraTopic, TimeSource, TopicMap};

pub use crate::layout::{Profile, Split};
