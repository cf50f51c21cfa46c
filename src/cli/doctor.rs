//! `snakefarm doctor`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm doctor`.
#[derive(Debug, clap::Args)]
pub struct DoctorArgs {}

pub fn run(_args: DoctorArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm doctor` is not implemented yet")
}
