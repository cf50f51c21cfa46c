//! `snakefarm recover`: a damaged MCAP file → a valid, indexed one, verified by reading it back; exit 3 when
//! something was dropped.

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::inspect::{RecoverConfig, recover_file, render};

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm recover`.
#[derive(Debug, clap::Args)]
pub struct RecoverArgs {
    /// The damaged MCAP file.
    pub input: PathBuf,
    /// Where to write the recovered file. It is written under a temporary name and renamed only once it
    /// reads back with every record that was kept.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// zstd level of the output's chunks (1 to 19).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=19))]
    pub zstd_level: u32,
    /// Target uncompressed chunk size of the output, in bytes.
    #[arg(long, default_value_t = 1024 * 1024, value_parser = super::values::at_least_one_u64)]
    pub chunk_size_bytes: u64,
    /// Replace the output file if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: RecoverArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    super::require_input(&args.input)?;
    if !args.input.is_file() {
        return Err(super::usage(anyhow::anyhow!(
            "cannot read {}: it is a directory, not a file",
            args.input.display()
        )));
    }
    if args.output.is_dir() {
        return Err(super::usage(anyhow::anyhow!(
            "cannot write {}: it is a directory (name the recovered file)",
            args.output.display()
        )));
    }
    if args.output.exists() {
        let same = fs_err::canonicalize(&args.output)? == fs_err::canonicalize(&args.input)?;
        if same {
            return Err(super::usage(anyhow::anyhow!(
                "the output must not be the input"
            )));
        }
        if !args.force {
            return Err(super::usage(anyhow::anyhow!(
                "{} exists (pass --force to replace it)",
                args.output.display()
            )));
        }
    }
    if args.chunk_size_bytes == 0 {
        return Err(super::usage(anyhow::anyhow!(
            "--chunk-size-bytes must be positive"
        )));
    }
    let config = RecoverConfig {
        input: args.input,
        output: args.output,
        zstd_level: args.zstd_level,
        chunk_size_bytes: args.chunk_size_bytes,
    };
    let report = recover_file(&config)
        .with_context(|| format!("cannot recover {}", config.input.display()))?;
    let text = if args.json {
        serde_json::to_string_pretty(&report)?
    } else {
        render::recover_text(&report)
    };
    super::inspect::print_stdout(&text).context("cannot write the report")?;
    Ok(if report.dropped.any() {
        Outcome::DataDropped
    } else {
        Outcome::Ok
    })
}
