//! Convert, mapping, worker (one rayon task per recording): the recording's files in order → extracted
//! samples → [`Reorder`] → [`Resampler`] → features of each frame → [`Composer`] → [`super::write`], which
//! writes a temporary Parquet file with one row group per episode (several for one above the row group bytes),
//! as [`crate::convert::worker`] writes our episodes (PNG images, float vectors, the index columns,
//! per-episode stats and the train split's float summaries), so that `convert::assemble` and `convert::meta`
//! finish the dataset unchanged. With `pipelined` (fewer recordings than threads) the reading side (MCAP
//! read, decode, reorder, resampling) runs on its own thread, a bounded channel of rows ahead of the writing
//! side (PNG, Arrow, Parquet) on the pool's thread; else both run inline. The writing side encodes a batch's
//! PNGs on the pool while it writes the batch before. The rows, and so the bytes, are the same either way.
//!
//! Memory: the reorder window, the samples within each stream's tolerance, the derived features' look-ahead,
//! the rows in the channel, one batch of rows and one of encoded images, and the open row group's encoded pages (at most the config's
//! row group bytes, 64 MiB by default: a longer episode goes on in the next row group).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::SyncSender;

use super::extract::{FileExtractors, Got, Payload, StreamNames};
use super::plan::{FeatureKind, Plan};
use super::resample::{Composer, Event, Out, Reorder, Resampler, Row};
use super::write::{ToWriter, Writer};
use crate::convert::config::ConvertConfig;
use crate::convert::decode::ImageData;
use crate::convert::error::{ConvertError, io_err};
use crate::convert::source::{Flow, SourceEnd, SourceRecord, read_mcap};
use crate::convert::timing::{Stage, Timer};
use crate::convert::worker::FileOutput;
use crate::layout::manifest::{Damage, DamagedSpan, JoinCounts};

/// Rows per message of the channel to the writing side (pipelined).
const ROWS_PER_MESSAGE: usize = 8;
/// Messages the reading side may be ahead of the writing side (pipelined).
const MESSAGES_IN_FLIGHT: usize = 4;
/// Messages may arrive this much out of time order (header stamps, interleaved chunks) and still be used.
const REORDER_WINDOW_NS: u64 = 1_000_000_000;

/// One recording: a file, or the files of a rosbag2 directory in order.
#[derive(Debug, Clone)]
pub(crate) struct Recording {
    /// What the episodes are named after (the file, or the bag directory).
    pub path: PathBuf,
    pub files: Vec<PathBuf>,
}

impl Recording {
    /// The recordings of `inputs`: a file, or a rosbag2 bag directory's files in the order its
    /// `metadata.yaml` lists them ([`crate::convert::ingest::input_files`], as the snake converter reads them).
    pub(crate) fn of_inputs(inputs: &[PathBuf]) -> Result<Vec<Recording>, ConvertError> {
        inputs
            .iter()
            .map(|p| {
                Ok(Recording {
                    path: p.clone(),
                    files: crate::convert::ingest::input_files(p)?,
                })
            })
            .collect()
    }

    fn stem(&self) -> String {
        let p = if self.path.is_dir() {
            self.path.file_name()
        } else {
            self.path.file_stem()
        };
        p.map_or_else(
            || "recording".to_owned(),
            |s| s.to_string_lossy().into_owned(),
        )
    }
}

