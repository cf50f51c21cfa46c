//! Simulation errors: reads a config (or its TOML text), writes the problems found in it.

use std::fmt;
use std::path::PathBuf;

/// One problem with a [`SimConfig`](super::config::SimConfig): which field, and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// Dotted field path inside the config, e.g. `snake.link_length_m`.
    pub path: String,
    /// What is wrong, as a sentence fragment ("must be positive, got -1").
    pub problem: String,
}

impl ConfigProblem {
    pub(crate) fn new(path: impl Into<String>, problem: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            problem: problem.into(),
        }
    }
}

impl fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.problem)
    }
}

/// Wraps the list so that the error message can print every problem.
fn list(problems: &[ConfigProblem]) -> String {
    problems
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// Errors of the simulation stage.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The config has one or more bad fields; all of them are listed.
    #[error("invalid simulation config ({} problem(s)): {}", problems.len(), list(problems))]
    InvalidConfig { problems: Vec<ConfigProblem> },
    /// A TOML config text could not be parsed (syntax, wrong type or unknown key).
    #[error("cannot parse simulation config {path}")]
    ParseConfig {
        /// The file the text came from (`<inline>` when it did not come from a file).
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    /// A config file could not be read.
    #[error("cannot read simulation config")]
    ReadConfig {
        #[source]
        source: std::io::Error,
    },
}
