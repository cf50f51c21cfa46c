//! Schema: the single source of truth for what crosses a file boundary — MCAP topic names, message types and
//! their descriptors, the metadata record of an episode, and the dataset's column names and Arrow schema.
//!
//! Writers and readers both use these constants; no topic or column name is spelled anywhere else.

pub mod dataset;
pub mod drawn;
pub mod frame;
pub mod messages;
pub mod topics;

pub use topics::Topic;
