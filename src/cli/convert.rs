//! `snakefarm convert`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {}

pub fn run(_args: ConvertArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm convert` is not implemented yet")
}
