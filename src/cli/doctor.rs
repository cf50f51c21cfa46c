//! `snakefarm doctor`: one MCAP file → its problems, each at its byte offset; exit 1 when there are errors.

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::inspect::{DoctorConfig, doctor_file, render};

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm doctor`.
#[derive(Debug, clap::Args)]
pub struct DoctorArgs {
    /// The MCAP file to check.
    pub path: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Count log times that go backwards within a channel as errors (the MCAP spec allows them; by default
    /// they are warnings).
    #[arg(long)]
    pub strict_order: bool,
    /// Also decode every message with its channel's schema (ROS 2 CDR and ROS 1 messages, protobuf, JSON) and
    /// report, per channel, the first message that does not decode and the byte offset in it where decoding
    /// stopped.
    #[arg(long)]
    pub decode: bool,
}

pub fn run(args: DoctorArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    let DoctorArgs {
        path,
        json,
        strict_order,
        decode,
    } = args;
    super::require_input(&path)?;
    let config = DoctorConfig {
        strict_order,
        decode,
    };
    let report =
        doctor_file(&path, &config).with_context(|| format!("cannot check {}", path.display()))?;
    let text = if json {
        serde_json::to_string_pretty(&report)?
    } else {
        render::doctor_text(&report)
    };
    super::inspect::print_stdout(&text).context("cannot write the report")?;
    Ok(if report.is_healthy() {
        Outcome::Ok
    } else {
        Outcome::Failure
    })
}
