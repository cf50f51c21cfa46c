//! `snakefarm run`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {}

pub fn run(_args: RunArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm run` is not implemented yet")
}
