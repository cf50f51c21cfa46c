//! `snakefarm cat`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm cat`.
#[derive(Debug, clap::Args)]
pub struct CatArgs {}

pub fn run(_args: CatArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm cat` is not implemented yet")
}
