//! Convert, one large input file on several threads: an indexed MCAP file cut by `--episode-seconds` → time
//! ranges of whole pieces, each a run of its chunks joined and written like a file of its own (a temporary
//! Parquet file, one row group per episode or several); together they are what the serial pass writes, row for row.
//!
//! How a range's join equals the serial join. A range starts reading a few chunks before its seam (a warm-up
//! of at least the tolerance and the largest horizon), its join primed with what the start of the file says
//! (fps, episode uid, seed, the grid's origin: [`Prime`]). The seam is one message, the first at or after a
//! time in the gap before a piece, in chunks from the range's first: the range before processes it and stops,
//! this range processes it, drops what it joined so far and starts counting. After all ranges ran, every seam
//! is checked: both joins must have the same [`JoinState`] at the same message (a join is a function of its
//! state and its input, so the rows after the seam are the serial join's), and no piece may have rows on both
//! sides. A check that fails, damage, or any error gives `None`, and the caller converts the file serially:
//! errors and damage are reported exactly as there.

use std::cell::Cell;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::chunks::{FileIndex, read_chunks, read_index};
use super::config::ConvertConfig;
use super::decode::ImageData;
use super::error::ConvertError;
use super::ingest::{Msg, Prime, ReadEnd, RowReader};
use super::join::{JoinState, join_config};
use super::roles::{Role, Streams, wanted_topics};
use super::source::{Flow, SourceEnd, SourceRecord, read_mcap};
use super::worker::{FileOutput, FileWriter};

/// Ranges per thread of the pool: more than one so that a slow range does not leave a thread idle.
const RANGES_PER_THREAD: usize = 2;
/// Grid periods of warm-up beyond the tolerance and the largest horizon.
const WARM_UP_PERIODS: u64 = 3;

/// Where one range ends and the next begins: the first message with log time ≥ `t_ns` in the chunks from
/// `first_chunk` on (the next range's first chunk).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Seam {
    t_ns: u64,
    first_chunk: usize,
}

/// A message's place in the file: chunk number, and messages before it in that chunk.
type Position = (usize, u64);

/// What a join looked like just after the seam message.
type SeamState = (Position, Option<JoinState<ImageData>>);

struct RangeOutput {
    output: FileOutput,
    start: Option<SeamState>,
    end: Option<SeamState>,
}

/// Converts `path` as time ranges on the current pool into temporary files named after `temp_stem`; `None`
/// when the file cannot be cut (no `--episode-seconds`, numeric topics, not indexed, one piece) or a range
/// failed its checks: then nothing of it is left behind and the caller converts the file serially.
pub(crate) fn convert_in_ranges(
    cfg: &ConvertConfig,
    path: &Path,
    temp_stem: &Path,
    on_rows: &(dyn Fn(u64) + Sync),
) -> Option<FileOutput> {
    // Numeric topics take their element names from the file's first message of the topic: not cut. Nor is a
    // bag of several files, a join on header stamps (values re-ordered across any seam), or a TF pose topic
    // (a static transform from the start of the file holds for every range).
    if cfg.episode_seconds.is_none()
        || !cfg.topics.numeric.is_empty()
        || path.is_dir()
        || cfg.time_source != super::topics::TimeSource::LogTime
        || super::rosdecode::static_sibling(&cfg.topics.pose).is_some()
        || super::rosdecode::is_tf_static(&cfg.topics.pose)
    {
        return None;
    }
    let index = read_index(path).ok()??;
    let streams = Streams::new(cfg);
    let wanted = wanted_topics(cfg, &streams);
    let prime = first_frame(cfg, path, &streams, &wanted)?;
    let seams = plan(cfg, &index, &prime, rayon::current_num_threads());
    if seams.is_empty() {
        return None;
    }
    let bytes_in = fs_err::metadata(path).ok()?.len();
    let temps: Vec<PathBuf> = (0..=seams.len())
        .map(|r| {
            let mut name = temp_stem.as_os_str().to_owned();
            name.push(format!("-range{r:03}.parquet"));
            PathBuf::from(name)
        })
        .collect();
    let ranges: Vec<Option<RangeOutput>> = temps
        .par_iter()
        .with_max_len(1)
        .enumerate()
        .map(|(r, temp)| {
            let range = Range {
                cfg,
                path,
                index: &index,
                prime: &prime,
                streams: &streams,
                wanted: &wanted,
                start: r.checked_sub(1).map(|i| seams[i]),
                end: seams.get(r).copied(),
            };
            match range.run(temp, on_rows) {
                Ok(out) => out,
                Err(error) => {
                    tracing::debug!(range = r, %error, "range failed: converting serially");
                    None
                }
            }
        })
        .collect();
    let merged = ranges
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .and_then(|ranges| merge(path, ranges, bytes_in));
    if let Some(out) = &merged {
        tracing::debug!(path = %path.display(), ranges = temps.len(), episodes = out.episodes.len(), "converted as time ranges");
    } else {
        for t in &temps {
            let _ = std::fs::remove_file(t);
        }
    }
    merged
}

