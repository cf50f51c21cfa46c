//! `snakefarm train`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {}

pub fn run(_args: TrainArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm train` is not implemented yet")
}
