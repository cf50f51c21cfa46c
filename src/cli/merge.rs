//! `snakefarm merge`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {}

pub fn run(_args: MergeArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm merge` is not implemented yet")
}