/// The start values and grid origin of the serial join: the file read from its start up to its first camera
/// frame.
fn first_frame(
    cfg: &ConvertConfig,
    path: &Path,
    streams: &Streams,
    wanted: &[(&str, Role, &'static str)],
) -> Option<Prime> {
    let mut reader = RowReader::new(cfg, path, streams, wanted, None);
    let mut start = None;
    let end = read_mcap(path, None, |rec| {
        reader.record(rec, &mut |m| {
            if let Msg::Start {
                fps,
                uid_base,
                seed,
                drawn,
            } = m
            {
                start = Some((fps, uid_base, seed, drawn));
            }
            Ok(())
        })?;
        let origin = reader.joiner().and_then(super::join::Joiner::origin);
        Ok(if origin.is_some() {
            Flow::Stop
        } else {
            Flow::Continue
        })
    })
    .ok()?;
    if !matches!(end, SourceEnd::Stopped) {
        return None;
    }
    let t0_ns = reader.joiner()?.origin()?;
    let (fps, uid_base, seed, drawn) = start?;
    Some(Prime {
        fps,
        uid_base,
        seed,
        drawn,
        t0_ns,
    })
}

/// Seams in the gaps before evenly spaced pieces, `RANGES_PER_THREAD` ranges per thread at most.
fn plan(cfg: &ConvertConfig, index: &FileIndex, prime: &Prime, threads: usize) -> Vec<Seam> {
    let join = join_config(cfg, prime.fps);
    let Some(len) = join.piece_frames.filter(|&l| l > 0) else {
        return Vec::new();
    };
    let period = join.period_ns.max(1);
    let max_h = join.gap_frames;
    let cycle = len + max_h;
    let last_ns = index.chunks.iter().map(|c| c.end_ns).max().unwrap_or(0);
    let slots = (last_ns.saturating_sub(prime.t0_ns) + period / 2) / period + 1;
    let pieces = slots.div_ceil(cycle);
    let ranges = (threads * RANGES_PER_THREAD) as u64;
    let ranges = ranges.min(pieces);
    if threads < 2 || ranges < 2 {
        return Vec::new();
    }
    let warm_up_ns = join.tolerance_ns + (max_h + WARM_UP_PERIODS) * period;
    let mut seams: Vec<Seam> = Vec::new();
    for r in 1..ranges {
        // Just after the seam the serial join has resolved the frames up to slot `b + max_h / 2`: the last
        // row of the piece before (slot b − max_h − 1, its targets up to b − 1) is out, the first row of
        // piece p (slot b, its targets up to b + max_h) is not.
        let b = r * pieces / ranges * cycle;
        let t_ns = prime.t0_ns + (b + max_h / 2) * period + period / 2;
        let from = t_ns.saturating_sub(warm_up_ns);
        let first_chunk = index
            .chunks
            .iter()
            .rposition(|c| c.start_ns <= from)
            .unwrap_or(0);
        if seams.last().is_some_and(|s| s.first_chunk > first_chunk) {
            continue;
        }
        seams.push(Seam { t_ns, first_chunk });
    }
    seams
}

struct Range<'a> {
    cfg: &'a ConvertConfig,
    path: &'a Path,
    index: &'a FileIndex,
    prime: &'a Prime,
    streams: &'a Streams,
    wanted: &'a [(&'a str, Role, &'static str)],
    start: Option<Seam>,
    end: Option<Seam>,
}

impl Range<'_> {
    /// Reads and writes the range into `temp`; `None` when it met damage or did not reach its seams.
    fn run(
        &self,
        temp: &Path,
        on_rows: &(dyn Fn(u64) + Sync),
    ) -> Result<Option<RangeOutput>, ConvertError> {
        let mut reader = RowReader::new(
            self.cfg,
            self.path,
            self.streams,
            self.wanted,
            Some(self.prime.clone()),
        );
        let mut writer = FileWriter::new(self.cfg, self.path, self.streams, temp);
        // Rows joined before the start seam are the range before's.
        let warm = Cell::new(self.start.is_some());
        let mut emit = |m: Msg| match m {
            Msg::Rows(_) if warm.get() => Ok(()),
            m => writer.take(m, on_rows),
        };
        let chunk = Cell::new(0usize);
        let in_chunk = Cell::new(0u64);
        let mut start_state: Option<SeamState> = None;
        let mut end_state: Option<SeamState> = None;
        let first = self.start.map_or(0, |s| s.first_chunk);
        let at_seam = |seam: Option<Seam>, t: u64| {
            seam.is_some_and(|s| chunk.get() >= s.first_chunk && t >= s.t_ns)
        };
        let end = read_chunks(
            self.path,
            self.index,
            first..self.index.chunks.len(),
            &mut |n| {
                chunk.set(n);
                in_chunk.set(0);
            },
            &mut |rec: SourceRecord<'_>| {
                let time = match rec {
                    SourceRecord::Message { log_time_ns, .. } => Some(log_time_ns),
                    _ => None,
                };
                reader.record(rec, &mut emit)?;
                let Some(t) = time else {
                    return Ok(Flow::Continue);
                };
                let position = (chunk.get(), in_chunk.get());
                in_chunk.set(position.1 + 1);
                if start_state.is_none() && warm.get() && at_seam(self.start, t) {
                    reader.flush(&mut emit)?;
                    start_state = Some((position, reader.joiner().map(super::join::Joiner::state)));
                    if let Some(j) = reader.joiner_mut() {
                        j.restart_counting();
                    }
                    warm.set(false);
                } else if !warm.get() && at_seam(self.end, t) {
                    reader.flush(&mut emit)?;
                    end_state = Some((position, reader.joiner().map(super::join::Joiner::state)));
                    return Ok(Flow::Stop);
                }
                Ok(Flow::Continue)
            },
        )?;
        let read: ReadEnd = match end {
            SourceEnd::Stopped => reader.stop_at_seam(&mut emit)?,
            SourceEnd::Complete if self.end.is_none() => reader.finish(end, &mut emit)?,
            // Damage, or the end of the file before the seam.
            SourceEnd::Damaged { .. } | SourceEnd::Complete => return Ok(None),
        };
        if self.start.is_some() && start_state.is_none() {
            return Ok(None);
        }
        Ok(Some(RangeOutput {
            output: writer.finish(read, 0)?,
            start: start_state,
            end: end_state,
        }))
    }
}

