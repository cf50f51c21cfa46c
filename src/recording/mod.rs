//! Recording: MCAP files over the `mcap` crate — the episode writer used by the farm, and the readers used by
//! inspect, doctor, recover, cat and convert. Errors carry the file path and, where it applies, the byte offset.

pub mod reader;
pub mod rewriter;
pub mod writer;