/// Converts one recording into `temp`; `pipelined`: the reading side on its own thread (see the module docs).
pub(crate) fn convert_recording(
    cfg: &ConvertConfig,
    plan: &Plan,
    rec: &Recording,
    temp: &Path,
    pipelined: bool,
    on_rows: &(dyn Fn(u64) + Sync),
) -> Result<FileOutput, ConvertError> {
    let mut bytes_in = 0;
    for f in &rec.files {
        bytes_in += fs_err::metadata(f).map_err(io_err(f))?.len();
    }
    let cut = plan.rules.gap_ns.is_some()
        || plan.rules.seconds_ns.is_some()
        || plan.marker_topic.is_some();
    let source = rec
        .path
        .file_name()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let writer = Writer::new(cfg, plan, temp, (rec.stem(), cut, source), on_rows);
    let (read, written) = if pipelined {
        std::thread::scope(|scope| {
            let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<ToWriter>>(MESSAGES_IN_FLIGHT);
            let reader = scope.spawn(|| {
                let sink = Sink::Channel {
                    tx,
                    pending: Vec::new(),
                    rows: 0,
                    sent_names: None,
                };
                // The sink (the channel's sender) is dropped here, which ends the writing side's loop.
                read_recording(plan, rec, sink).map(|(read, _sink)| read)
            });
            let mut writer = writer;
            let taken = rx
                .iter()
                .try_for_each(|ms| ms.into_iter().try_for_each(|m| writer.take(m)));
            drop(rx);
            let read = reader
                .join()
                .expect("invariant: the reading side does not panic");
            // A writing error stops the reader (its channel closes): report the writing error.
            let read = taken.and(read)?;
            Ok::<_, ConvertError>((read, writer.finish()?))
        })?
    } else {
        let (read, sink) = read_recording(plan, rec, Sink::Inline(Box::new(writer)))?;
        let Sink::Inline(writer) = sink else {
            unreachable!("invariant: an inline sink stays inline")
        };
        let writer = *writer;
        (read, writer.finish()?)
    };
    let Read {
        reorder,
        resampler,
        composer,
        missing,
        no_state,
        damage,
    } = read;
    let rc = resampler.counts;
    let cc = composer.counts;
    let counts = JoinCounts {
        frames_in: rc.frames,
        emitted: written.emitted,
        no_state,
        no_future: cc.no_future,
        lead_in: rc.lead_in,
        short_episodes: cc.short_episodes,
        short_frames: cc.short_rows,
        late: reorder.late,
        ..JoinCounts::default()
    };
    Ok(FileOutput {
        path: rec.path.clone(),
        fps: plan.fps,
        layout: written.layout,
        episodes: written.episodes,
        counts,
        no_state_by_topic: missing,
        damage,
        bytes_in,
        train_sketches: written.train_sketches,
    })
}

/// What the reading side ends with.
struct Read {
    reorder: Reorder<Payload>,
    resampler: Resampler<Payload>,
    composer: Composer<Arc<ImageData>>,
    missing: BTreeMap<String, u64>,
    no_state: u64,
    damage: Option<Damage>,
}

