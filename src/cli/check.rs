//! `snakefarm check`: is a dataset what loaders assume? Problems on stdout (text, or JSON with `--json`), one
//! per line with the file it is in; exit 1 if there is any.

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::check;

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The dataset directory (any profile: lerobot, hf or arrow).
    pub dataset: PathBuf,
    /// Print the report as JSON (root, profile, counts, problems with rule, file and detail).
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: CheckArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    super::require_input(&args.dataset)?;
    let report = check::check(&args.dataset)
        .with_context(|| format!("checking {}", args.dataset.display()))?;
    if args.json {
        super::emit(global, &serde_json::to_string_pretty(&report)?);
    } else {
        for p in &report.problems {
            if global.inner_stage {
                tracing::error!("{p}");
            } else {
                println!("{p}");
            }
        }
    }
    if report.ok() {
        tracing::info!(
            episodes = report.episodes,
            frames = report.frames,
            files = report.data_files,
            "{}: every rule holds",
            args.dataset.display()
        );
        Ok(Outcome::Ok)
    } else {
        tracing::error!(
            "{}: {} problems",
            args.dataset.display(),
            report.problems.len()
        );
        Ok(Outcome::Failure)
    }
}
