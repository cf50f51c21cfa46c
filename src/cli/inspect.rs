//! `snakefarm inspect`: one or more MCAP files (or directories of them) → a report per file and a total.

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::inspect::{InspectConfig, inspect_files, render};

use super::{GlobalArgs, Outcome};

/// Arguments of `snakefarm inspect`.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// MCAP files, or directories searched recursively for `*.mcap` files.
    #[arg(required = true)]
    pub paths: Vec<PathBuf>,
    /// Print the report as JSON (the same fields as the text).
    #[arg(long)]
    pub json: bool,
    /// Scan the data section even when the file has a usable summary.
    #[arg(long)]
    pub scan: bool,
}

pub fn run(args: InspectArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    let InspectArgs { paths, json, scan } = args;
    for p in &paths {
        super::require_input(p)?;
    }
    let files = mcap_files(&paths).map_err(super::usage)?;
    let config = InspectConfig { force_scan: scan };
    let bar = super::progress_bar(global, files.len() as u64, "files");
    let set = inspect_files(&files, &config, || bar.inc(1));
    bar.finish_and_clear();
    let single = paths.len() == 1 && files.len() == 1 && paths[0].is_file();
    let text = match (json, single) {
        (true, true) if set.failures.is_empty() => serde_json::to_string_pretty(&set.files[0])?,
        (true, _) => serde_json::to_string_pretty(&set)?,
        (false, true) if set.failures.is_empty() => render::inspect_text(&set.files[0]),
        (false, _) => render::inspect_set_text(&set),
    };
    print_stdout(&text).context("cannot write the report")?;
    // A file that is not MCAP at all (or is empty) fails here as in `doctor`; a damaged one is reported.
    let not_mcap: Vec<_> = set
        .files
        .iter()
        .filter_map(|r| {
            snakefarm::recording::reader::Damage::not_mcap(r.file_size_bytes, &r.damage)
                .map(|what| (r, what))
        })
        .collect();
    for (r, what) in &not_mcap {
        tracing::error!("{} is not an MCAP file: {what}", r.path.display());
    }
    if set.failures.is_empty() && not_mcap.is_empty() {
        Ok(Outcome::Ok)
    } else if set.failures.is_empty() {
        Ok(Outcome::Failure)
    } else {
        for f in &set.failures {
            tracing::error!("{}: {}", f.path.display(), f.error);
        }
        tracing::error!("{}/{} files failed", set.failures.len(), files.len());
        Ok(Outcome::Failure)
    }
}

/// The `*.mcap` files under `dir`, recursively, each directory's entries sorted. `whole` is asked first of each
/// directory: when it takes the directory (pushes what it wants and returns true), the walk does not descend.
pub(super) fn walk_mcap(
    dir: &std::path::Path,
    out: &mut Vec<PathBuf>,
    whole: &mut dyn FnMut(&std::path::Path, &mut Vec<PathBuf>) -> anyhow::Result<bool>,
) -> anyhow::Result<()> {
    if whole(dir, out)? {
        return Ok(());
    }
    let mut entries: Vec<PathBuf> = fs_err::read_dir(dir)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    entries.sort();
    for p in entries {
        if p.is_dir() {
            walk_mcap(&p, out, whole)?;
        } else if p.extension().is_some_and(|e| e == "mcap") {
            out.push(p);
        }
    }
    Ok(())
}

/// The MCAP files named by `paths`: files as given, directories searched recursively for `*.mcap`, each
/// directory's files sorted (`convert` finds its inputs the same way).
pub(super) fn mcap_files(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            walk_mcap(p, &mut files, &mut |_, _| Ok(false))?;
        } else if p.is_file() {
            files.push(p.clone());
        } else {
            anyhow::bail!(
                "cannot read {}: neither a file nor a directory",
                p.display()
            );
        }
    }
    if files.is_empty() {
        anyhow::bail!("no MCAP files found");
    }
    Ok(files)
}

/// Writes `text` (and a final newline if it has none) to stdout; a closed pipe is not an error.
pub(super) fn print_stdout(text: &str) -> std::io::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    let result = out
        .write_all(text.as_bytes())
        .and_then(|()| {
            if text.ends_with('\n') {
                Ok(())
            } else {
                out.write_all(b"\n")
            }
        })
        .and_then(|()| out.flush());
    match result {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}
