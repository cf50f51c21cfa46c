//! Schema: the single source of truth for what crosses an MCAP file boundary — topic names, message types and
//! their descriptors, the metadata record of an episode. The dataset's columns and files are [`crate::layout`]'s.
//!
//! Writers and readers both use these constants; no topic name is spelled anywhere else.

pub mod drawn;
pub mod frame;
pub mod messages;
pub mod topics;

pub use topics::Topic;
