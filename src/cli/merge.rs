//! `snakefarm merge`: datasets written by separate workers → one dataset (report as JSON on stdout).

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::convert::{ConvertError, merge};

use super::{GlobalArgs, Outcome, usage};

/// Arguments of `snakefarm merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The datasets to merge (same profile, frame layout and fps), e.g. the converted `--shard-index` runs.
    #[arg(required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    /// The dataset directory to create. It must not exist; it appears only when the merge is complete.
    #[arg(long)]
    pub out: PathBuf,
    /// Data files are closed before they pass this many megabytes (MiB). Default: the first input's cap.
    #[arg(long, value_parser = super::values::at_least_one_u64)]
    pub max_file_mb: Option<u64>,
}

pub fn run(args: MergeArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    for p in &args.inputs {
        super::require_input(p)?;
        if !p.is_dir() {
            return Err(usage(anyhow::anyhow!(
                "{} is not a dataset directory",
                p.display()
            )));
        }
    }
    let cfg = merge::MergeConfig {
        inputs: args.inputs.clone(),
        out: args.out.clone(),
        max_file_bytes: args.max_file_mb.map(|mb| mb.max(1) * 1024 * 1024),
    };
    let report = match merge::merge(&cfg) {
        Err(e @ (ConvertError::BadDataset { .. } | ConvertError::MergeMismatch(_))) => {
            return Err(usage(e));
        }
        other => other.with_context(|| format!("merging into {}", cfg.out.display()))?,
    };
    println!("{}", serde_json::to_string_pretty(&report)?);
    tracing::info!(
        episodes = report.episodes,
        frames = report.frames,
        "wrote {}",
        report.out.display()
    );
    Ok(Outcome::Ok)
}