/// The reading side of a recording: its files in order → resampled rows into `sink`. Returns its counts and
/// the sink (the writer itself when inline).
fn read_recording<'a>(
    plan: &'a Plan,
    rec: &Recording,
    sink: Sink<'a>,
) -> Result<(Read, Sink<'a>), ConvertError> {
    let mut p = Pipeline {
        reorder: Reorder::new(REORDER_WINDOW_NS),
        down: Downstream {
            plan,
            resampler: Resampler::new(plan.rules.clone()),
            composer: Composer::new(plan.derived(), plan.min_rows),
            missing: BTreeMap::new(),
            no_state: 0,
            names: vec![None; plan.streams.len()],
            sink,
        },
    };
    let mut damage: Option<Damage> = None;
    let mut undecodable = 0u64;
    let mut first_undecodable = None;
    let mut topics: Vec<String> = Vec::new();
    for file in &rec.files {
        let mut ex = FileExtractors::new(plan);
        let mut got = Vec::new();
        let end = read_mcap(file, None, |r| {
            match r {
                SourceRecord::Schema {
                    id,
                    name,
                    encoding,
                    data,
                } => ex.schema(id, name, encoding, data),
                SourceRecord::Channel {
                    id,
                    schema_id,
                    topic,
                    message_encoding,
                } => ex.channel(
                    file,
                    id,
                    schema_id,
                    topic,
                    message_encoding,
                    &mut p.down.names,
                )?,
                SourceRecord::Metadata { .. } => {}
                SourceRecord::Message {
                    channel_id,
                    log_time_ns,
                    data,
                } => {
                    if !ex.wants(channel_id) {
                        return Ok(Flow::Continue);
                    }
                    got.clear();
                    let decode_timer = Timer::start(Stage::Decode);
                    let decoded = ex.message(
                        file,
                        channel_id,
                        log_time_ns,
                        data,
                        &mut p.down.names,
                        &mut got,
                    );
                    drop(decode_timer);
                    match decoded {
                        Ok(()) => {}
                        // A message that does not decode is skipped and counted, as the snake converter does.
                        Err(
                            e @ (ConvertError::MappingDecode { .. }
                            | ConvertError::DecodeRos { .. }
                            | ConvertError::Decode { .. }
                            | ConvertError::DecodeJson { .. }
                            | ConvertError::NumericShape { .. }
                            | ConvertError::MissingField { .. }
                            | ConvertError::BadImage { .. }
                            | ConvertError::ImageCodec { .. }),
                        ) => {
                            undecodable += 1;
                            first_undecodable.get_or_insert_with(|| e.to_string());
                            return Ok(Flow::Continue);
                        }
                        Err(e) => return Err(e),
                    }
                    for g in got.drain(..) {
                        let (t, e) = match g {
                            Got::Data(s, x) => (x.t_ns, Event::Data(s, x.payload)),
                            Got::Marker => (log_time_ns, Event::Marker),
                            Got::Task(text) => (log_time_ns, Event::Task(text)),
                        };
                        p.push(t, e)?;
                    }
                }
            }
            Ok(Flow::Continue)
        })?;
        topics.extend_from_slice(ex.topics());
        if let SourceEnd::Damaged { salvage } = end {
            let d = damage.get_or_insert_with(|| empty_damage(String::new()));
            if let Some(s) = salvage.spans.first()
                && d.error.is_empty()
            {
                d.offset = s.start;
                d.error.clone_from(&s.detail);
            }
            d.spans.extend(salvage.spans.iter().map(|span| DamagedSpan {
                start: span.start,
                end: span.end,
                kind: span.kind.name().to_owned(),
                detail: span.detail.clone(),
                messages_dropped: span.messages_dropped,
                messages_kept: span.messages_kept,
                lost_data: span.dropped_anything(),
            }));
            d.messages_dropped += salvage.messages_dropped;
            d.messages_unaccounted += salvage.messages_unaccounted;
        }
    }
    // Channels may come late, and a split bag's files need not each have every topic.
    super::extract::check_topics(plan, &rec.path, &topics)?;
    p.finish()?;
    if undecodable > 0 {
        let error = first_undecodable.unwrap_or_default();
        tracing::warn!(path = %rec.path.display(), messages = undecodable, "skipped messages that do not give the mapped values, the first: {error}");
        let d = damage.get_or_insert_with(|| empty_damage(error));
        d.messages_undecodable = undecodable;
    }
    let Pipeline { reorder, down } = p;
    let Downstream {
        resampler,
        composer,
        missing,
        no_state,
        mut sink,
        ..
    } = down;
    sink.flush()?;
    Ok((
        Read {
            reorder,
            resampler,
            composer,
            missing,
            no_state,
            damage,
        },
        sink,
    ))
}

/// Where the resampled rows go: the writer itself (inline), or the channel to it (pipelined).
enum Sink<'a> {
    Inline(Box<Writer<'a>>),
    Channel {
        tx: SyncSender<Vec<ToWriter>>,
        pending: Vec<ToWriter>,
        /// Rows in `pending`.
        rows: usize,
        /// The names the writing side has.
        sent_names: Option<StreamNames>,
    },
}

impl Sink<'_> {
    /// Hands on a row or an episode's end; `names`: each stream's element names so far.
    fn send(&mut self, names: &StreamNames, m: ToWriter) -> Result<(), ConvertError> {
        match self {
            Sink::Inline(w) => {
                if w.names() != names {
                    w.take(ToWriter::Names(names.clone()))?;
                }
                w.take(m)
            }
            Sink::Channel {
                pending,
                rows,
                sent_names,
                ..
            } => {
                if sent_names.as_ref() != Some(names) {
                    pending.push(ToWriter::Names(names.clone()));
                    *sent_names = Some(names.clone());
                }
                let end = matches!(m, ToWriter::End(_));
                *rows += usize::from(!end);
                pending.push(m);
                if end || *rows >= ROWS_PER_MESSAGE {
                    self.flush()?;
                }
                Ok(())
            }
        }
    }

    /// Sends what waits (pipelined).
    fn flush(&mut self) -> Result<(), ConvertError> {
        if let Sink::Channel {
            tx, pending, rows, ..
        } = self
            && !pending.is_empty()
        {
            *rows = 0;
            // A closed channel: the writing side failed, and its error is the one reported.
            tx.send(std::mem::take(pending))
                .map_err(|_| ConvertError::Empty(0))?;
        }
        Ok(())
    }
}

