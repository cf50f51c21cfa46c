//! Convert: MCAP logs → sharded Parquet / Arrow IPC datasets (LeRobot v3.0 layout + Hugging Face card), plus
//! `check` and `merge` of such datasets.
pub mod decode;
pub mod error;
pub mod join;
pub mod source;
pub mod split;
pub mod stats;
pub mod config;
pub mod worker;
pub mod assemble;
