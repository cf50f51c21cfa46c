//! Convert, timing: the wall time of each phase of a conversion as `tracing` spans, and the time per stage
//! summed over threads. Both go to the target [`TARGET`] at the debug level: `snakefarm --timings convert …`
//! prints each phase's span as it closes (`time.busy`) and the stage totals at the end; `-v` or
//! `RUST_LOG=snakefarm::timing=debug` gives the stage totals alone. The stages are counters rather than spans
//! because they are entered per message and per batch, where a span would cost more than the work it times; a
//! disabled [`Timer`] costs tracing's level check (one relaxed atomic load).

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

/// The `tracing` target of the phases' spans and the stages' totals.
pub(crate) const TARGET: &str = "snakefarm::timing";

/// Whether the subscriber takes [`TARGET`]'s debug events (the CLI's `--timings` or `-v`, or `RUST_LOG`).
#[must_use]
pub(crate) fn enabled() -> bool {
    tracing::enabled!(target: TARGET, tracing::Level::DEBUG)
}

/// Enters the span of one phase of a conversion (its wall time is printed when it closes, with
/// `--timings`).
pub(crate) fn phase(name: &'static str) -> tracing::span::EnteredSpan {
    tracing::debug_span!(target: TARGET, "phase", name).entered()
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

/// Starts the timing of a conversion: what an earlier one left (one that failed before its report) is cleared.
pub(crate) fn begin() {
    if enabled() {
        take_totals();
    }
}

/// Reports the stage totals (thread-seconds) as debug events when timing is enabled, and clears them, so that
/// a later conversion in the same process reports only its own.
pub(crate) fn report(wall_s: f64) {
    if !enabled() {
        return;
    }
    for (stage, thread_s) in take_totals() {
        tracing::debug!(
            target: TARGET,
            stage,
            thread_s = format_args!("{thread_s:.3}"),
            wall_s = format_args!("{wall_s:.3}"),
            "convert stage"
        );
    }
}
