//! Command line: one file per verb, each with its clap `Args` and a `run` that turns them into a validated
//! library config and calls the library. Only the binary sees this module.
//!
//! # Exit codes
//!
//! The same in every verb (`docs/exit-codes.md` holds this table too; `tests/it` checks it for every verb):
//!
//! | code | meaning | for example |
//! |---|---|---|
//! | 0 | done | |
//! | 1 | failure: an input is not what the verb needs, or the work could not be done | a file that is not MCAP or is empty (`inspect`, `doctor`, `cat`, `recover`, one `convert` input), `doctor` found errors, `check` found a broken rule, a read-only or full `--out` |
//! | 2 | usage: the command line is wrong | an unknown flag, a number out of its range, an input path that does not exist, an `--out` that may not be written into |
//! | 3 | finished, but some data was dropped or skipped | a damaged input read past (`recover`, `convert`, `cat`), frames without a state in tolerance |
//!
//! Messages about files use one wording per failure: "cannot read PATH", "cannot write PATH", "cannot create
//! PATH", "cannot rename PATH", each followed by its cause.

// Each verb's `run` consumes its parsed arguments once; taking them by value is the natural signature.
#![allow(clippy::needless_pass_by_value)]

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod cat;
mod check;
mod convert;
mod doctor;
mod generate;
mod inspect;
mod merge;
mod progress;
mod recover;
mod run;
mod train;
mod values;

pub use progress::progress_bar;

/// snakefarm: a simulator farm for a planar snake robot, MCAP inspection and recovery, MCAP → Parquet/Arrow
/// dataset conversion with leakage-free splits, and an ndarray trainer that learns a 25-d representation.
///
/// stdout carries data (reports, JSON, NDJSON); logs and progress go to stderr.
/// Exit codes: 0 ok, 1 failure, 2 usage error, 3 finished but some data was dropped or skipped.
#[derive(Debug, Parser)]
#[command(
    name = "snakefarm",
    version,
    about,
    long_about,
    propagate_version = true
)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalArgs,
    #[command(subcommand)]
    pub command: Command,
}

/// Options every verb understands.
#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// More log output on stderr (-v: debug, -vv: trace). `RUST_LOG` overrides it.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// No progress bars and only warnings and errors on stderr.
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// Print on stderr how long each phase took (`tracing` spans, as each one closes: `time.busy` is its
    /// wall time) and, for `convert`, the thread-seconds per stage (read, decode, join, PNG, Parquet…).
    /// Works with `-q`.
    #[arg(long, global = true)]
    pub timings: bool,
    /// Set by `snakefarm run` for its stages: their stdout documents are not printed (run prints one summary).
    #[arg(skip)]
    pub inner_stage: bool,
}

/// Prints a verb's stdout document, unless the verb runs as a stage of `snakefarm run`.
pub(crate) fn emit(global: &GlobalArgs, text: &str) {
    if !global.inner_stage {
        println!("{text}");
    }
}

#[derive(Debug, Subcommand)]
#[allow(
    clippy::large_enum_variant,
    reason = "parsed once per process; boxing would only obscure the dispatch"
)]
pub enum Command {
    /// Simulate snake-robot episodes in parallel and write one MCAP file per episode.
    Generate(generate::GenerateArgs),
    /// Summarise one or more MCAP files (or directories of them): channels, counts, rates, chunks, metadata.
    Inspect(inspect::InspectArgs),
    /// Check that an MCAP file is well-formed; exit 1 when it is not. Every problem is reported with its byte offset.
    Doctor(doctor::DoctorArgs),
    /// Salvage a damaged MCAP file into a valid, indexed one; exit 3 when something had to be dropped.
    Recover(recover::RecoverArgs),
    /// Print messages, decoded through their schema, as NDJSON.
    Cat(cat::CatArgs),
    /// Convert MCAP logs into a sharded Parquet/Arrow dataset with train and validation splits.
    Convert(convert::ConvertArgs),
    /// Check that a dataset is what loaders (LeRobot, Hugging Face datasets, pyarrow) assume; exit 1 if not.
    Check(check::CheckArgs),
    /// Merge datasets written by separate workers into one, renumbering episodes and indices.
    Merge(merge::MergeArgs),
    /// Train the autoencoder and the head-position predictor on a dataset, and write a report.
    Train(train::TrainArgs),
    /// The whole pipeline on a small default: generate → convert → check → train → report.
    Run(run::RunArgs),
}

/// How a verb finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything was done.
    Ok,
    /// The verb failed (also: `doctor` found problems, `check` found a broken rule).
    Failure,
    /// Bad arguments or config.
    Usage,
    /// Finished, but some data was dropped or skipped.
    DataDropped,
}

impl Outcome {
    /// The process exit code of this outcome: 0, 1, 2 or 3.
    #[must_use]
    pub fn exit_code(self) -> ExitCode {
        ExitCode::from(match self {
            Outcome::Ok => 0,
            Outcome::Failure => 1,
            Outcome::Usage => 2,
            Outcome::DataDropped => 3,
        })
    }
}

/// An error in the user's arguments or config (exit code 2), as opposed to a failure while working.
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct UsageError(pub anyhow::Error);

/// Wraps an error as a usage error (exit code 2).
pub fn usage(err: impl Into<anyhow::Error>) -> anyhow::Error {
    anyhow::Error::new(UsageError(err.into()))
}

/// An input path named on the command line must exist: a missing one is a usage error (exit 2) in every verb.
pub(crate) fn require_input(path: &std::path::Path) -> anyhow::Result<()> {
    match fs_err::metadata(path) {
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(usage(anyhow::anyhow!(
            "cannot read {}: no such file or directory",
            path.display()
        ))),
        Err(e) => Err(anyhow::Error::new(e)),
    }
}

/// Runs the verb.
pub fn run(cli: Cli) -> anyhow::Result<Outcome> {
    let global = &cli.global;
    match cli.command {
        Command::Generate(args) => generate::run(args, global),
        Command::Inspect(args) => inspect::run(args, global),
        Command::Doctor(args) => doctor::run(args, global),
        Command::Recover(args) => recover::run(args, global),
        Command::Cat(args) => cat::run(args, global),
        Command::Convert(args) => convert::run(args, global),
        Command::Check(args) => check::run(args, global),
        Command::Merge(args) => merge::run(args, global),
        Command::Train(args) => train::run(args, global),
        Command::Run(args) => run::run(args, global),
    }
}

/// Logs go to stderr through `tracing`; `-v`/`-q` set the level, `RUST_LOG` overrides it; `NO_COLOR` is respected.
pub fn init_logging(global: &GlobalArgs) {
    use tracing_subscriber::EnvFilter;
    let default = match (global.quiet, global.verbose) {
        (true, _) => "warn",
        (false, 0) => "info",
        (false, 1) => "debug",
        (false, _) => "trace",
    };
    let mut filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    if global.timings {
        filter = filter.add_directive(
            "snakefarm::timing=debug"
                .parse()
                .expect("invariant: a valid directive"),
        );
    }
    let ansi = std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
        && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let fmt = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false);
    if global.timings {
        // Each line stamped with the time since the start; each span's close gives its busy and idle time.
        fmt.with_timer(tracing_subscriber::fmt::time::Uptime::default())
            .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
            .init();
    } else {
        fmt.without_time().init();
    }
}
