//! Convert, profiling: wall-clock time per stage of a conversion, summed over threads, behind the environment
//! variable `SNAKEFARM_CONVERT_PROFILE=1` (printed to stderr at the end of `convert`). Off by default: a disabled
//! [`Timer`] costs one relaxed atomic load.

use std::sync::OnceLock;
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

/// Whether `SNAKEFARM_CONVERT_PROFILE` is set (to anything but `0`).
#[must_use]
pub fn enabled() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var("SNAKEFARM_CONVERT_PROFILE").is_ok_and(|v| v != "0"))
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

/// Prints the stage totals and the phases' wall times to stderr when profiling is enabled, and clears them, so
/// that a later conversion in the same process reports only its own.
pub fn report(wall_s: f64) {
    if !enabled() {
        return;
    }
    eprintln!("convert profile (thread-seconds; wall {wall_s:.3} s):");
    for (name, s) in take_totals() {
        eprintln!("  {name:<22} {s:>8.3}");
    }
    let marks = std::mem::take(&mut *marks());
    if let Some(&(_, first)) = marks.first() {
        eprintln!("phases (wall seconds since the start of convert):");
        for &(phase, at) in &marks {
            eprintln!(
                "  {phase:<26} {:>8.4}",
                at.duration_since(first).as_secs_f64()
            );
        }
    }
}