fn empty_damage(error: String) -> Damage {
    Damage {
        offset: 0,
        error,
        spans: Vec::new(),
        messages_dropped: 0,
        messages_unaccounted: 0,
        messages_undecodable: 0,
    }
}

struct Pipeline<'a> {
    reorder: Reorder<Payload>,
    down: Downstream<'a>,
}

impl Pipeline<'_> {
    fn push(&mut self, t: u64, e: Event<Payload>) -> Result<(), ConvertError> {
        let down = &mut self.down;
        self.reorder.push(t, e, &mut |t, e| down.event(t, e))
    }

    fn finish(&mut self) -> Result<(), ConvertError> {
        let down = &mut self.down;
        self.reorder.finish(&mut |t, e| down.event(t, e))?;
        let Downstream {
            resampler,
            composer,
            names,
            sink,
            missing,
            no_state,
            plan,
            ..
        } = &mut self.down;
        resampler.finish(&mut |o| on_out(plan, composer, (names, sink), missing, no_state, o))
    }
}

struct Downstream<'a> {
    plan: &'a Plan,
    resampler: Resampler<Payload>,
    composer: Composer<Arc<ImageData>>,
    /// Dropped frames per feature that had no value (a frame may count for several).
    missing: BTreeMap<String, u64>,
    no_state: u64,
    /// Each stream's element names, once known (the extractors fill them in).
    names: StreamNames,
    sink: Sink<'a>,
}

impl Downstream<'_> {
    fn event(&mut self, t: u64, e: Event<Payload>) -> Result<(), ConvertError> {
        let Downstream {
            resampler,
            composer,
            names,
            sink,
            missing,
            no_state,
            plan,
            ..
        } = self;
        resampler.push(t, e, &mut |o| {
            on_out(plan, composer, (names, sink), missing, no_state, o)
        })
    }
}

fn on_out(
    plan: &Plan,
    composer: &mut Composer<Arc<ImageData>>,
    (names, sink): (&StreamNames, &mut Sink<'_>),
    missing: &mut BTreeMap<String, u64>,
    no_state: &mut u64,
    o: Out<Payload>,
) -> Result<(), ConvertError> {
    match o {
        Out::Frame { k, t_ns, values } => {
            let mut images = Vec::with_capacity(plan.images.len());
            let mut vectors = Vec::with_capacity(plan.read_vectors);
            let mut lacking = Vec::new();
            for f in &plan.images {
                let FeatureKind::Image(s) = f.kind else {
                    unreachable!("invariant: image features are images")
                };
                match &values[s] {
                    Some(Payload::Image(img)) => images.push(img.clone()),
                    _ => lacking.push(f.name.as_str()),
                }
            }
            for f in &plan.vectors[..plan.read_vectors] {
                let FeatureKind::Vector(ss) = &f.kind else {
                    unreachable!("invariant: read vectors come first")
                };
                let mut v = Vec::new();
                let mut ok = true;
                for &s in ss {
                    match &values[s] {
                        Some(Payload::Vector(x)) => v.extend_from_slice(x),
                        _ => ok = false,
                    }
                }
                if ok {
                    vectors.push(v);
                } else {
                    lacking.push(f.name.as_str());
                }
            }
            if !lacking.is_empty() {
                *no_state += 1;
                for l in lacking {
                    *missing.entry(l.to_owned()).or_default() += 1;
                }
                return Ok(());
            }
            composer.push(
                Row {
                    k,
                    t_ns,
                    images,
                    vectors,
                },
                &mut |r| sink.send(names, ToWriter::Row(r)),
            )
        }
        Out::End { task } => {
            let kept = composer.end(&mut |r| sink.send(names, ToWriter::Row(r)))?;
            if kept {
                sink.send(names, ToWriter::End(task))?;
            }
            Ok(())
        }
    }
}
