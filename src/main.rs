//! The `snakefarm` binary: parse arguments, set up logging, dispatch to a verb, map the outcome to an exit code.

mod cli;

use std::process::ExitCode;

use clap::Parser as _;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    cli::init_logging(&args.global);
    match cli::run(args) {
        Ok(outcome) => outcome.exit_code(),
        Err(err) => {
            eprintln!("error: {err:#}");
            if err.downcast_ref::<cli::UsageError>().is_some() {
                cli::Outcome::Usage.exit_code()
            } else {
                cli::Outcome::Failure.exit_code()
            }
        }
    }
}
