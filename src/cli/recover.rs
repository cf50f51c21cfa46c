//! `snakefarm recover`.

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm recover`.
#[derive(Debug, clap::Args)]
pub struct RecoverArgs {}

pub fn run(_args: RecoverArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    anyhow::bail!("`snakefarm recover` is not implemented yet")
}
