//! Integration tests: the real binary and the real file formats, end to end. One module per area.

mod common;
mod conformance;
mod dataset;
mod generate;
mod inspect;
