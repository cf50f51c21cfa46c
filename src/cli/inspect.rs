//! `snakefarm inspect`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm inspect`.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {}

pub fn run(_args: InspectArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm inspect` is not implemented yet")
}
