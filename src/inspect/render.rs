//! Inspect, render: the report structs → the text the verbs print (the JSON form is the same structs
//! serialized).

use std::fmt::Write as _;

use super::doctor::{DoctorReport, Severity};
use super::recover::RecoverReport;
use super::report::{InspectReport, InspectSet, ReportSource};

fn time_s(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| v.to_string())
}

/// `inspect` of one file, as text.
#[must_use]
pub fn inspect_text(r: &InspectReport) -> String {
    let mut s = String::new();
    let w = &mut s;
    let _ = writeln!(w, "file:        {}", r.path.display());
    let _ = writeln!(w, "size:        {} bytes", r.file_size_bytes);
    let _ = match &r.source {
        ReportSource::Summary => writeln!(w, "source:      summary"),
        ReportSource::Scan { reason } => {
            writeln!(w, "source:      scan of the data section ({reason})")
        }
    };
    let _ = writeln!(w, "library:     {}", opt(r.library.as_deref()));
    let _ = writeln!(w, "profile:     {}", opt(r.profile.as_deref()));
    let _ = writeln!(w, "messages:    {}", opt(r.message_count));
    if let Some(d) = r.duration_ns {
        let _ = writeln!(w, "duration:    {} s", time_s(d));
    }
    if let (Some(a), Some(b)) = (r.message_start_time_ns, r.message_end_time_ns) {
        let _ = writeln!(w, "start:       {} s", time_s(a));
        let _ = writeln!(w, "end:         {} s", time_s(b));
    }
    if !r.compression.is_empty() {
        let _ = writeln!(w, "compression:");
        for c in &r.compression {
            let _ = writeln!(
                w,
                "  {}: [{} chunks] [{} → {} bytes] [ratio {:.2}]",
                c.compression, c.chunk_count, c.uncompressed_bytes, c.compressed_bytes, c.ratio
            );
        }
        let ch = &r.chunks;
        let _ = writeln!(
            w,
            "chunks:      {} (uncompressed min {} / mean {:.0} / max {} bytes), overlapping {}, max concurrent {}",
            ch.count,
            ch.min_uncompressed_bytes,
            ch.mean_uncompressed_bytes,
            ch.max_uncompressed_bytes,
            ch.overlapping,
            ch.max_concurrent
        );
    }
    let _ = writeln!(w, "channels:    {}", r.channel_count);
    for c in &r.channels {
        let rate = c
            .rate_hz
            .map_or_else(|| "-".to_owned(), |h| format!("{h:.2} Hz"));
        let _ = write!(
            w,
            "  ({}) {}  {} msgs ({rate})  : {} [{}] ({})",
            c.id,
            c.topic,
            opt(c.message_count),
            opt(c.schema_name.as_deref()),
            opt(c.schema_encoding.as_deref()),
            c.message_encoding
        );
        if let Some(img) = &c.image {
            let _ = write!(
                w,
                "  frame {}x{} {}",
                opt(img.width_px),
                opt(img.height_px),
                img.encoding
            );
        }
        if let Some(e) = &c.image_error {
            let _ = write!(w, "  frame: {e}");
        }
        let _ = writeln!(w);
    }
    let _ = writeln!(w, "schemas:     {}", r.schema_count);
    let _ = writeln!(w, "attachments: {}", r.attachment_count);
    for a in &r.attachments {
        let _ = writeln!(w, "  {} [{}] {} bytes", a.name, a.media_type, a.data_bytes);
    }
    let _ = writeln!(w, "metadata:    {}", r.metadata_count);
    for m in &r.metadata_names {
        let _ = writeln!(w, "  {m}");
    }
    if let Some(e) = &r.episode {
        let _ = writeln!(
            w,
            "episode:     {} (index {}, run seed {}, episode seed {}, {} fps, snakefarm {})",
            opt(e.episode_uid.as_deref()),
            opt(e.episode_index),
            opt(e.run_seed),
            opt(e.episode_seed),
            opt(e.fps),
            opt(e.snakefarm_version.as_deref())
        );
        if !e.drawn.is_empty() {
            let _ = writeln!(w, "drawn:       {} values", e.drawn.len());
            for (key, value) in &e.drawn {
                let _ = writeln!(w, "  {key} = {value}");
            }
        }
    }
    for d in &r.damage {
        let _ = writeln!(w, "damage:      {:?} at {}: {}", d.kind, d.at, d.detail);
    }
    s
}

/// `inspect` of several files, as text: each report, then the total.
#[must_use]
pub fn inspect_set_text(set: &InspectSet) -> String {
    let mut s = String::new();
    for r in &set.files {
        s.push_str(&inspect_text(r));
        s.push('\n');
    }
    for f in &set.failures {
        let _ = writeln!(s, "failed:      {}: {}", f.path.display(), f.error);
    }
    for b in &set.bags {
        bag_text(&mut s, b);
    }
    let t = &set.total;
    let _ = writeln!(
        s,
        "total:       {} files ({} failed), {} bytes, {} messages, {} s, {} attachments, {} metadata",
        t.file_count,
        t.failed_file_count,
        t.file_size_bytes,
        t.message_count,
        time_s(t.duration_ns),
        t.attachment_count,
        t.metadata_count
    );
    for (topic, n) in &t.topics {
        let _ = writeln!(s, "  {topic}: {n} msgs");
    }
    s
}

