//! Integration tests: the real binary and the real file formats, end to end. One module per area.

mod common;
mod conformance;
mod convert;
mod convert_numeric;
mod dataset;
mod dataset_snapshots;
mod fuzz_regressions;
mod generate;
mod inspect;
mod inspect_snapshots;
mod randomise;
mod ros;
mod train;
