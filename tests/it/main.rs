//! Integration tests: the real binary and the real file formats, end to end. One module per area.

mod check_lerobot;
mod common;
mod conformance;
mod convert;
mod convert_numeric;
mod damage;
mod dataset;
mod dataset_snapshots;
mod fuzz_regressions;
mod generate;
mod hardening;
mod imports;
mod inspect;
mod inspect_snapshots;
mod mapping;
mod randomise;
mod randomise_dataset;
mod ros;
mod ros_convert;
mod row_groups;
mod train;
mod train_cameras;
