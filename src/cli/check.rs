//! `snakefarm check`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {}

pub fn run(_args: CheckArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm check` is not implemented yet")
}
