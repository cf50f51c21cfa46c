//! Inspect: any MCAP file (ours or not, damaged or not) → reports (`inspect`, `doctor`), a recovered file
//! (`recover`) and decoded messages (`cat`). Reading goes through [`crate::recording::reader`].
//!
//! | module | question | entry point |
//! |---|---|---|
//! | [`report`] | what is in this file? (summary when usable, else a scan) | [`inspect_file`], [`inspect_files`] |
//! | [`doctor`] | is it well-formed? every problem with its byte offset | [`doctor_file`] |
//! | [`recover`] | salvage what is intact into a valid indexed file, verified | [`recover_file`] |
//! | [`cat`] | its messages, decoded, as NDJSON | [`cat_file`] |
//! | [`rosbag`] | a rosbag2 directory (`metadata.yaml` + its files) as a whole | [`rosbag::BagReport`] |
//! | [`census`] | counts of one scan (shared by the above) | [`census::Census`] |
//! | [`decode`] | protobuf/JSON decoding and image frame sizes | [`decode::Decoder`] |
//! | `doctor::decode` | does every message decode with its schema? (`doctor --decode`) | `decode_problems` |
//! | [`protojson`] | protobuf bytes → prost-reflect's JSON text, directly | [`protojson::Plan`] |
//! | [`render`] | the text form of the reports | [`render::inspect_text`] |

pub mod cat;
pub mod census;
pub mod decode;
pub mod doctor;
pub mod protojson;
pub mod recover;
pub mod render;
pub mod report;
mod verify;

use std::path::PathBuf;

pub use cat::{CatConfig, CatFormat, CatSummary, cat_file};
pub use doctor::{DoctorConfig, DoctorReport, doctor_file};
pub use recover::{RecoverConfig, RecoverReport, recover_file};
pub(crate) use report::rosbag;
pub use report::{InspectConfig, InspectReport, InspectSet, inspect_file, inspect_files};

/// Errors of the inspect stage.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error(transparent)]
    Read(crate::recording::reader::ReadError),
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("the recovered file {path} does not read back as written: {what}")]
    Verify { path: PathBuf, what: String },
    #[error("cannot write the output")]
    Output(#[source] std::io::Error),
    #[error("{path} is not an MCAP file: {what}")]
    NotMcap { path: PathBuf, what: &'static str },
}
