//! `snakefarm check`: is a dataset what loaders assume? Problems on stdout (text, or JSON with `--json`), one
//! per line with the file it is in, then the rules skipped (on a LeRobot dataset without our manifest); exit 1
//! if there is any problem.

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::check;

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The dataset directory (any profile: lerobot, hf or arrow), or any LeRobot v3 dataset (one LeRobot wrote,
    /// or its tools edited): without our manifest.json it is checked against its meta/info.json, and the rules
    /// that need the manifest are skipped and listed.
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
        for s in &report.skipped {
            if global.inner_stage {
                tracing::warn!("{s}");
            } else {
                println!("{s}");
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
