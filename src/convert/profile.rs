//! Convert, profiling: wall-clock time per stage of a conversion, summed over threads, and the wall time of its
//! phases, reported as `tracing` events at the debug level at the end of `convert` (`snakefarm -v convert …`, or
//! `RUST_LOG=snakefarm::convert::profile=debug`). Off unless that level is enabled: a disabled [`Timer`] costs
//! tracing's level check (one relaxed atomic load). The library reads no environment variable for it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// The stages that are timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stage {
    /// Reading the file and decompressing MCAP chunks (the `mcap` reader, outside our callbacks).
    Read,
    /// Protobuf decoding of messages.
    Decode,
    /// The as-of join.
    Join,
    /// PNG work: header parse, JPEG/RawImage → PNG encode, sampled decodes for stats.
    Png,
    /// Building Arrow batches and the float statistics.
    Batch,
    /// Parquet encoding + compression of the temporary files (`ArrowWriter::write` / flush / finish).
    Parquet,
    /// Final data files: column chunks copied, indices re-encoded.
    Assemble,
    /// `meta/*`, card, manifest.
    Meta,
}

const STAGES: [(Stage, &str); 8] = [
    (Stage::Read, "read+decompress"),
    (Stage::Decode, "protobuf decode"),
    (Stage::Join, "join"),
    (Stage::Png, "png"),
    (Stage::Batch, "arrow batch+stats"),
    (Stage::Parquet, "parquet encode+zstd"),
    (Stage::Assemble, "assemble data files"),
    (Stage::Meta, "metadata"),
];

static NANOS: [AtomicU64; 8] = [const { AtomicU64::new(0) }; 8];

/// Whether the subscriber takes this module's debug events (the CLI's `-v`, or `RUST_LOG`).
#[must_use]
pub(crate) fn enabled() -> bool {
    tracing::enabled!(tracing::Level::DEBUG)
}

/// Adds the time from its creation to its drop to a stage (when profiling is enabled).
pub(crate) struct Timer {
    stage: Stage,
    start: Option<Instant>,
}

impl Timer {
    #[must_use]
    pub fn start(stage: Stage) -> Timer {
        Timer {
            stage,
            start: enabled().then(Instant::now),
        }
    }
}

impl Drop for Timer {
    fn drop(&mut self) {
        if let Some(s) = self.start {
            add(self.stage, s.elapsed().as_nanos() as u64);
        }
    }
}

/// Adds `nanos` to a stage.
pub(crate) fn add(stage: Stage, nanos: u64) {
    NANOS[stage as usize].fetch_add(nanos, Ordering::Relaxed);
}

/// The stage totals in seconds, in stage order, set back to zero (what [`report`] prints is the time since the
/// last report: one conversion's).
fn take_totals() -> Vec<(&'static str, f64)> {
    STAGES
        .iter()
        .map(|&(s, name)| {
            (
                name,
                NANOS[s as usize].swap(0, Ordering::Relaxed) as f64 * 1e-9,
            )
        })
        .collect()
}

/// The moments [`mark`] recorded, in order.
static MARKS: std::sync::Mutex<Vec<(&'static str, Instant)>> = std::sync::Mutex::new(Vec::new());

/// [`MARKS`], also after a panic elsewhere (a list of instants has no state to break).
fn marks() -> std::sync::MutexGuard<'static, Vec<(&'static str, Instant)>> {
    MARKS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Starts the profile of a conversion: what an earlier one left (one that failed before its report) is cleared.
pub(crate) fn begin() {
    if enabled() {
        take_totals();
        marks().clear();
        mark("start");
    }
}

/// Records that the conversion reached a phase (when profiling is enabled): the report gives the wall time
/// between phases, which shows what is serial.
pub(crate) fn mark(phase: &'static str) {
    if enabled() {
        marks().push((phase, Instant::now()));
    }
}

/// Reports the stage totals (thread-seconds) and the phases' wall times (seconds since the start of `convert`)
/// as debug events when profiling is enabled, and clears them, so that a later conversion in the same process
/// reports only its own.
pub(crate) fn report(wall_s: f64) {
    if !enabled() {
        return;
    }
    for (stage, thread_s) in take_totals() {
        tracing::debug!(
            stage,
            thread_s = format_args!("{thread_s:.3}"),
            wall_s = format_args!("{wall_s:.3}"),
            "convert stage"
        );
    }
    let marks = std::mem::take(&mut *marks());
    if let Some(&(_, first)) = marks.first() {
        for &(phase, at) in &marks {
            let since_start_s = at.duration_since(first).as_secs_f64();
            tracing::debug!(
                phase,
                since_start_s = format_args!("{since_start_s:.4}"),
                "convert phase"
            );
        }
    }
}