/// The ranges as one file's output, when every seam holds (see the module doc).
fn merge(path: &Path, ranges: Vec<RangeOutput>, bytes_in: u64) -> Option<FileOutput> {
    for pair in ranges.windows(2) {
        let (Some(end), Some(start)) = (&pair[0].end, &pair[1].start) else {
            return None;
        };
        if end != start || end.1.is_none() {
            tracing::debug!(path = %path.display(), "a seam did not hold: converting serially");
            return None;
        }
    }
    let pieces: Vec<u64> = ranges
        .iter()
        .flat_map(|r| r.output.episodes.iter().map(|e| e.piece))
        .collect();
    if pieces.windows(2).any(|w| w[0] >= w[1]) {
        tracing::debug!(path = %path.display(), "a piece lies across a seam: converting serially");
        return None;
    }
    let mut outputs = ranges.into_iter().map(|r| r.output);
    let mut out = outputs.next()?;
    out.bytes_in = bytes_in;
    for o in outputs {
        if o.fps != out.fps || o.layout.is_some() && out.layout.is_some() && o.layout != out.layout
        {
            return None;
        }
        if out.layout.is_none() {
            out.layout = o.layout;
        }
        out.episodes.extend(o.episodes);
        out.counts.add(&o.counts);
        out.train_sketches.merge(&o.train_sketches);
        for (topic, n) in o.no_state_by_topic {
            *out.no_state_by_topic.entry(topic).or_default() += n;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicBool;

    use arrow_array::RecordBatch;

    use super::*;
    use crate::convert::topics::TopicMap;
    use crate::convert::worker::convert_file;
    use crate::layout::Profile;
    use crate::sim::farm::{GenerateConfig, Shard, episode_file_name, generate};

    /// One of our episodes, 16×16 px, in chunks of `chunk_bytes` (uncompressed).
    fn episode(dir: &Path, frames: u64, chunk_bytes: u64) -> PathBuf {
        let mut g = GenerateConfig {
            episodes: 1,
            frames_per_episode: frames,
            ..GenerateConfig::default()
        };
        g.sim.camera.width_px = 16;
        g.sim.camera.height_px = 16;
        g.mcap.chunk_size_bytes = chunk_bytes;
        generate(&g, Shard::default(), dir, &|_| {}, &AtomicBool::new(false)).unwrap();
        dir.join(episode_file_name(0))
    }

    fn config(input: &Path, episode_seconds: Option<f64>, horizons: Vec<u32>) -> ConvertConfig {
        ConvertConfig {
            inputs: vec![input.to_owned()],
            out: PathBuf::from("unused"),
            profile: Profile::Lerobot,
            topics: TopicMap::snakefarm(),
            fps: None,
            time_source: crate::convert::topics::TimeSource::LogTime,
            tolerance_ms: None,
            horizons,
            episode_seconds,
            validation_fraction: 0.1,
            max_file_bytes: 1 << 30,
            task: String::new(),
            zstd_level: 1,
            image_zstd_level: None,
            frame_provenance: false,
            row_group_bytes: None,
            mapping: None,
        }
    }

    /// Every episode's rows, read back from its temporary file.
    fn rows(out: &FileOutput) -> Vec<(String, u64, Vec<RecordBatch>)> {
        out.episodes
            .iter()
            .map(|e| {
                let file = std::fs::File::open(&e.file).unwrap();
                let batches = e
                    .row_groups
                    .clone()
                    .flat_map(|g| {
                        crate::convert::assemble::read_row_group(&e.file, &file, g).unwrap()
                    })
                    .collect();
                (e.uid.clone(), e.piece, batches)
            })
            .collect()
    }

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    }

    #[test]
    fn ranges_give_the_rows_and_counts_of_the_serial_pass() {
        let dir = tempfile::tempdir().unwrap();
        let input = episode(dir.path(), 900, 16 * 1024);
        assert!(read_index(&input).unwrap().unwrap().chunks.len() > 8);
        for (seconds, horizons) in [(3.0, vec![]), (2.0, vec![2, 7]), (4.5, vec![1])] {
            let cfg = config(&input, Some(seconds), horizons.clone());
            let serial = convert_file(
                &cfg,
                &input,
                &dir.path().join("serial.parquet"),
                false,
                &|_| {},
            )
            .unwrap();
            for threads in [2, 3] {
                let ranged = pool(threads)
                    .install(|| convert_in_ranges(&cfg, &input, &dir.path().join("r"), &|_| {}))
                    .unwrap_or_else(|| {
                        panic!("{seconds} s {horizons:?} on {threads} threads: not cut")
                    });
                let files: std::collections::BTreeSet<_> =
                    ranged.episodes.iter().map(|e| e.file.clone()).collect();
                assert!(files.len() > 2, "{files:?}");
                assert_eq!(ranged.counts, serial.counts, "{seconds} s {horizons:?}");
                assert_eq!(ranged.no_state_by_topic, serial.no_state_by_topic);
                assert_eq!((ranged.fps, &ranged.layout), (serial.fps, &serial.layout));
                assert_eq!(ranged.bytes_in, std::fs::metadata(&input).unwrap().len());
                assert_eq!(rows(&ranged), rows(&serial), "{seconds} s {horizons:?}");
            }
        }
    }

    #[test]
    fn a_file_that_cannot_be_cut_is_left_to_the_serial_pass() {
        let dir = tempfile::tempdir().unwrap();
        let input = episode(dir.path(), 300, 16 * 1024);
        let two = pool(2);
        // One piece (no --episode-seconds), or a single thread: nothing to cut.
        let whole = config(&input, None, vec![]);
        assert!(
            two.install(|| convert_in_ranges(&whole, &input, &dir.path().join("a"), &|_| {}))
                .is_none()
        );
        let cut = config(&input, Some(2.0), vec![]);
        assert!(
            pool(1)
                .install(|| convert_in_ranges(&cut, &input, &dir.path().join("b"), &|_| {}))
                .is_none()
        );
        // Not indexed: the file cut before its summary.
        let bytes = std::fs::read(&input).unwrap();
        let truncated = dir.path().join("cut.mcap");
        std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
        assert!(read_index(&truncated).unwrap().is_none());
        let cfg = config(&truncated, Some(2.0), vec![]);
        assert!(
            two.install(|| convert_in_ranges(&cfg, &truncated, &dir.path().join("c"), &|_| {}))
                .is_none()
        );
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            3,
            "temporary files left"
        );
    }

    #[test]
    fn a_seam_without_warm_up_does_not_hold() {
        let dir = tempfile::tempdir().unwrap();
        let input = episode(dir.path(), 600, 16 * 1024);
        let cfg = config(&input, Some(3.0), vec![3]);
        let streams = Streams::new(&cfg);
        let wanted = wanted_topics(&cfg, &streams);
        let index = read_index(&input).unwrap().unwrap();
        let prime = first_frame(&cfg, &input, &streams, &wanted).unwrap();
        let planned = plan(&cfg, &index, &prime, 2);
        assert_eq!(planned.len(), 3, "{planned:?}");
        // A seam at the first message of a chunk that the second range starts reading at: its join has seen
        // nothing before the seam.
        let seam = planned[1];
        let k = index
            .chunks
            .iter()
            .position(|c| c.end_ns >= seam.t_ns)
            .unwrap();
        let late = Seam {
            t_ns: index.chunks[k].start_ns,
            first_chunk: k,
        };
        let run = |start: Option<Seam>, end: Option<Seam>, name: &str| {
            Range {
                cfg: &cfg,
                path: &input,
                index: &index,
                prime: &prime,
                streams: &streams,
                wanted: &wanted,
                start,
                end,
            }
            .run(&dir.path().join(name), &|_| {})
            .unwrap()
            .unwrap()
        };
        let good = vec![run(None, Some(seam), "a"), run(Some(seam), None, "b")];
        assert!(merge(&input, good, 0).is_some());
        let bad = vec![run(None, Some(late), "c"), run(Some(late), None, "d")];
        assert!(merge(&input, bad, 0).is_none());
    }
}
