//! snakefarm turns a simulated snake robot into datasets that real trainers load.
//!
//! The flow: [`sim`] runs a farm of rapier2d episodes in parallel (one rayon pool), renders a fixed overhead
//! camera, and [`recording`] writes each episode to an MCAP file with Foxglove protobuf schemas. [`inspect`]
//! tells the truth about any MCAP file (ours or not, damaged or not) and salvages damaged ones. [`convert`]
//! joins frames with poses, cuts episodes, assigns leakage-free train/validation splits by episode and writes
//! sharded Parquet or Arrow IPC datasets in the LeRobot v3.0 layout. [`dataset`] reads those shards back as
//! Arrow `RecordBatch`es and ndarray batches, and [`train`] fits the paper's autoencoder and predictor on them.
//! [`schema`] holds every topic and message type that crosses an MCAP file boundary, [`layout`] every file,
//! column and metadata field of a dataset directory.
//!
//! | module | stage | reads | writes |
//! |---|---|---|---|
//! | [`schema`] | shared MCAP definitions | — | — |
//! | [`layout`] | the dataset format | — | — |
//! | [`sim`] | simulate + render + farm | config, seed | frames → [`recording`] |
//! | [`recording`] | MCAP I/O over the `mcap` crate | MCAP | MCAP |
//! | [`inspect`] | inspect, doctor, recover, cat | any MCAP | reports, recovered MCAP, NDJSON |
//! | [`ros`] | ROS message decoding (CDR, ROS 1) | schema + message bytes | JSON text, values |
//! | [`convert`] | MCAP → dataset, merge | MCAP | Parquet / Arrow IPC + metadata |
//! | [`check`] | is a dataset what loaders assume? | dataset | problems (rule, file, detail) |
//! | [`dataset`] | dataset reader | Parquet / Arrow IPC shards | `RecordBatch`, ndarray batches |
//! | [`train`] | autoencoder, predictor, report | dataset | weights, codes, report, plots |
//! | [`scratch`] | temporary siblings of outputs | — | removes those of dead processes |
//!
//! # The public API
//! Items are `pub(crate)` unless something outside the library uses them. Deliberately public, as a library:
//! [`layout`] (the dataset format) and [`dataset`] (its reader: the example in its docs is a training loop),
//! and each verb's config and entry point (`convert::{ConvertConfig, convert}`, `convert::merge`,
//! `check`, `inspect::{inspect_file, doctor_file, recover_file, cat_file}` with their configs,
//! `sim::farm::GenerateConfig`, `train::experiment::TrainConfig`). Public only because the `snakefarm` binary
//! (`src/cli`), the integration tests (`tests/it`), the benches or the fuzz targets use them: the rest of what
//! `pub` leaves visible in [`schema`], [`recording`], [`ros`], [`sim`], [`inspect`], [`convert`] and [`train`]
//! (the binary is its own crate, so it sees only what is `pub`). `tests/it/imports.rs` checks that no file
//! imports a sibling that imports it back.

pub mod check;
pub mod convert;
pub mod dataset;
pub mod inspect;
pub mod layout;
pub mod recording;
pub mod ros;
pub mod schema;
pub mod scratch;
pub mod sim;
pub mod train;

#[cfg(test)]
mod testing;
