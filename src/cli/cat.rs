//! `snakefarm cat`: one MCAP file → its messages as NDJSON on stdout, decoded through their schemas.

use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::inspect::{CatConfig, CatFormat, cat_file};

use super::{GlobalArgs, Outcome};

/// Output format of `snakefarm cat`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// One JSON object per message: topic, log_time_ns, publish_time_ns, sequence, channel_id, schema, and
    /// `message` (decoded) or `message_base64` (raw bytes of encodings that cannot be decoded).
    Ndjson,
}

/// Arguments of `snakefarm cat`.
#[derive(Debug, clap::Args)]
pub struct CatArgs {
    /// The MCAP file to read. Messages are printed in file order.
    pub path: PathBuf,
    /// Only messages on these topics (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Only messages logged at or after this time, in nanoseconds.
    #[arg(long)]
    pub start: Option<u64>,
    /// Only messages logged before this time, in nanoseconds.
    #[arg(long)]
    pub end: Option<u64>,
    /// Output format.
    #[arg(long, value_enum, default_value = "ndjson")]
    pub format: Format,
    /// Read the file with read(2) instead of a memory map. The map saves copying every byte out of the
    /// page cache (a sixth of the time on an uncompressed bag), but a file that another process shortens
    /// while cat reads it then ends cat with SIGBUS instead of an error; a file that grows, as one being
    /// recorded does, is safe either way.
    #[arg(long)]
    pub no_mmap: bool,
}

pub fn run(args: CatArgs, _global: &GlobalArgs) -> anyhow::Result<Outcome> {
    super::require_input(&args.path)?;
    if let (Some(s), Some(e)) = (args.start, args.end)
        && e < s
    {
        return Err(super::usage(anyhow::anyhow!(
            "--end ({e}) is before --start ({s})"
        )));
    }
    let config = CatConfig {
        topics: (!args.topics.is_empty()).then(|| args.topics.into_iter().collect::<BTreeSet<_>>()),
        start_ns: args.start,
        end_ns: args.end,
        format: match args.format {
            Format::Ndjson => CatFormat::Ndjson,
        },
        no_mmap: args.no_mmap,
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::with_capacity(256 * 1024, stdout.lock());
    let summary = match cat_file(&args.path, &config, &mut out) {
        Err(snakefarm::inspect::InspectError::Output(e))
            if e.kind() == std::io::ErrorKind::BrokenPipe =>
        {
            return Ok(Outcome::Ok);
        }
        other => other.with_context(|| format!("cannot read {}", args.path.display()))?,
    };
    let file_len = fs_err::metadata(&args.path)?.len();
    if summary.messages_written == 0
        && let Some(what) =
            snakefarm::recording::reader::Damage::not_mcap(file_len, &summary.damage)
    {
        anyhow::bail!("{} is not an MCAP file: {what}", args.path.display());
    }
    for d in &summary.damage {
        tracing::warn!(
            "{}: {:?} at {}: {}",
            args.path.display(),
            d.kind,
            d.at,
            d.detail
        );
    }
    for f in summary.decode_failures.values() {
        tracing::warn!(
            "{}: {} messages on {} could not be decoded (printed as base64); the first: {}",
            args.path.display(),
            f.messages,
            f.topic,
            f.first_error
        );
    }
    if summary.messages_without_channel > 0 {
        tracing::warn!(
            "{} messages on unknown channels were skipped",
            summary.messages_without_channel
        );
    }
    Ok(
        if summary.damage.is_empty()
            && summary.messages_without_channel == 0
            && summary.decode_errors == 0
        {
            Outcome::Ok
        } else {
            Outcome::DataDropped
        },
    )
}