/// A rosbag2 bag as a whole.
fn bag_text(s: &mut String, b: &super::rosbag::BagReport) {
    let _ = writeln!(s, "rosbag2:     {}", b.path.display());
    let _ = writeln!(
        s,
        "  version {}, storage {}, distro {}, compression {}",
        opt(b.version),
        opt(b.storage_identifier.as_deref()),
        opt(b.ros_distro.as_deref()),
        opt(b.compression_format.as_deref())
    );
    let _ = writeln!(
        s,
        "  messages:  {} (metadata.yaml: {}), duration {} s (metadata.yaml: {} s)",
        b.messages_in_files,
        opt(b.message_count),
        b.files_duration_ns.map_or_else(|| "-".to_owned(), time_s),
        b.duration_ns.map_or_else(|| "-".to_owned(), time_s)
    );
    let _ = writeln!(s, "  files:     {}", b.files.len());
    for f in &b.files {
        let _ = writeln!(s, "    {}  {} msgs", f.path, opt(f.messages_in_file));
    }
    let _ = writeln!(s, "  topics:    {}", b.topics.len());
    for t in &b.topics {
        let _ = writeln!(
            s,
            "    {}  {} msgs  : {} ({})",
            t.name, t.message_count, t.type_name, t.serialization_format
        );
    }
    for p in &b.problems {
        let _ = writeln!(s, "  problem:   {p}");
    }
}

/// `doctor`, as text.
#[must_use]
pub fn doctor_text(r: &DoctorReport) -> String {
    let mut s = String::new();
    for p in &r.problems {
        let level = match p.severity {
            Severity::Error => "error",
            Severity::Warning => "warning",
        };
        let at = p.at.map_or_else(String::new, |a| format!(" at {a}"));
        let _ = writeln!(s, "{level}: [{:?}]{at}: {}", p.check, p.message);
    }
    let verdict = if r.is_healthy() {
        "ok"
    } else {
        "problems found"
    };
    let _ = writeln!(
        s,
        "{}: {verdict}: {} errors, {} warnings ({} records, {} chunks, {} messages, {} bytes)",
        r.path.display(),
        r.error_count,
        r.warning_count,
        r.records,
        r.chunks,
        r.messages,
        r.file_size_bytes
    );
    let c = r.crcs;
    if c.chunks_without_crc > 0 {
        let _ = writeln!(
            s,
            "note: {} of its {} chunks save no CRC (as rosbag2's writer leaves them): damage inside them is \
             found only where it breaks a record; --decode also checks every message against its schema",
            c.chunks_without_crc,
            c.chunks_with_crc + c.chunks_without_crc
        );
    }
    if c.data_section_crc == Some(false) {
        let _ = writeln!(
            s,
            "note: the data end record saves no data section CRC: the records outside chunks (schemas, \
             channels, metadata) are covered by none"
        );
    }
    s
}

/// `recover`, as text.
#[must_use]
pub fn recover_text(r: &RecoverReport) -> String {
    let mut s = String::new();
    for d in &r.damage {
        let resumed = d
            .resumed_at
            .map_or_else(String::new, |o| format!(", resumed at byte offset {o}"));
        let _ = writeln!(s, "damage: {:?} at {}: {}{resumed}", d.kind, d.at, d.detail);
    }
    let k = &r.kept;
    let _ = writeln!(
        s,
        "kept: {} messages ({} from a truncated chunk), {} schemas, {} channels, {} attachments, {} metadata → {} (verified)",
        k.messages,
        r.messages_from_truncated_chunks,
        k.schemas,
        k.channels,
        k.attachments,
        k.metadata,
        r.config.output.display()
    );
    for span in &r.damaged_spans {
        let _ = writeln!(
            s,
            "damaged bytes {}..{} ({:?}): {} messages dropped, {} kept",
            span.start, span.end, span.kind, span.messages_dropped, span.messages_kept
        );
    }
    let d = &r.dropped;
    if d.any() {
        let _ = writeln!(
            s,
            "dropped: {} chunks, {} messages ({} without channel, {} listed by the statistics but never seen), {} schemas, {} channels, {} records, {} bytes skipped{}",
            d.chunks,
            d.messages,
            d.messages_without_channel,
            d.messages_unaccounted,
            d.schemas,
            d.channels,
            d.records,
            d.bytes_skipped,
            if d.truncated { ", file truncated" } else { "" }
        );
    } else {
        let _ = writeln!(s, "dropped: nothing");
    }
    if let Some(n) = r.input_statistics_messages {
        let _ = writeln!(s, "the input's statistics list {n} messages");
    }
    s
}
