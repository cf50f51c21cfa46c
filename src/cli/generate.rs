//! `snakefarm generate`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm generate`.
#[derive(Debug, clap::Args)]
pub struct GenerateArgs {}

pub fn run(_args: GenerateArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm generate` is not implemented yet")
}
