//! Convert, stage 4 (one rayon task per input file): MCAP → joined rows → one temporary Parquet file with one
//! row group per episode (piece; several when it passes the config's row group bytes), images as PNG
//! (RawImage frames encoded in parallel), plus per-episode stats.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::BinaryBuilder;
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{Field, Schema};
use image::ImageEncoder as _;
use parquet::arrow::ArrowWriter;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{ConvertConfig, DEFAULT_FPS};
use super::decode::ImageData;
use super::error::{ConvertError, FileOp, arrow_err, file_err, pq_err};
use super::ingest::{Msg, ReadEnd, read_rows};
use super::join::JoinedFrame;
use super::quantile::{EpisodeQuantiles, FloatSketches};
use super::roles::{Streams, wanted_topics};
use super::split::provisional_split;
use super::stats::{Moments, Rgb8Histogram, rgb8_histogram};
use super::timing::{Stage, Timer};
use crate::layout::Split;
use crate::layout::columns::{self as cols, FrameLayout, timestamp_s};
use crate::layout::manifest::{Damage, JoinCounts};
use crate::layout::parquet::frame_writer_properties;
use crate::layout::png::png_dimensions;
use crate::layout::stats::IMAGE_STATS_EVERY;

/// Rows per Arrow batch handed to the Parquet writer (and per parallel PNG encode).
const BATCH_ROWS: usize = 256;
/// Image bytes per batch, at most about: frames larger than 64 kB (a 320×240 rgb8 frame is 230 kB) are
/// written in batches of fewer rows, so that a batch's pixels (and their PNG, Arrow and stats copies) stay a
/// few tens of megabytes. Batch boundaries decide Parquet page boundaries: smaller frames (our 128×128
/// episodes, 49 kB, 12.6 MB a batch) keep their 256-row batches and so their bytes.
pub(crate) const BATCH_IMAGE_BYTES: usize = 16 << 20;
/// One episode written to a temporary file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct EpisodePart {
    pub uid: String,
    /// The piece of the recording (0 without `--episode-seconds`).
    pub piece: u64,
    /// The temporary Parquet file that holds it.
    pub file: PathBuf,
    pub seed: Option<u64>,
    /// The values `generate` drew for it.
    pub drawn: super::ingest::Drawn,
    pub source: String,
    pub rows: u64,
    /// Its row groups in the temporary file, consecutive (one unless it passed the row group bytes).
    pub row_groups: std::ops::Range<usize>,
    pub stats: Moments,
    /// The quantiles of its float columns.
    pub quantiles: EpisodeQuantiles,
    /// Its task from the recording (a mapping's `task_topic`); `None`: the conversion's `task`.
    pub task: Option<String>,
}

/// What one input file became.
#[derive(Debug)]
pub(crate) struct FileOutput {
    pub path: PathBuf,
    pub fps: u32,
    pub layout: Option<FrameLayout>,
    pub episodes: Vec<EpisodePart>,
    pub counts: JoinCounts,
    /// Per state topic: the dropped (`no_state`) frames at which it had no value in tolerance.
    pub no_state_by_topic: std::collections::BTreeMap<String, u64>,
    pub damage: Option<Damage>,
    pub bytes_in: u64,
    /// The float summaries (for the quantiles of `stats.json`) of the episodes whose uid hashes into train
    /// ([`super::split::provisional_split`]): the train split's own unless the split assignment had to move
    /// an episode over.
    pub train_sketches: FloatSketches,
}

struct Episode {
    piece: u64,
    rows: Vec<JoinedFrame<ImageData>>,
    /// Its first row group in the temporary file.
    first_row_group: usize,
    /// Image bytes of `rows`.
    row_bytes: usize,
    written: u64,
    stats: Moments,
    /// The summaries of its floats, for its quantiles (and the train split's: merged into
    /// [`Output::train_sketches`] when it ends, if `train`).
    sketches: FloatSketches,
    /// Whether its uid hashes into train.
    train: bool,
}

struct Output {
    temp: PathBuf,
    writer: Option<ArrowWriter<std::io::BufWriter<fs_err::File>>>,
    layout: Option<FrameLayout>,
    schema: Option<Arc<Schema>>,
    /// Row groups closed so far.
    row_groups: usize,
    train_sketches: FloatSketches,
}

impl Output {
    /// Closes the open row group if it holds rows (and, with `at_least`, only once its column data reached
    /// that many bytes).
    fn close_row_group(&mut self, at_least: Option<u64>) -> Result<(), ConvertError> {
        let Some(w) = self.writer.as_mut() else {
            return Ok(());
        };
        if w.in_progress_rows() == 0 || at_least.is_some_and(|b| (w.in_progress_size() as u64) < b)
        {
            return Ok(());
        }
        let _t = Timer::start(Stage::Parquet);
        w.flush().map_err(pq_err(&self.temp))?;
        self.row_groups += 1;
        Ok(())
    }
}

/// Converts one input file into `temp` (a Parquet file with one row group per episode, or several for one
/// above the row group bytes).
///
/// With `pipelined` (the caller's choice when threads would otherwise idle: fewer input files than threads),
/// reading (chunk decompression, protobuf decode, join) runs on its own thread, a bounded channel of row
/// batches ahead of the writing side (PNG work, Arrow batches, Parquet encoding); else both run inline. The
/// rows, and so the bytes, are the same either way.
pub(crate) fn convert_file(
    cfg: &ConvertConfig,
    path: &Path,
    temp: &Path,
    pipelined: bool,
    on_rows: &(dyn Fn(u64) + Sync),
) -> Result<FileOutput, ConvertError> {
    let bytes_in = super::ingest::input_bytes(path)?;
    let streams = Streams::new(cfg);
    let mut writer = FileWriter::new(cfg, path, &streams, temp);
    let wanted = wanted_topics(cfg, &streams);
    let read = if pipelined {
        // The reading thread decompresses chunks on the pool (`pool`), ahead of its join; this thread writes.
        rayon::scope(|pool| {
            std::thread::scope(|scope| {
                let (tx, rx) = std::sync::mpsc::sync_channel::<Msg>(ROW_BATCHES_IN_FLIGHT);
                let reader = scope.spawn(|| {
                    let tx = tx;
                    read_rows(cfg, path, Some(pool), &streams, &wanted, &mut |m| {
                        tx.send(m).map_err(|_| ConvertError::Empty(0))
                    })
                });
                let written = rx.iter().try_for_each(|m| writer.take(m, on_rows));
                drop(rx);
                let read = reader.join().expect("invariant: the reader does not panic");
                // A writing error stops the reader (its channel closes): report the writing error.
                written.and(read)
            })
        })?
    } else {
        read_rows(cfg, path, None, &streams, &wanted, &mut |m| {
            writer.take(m, on_rows)
        })?
    };
    writer.finish(read, bytes_in)
}

/// The writing side of one input file, or of one part of it, into one temporary Parquet file: [`Msg`]s in,
/// one row group per episode (or several, each closed at the row group bytes) out.
pub(crate) struct FileWriter<'a> {
    ctx: Ctx<'a>,
    sink: Sink,
}

impl<'a> FileWriter<'a> {
    #[must_use]
    pub fn new(
        cfg: &'a ConvertConfig,
        path: &'a Path,
        streams: &'a Streams,
        temp: &Path,
    ) -> FileWriter<'a> {
        let source_name = path
            .file_name()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        FileWriter {
            ctx: Ctx {
                cfg,
                path,
                streams,
                uid_base: String::new(),
                seed: None,
                drawn: super::ingest::Drawn::new(),
                source: source_name,
                stream_names: vec![None; streams.count],
            },
            sink: Sink {
                fps: cfg.fps.unwrap_or(DEFAULT_FPS),
                episode: None,
                episodes: Vec::new(),
                out: Output {
                    temp: temp.to_owned(),
                    writer: None,
                    layout: None,
                    schema: None,
                    row_groups: 0,
                    train_sketches: FloatSketches::default(),
                },
            },
        }
    }

    /// One message of the reading side.
    pub fn take(&mut self, m: Msg, on_rows: &(dyn Fn(u64) + Sync)) -> Result<(), ConvertError> {
        self.sink.take(&mut self.ctx, m, on_rows)
    }

    /// Writes the last episode and closes the file. `bytes_in`: the input's size, for the report.
    pub fn finish(mut self, read: ReadEnd, bytes_in: u64) -> Result<FileOutput, ConvertError> {
        let sink = &mut self.sink;
        if let Some(ep) = sink.episode.take() {
            self.ctx
                .finish_episode(ep, &mut sink.episodes, &mut sink.out, sink.fps)?;
        }
        if let Some(mut w) = sink.out.writer.take() {
            let _t = Timer::start(Stage::Parquet);
            w.finish().map_err(pq_err(&sink.out.temp))?;
        }
        Ok(FileOutput {
            path: self.ctx.path.to_owned(),
            fps: read.fps,
            layout: sink.out.layout.take(),
            episodes: std::mem::take(&mut sink.episodes),
            counts: read.counts,
            no_state_by_topic: read.no_state_by_topic,
            damage: read.damage,
            bytes_in,
            train_sketches: std::mem::take(&mut sink.out.train_sketches),
        })
    }
}

/// Row batches the reading side may be ahead of the writing side.
const ROW_BATCHES_IN_FLIGHT: usize = 4;

/// The writing side of one input file.
struct Sink {
    fps: u32,
    episode: Option<Episode>,
    episodes: Vec<EpisodePart>,
    out: Output,
}

impl Sink {
    fn take(
        &mut self,
        ctx: &mut Ctx<'_>,
        m: Msg,
        on_rows: &(dyn Fn(u64) + Sync),
    ) -> Result<(), ConvertError> {
        match m {
            Msg::Start {
                fps,
                uid_base,
                seed,
                drawn,
            } => {
                self.fps = fps;
                ctx.uid_base = uid_base;
                ctx.seed = seed;
                ctx.drawn = drawn;
            }
            Msg::StreamNames { stream, names } => {
                ctx.stream_names[stream] = Some(names);
            }
            Msg::Rows(rows) => {
                for row in rows {
                    ctx.accept(
                        &mut self.episode,
                        &mut self.episodes,
                        &mut self.out,
                        self.fps,
                        row,
                        on_rows,
                    )?;
                }
            }
        }
        Ok(())
    }
}

struct Ctx<'a> {
    cfg: &'a ConvertConfig,
    path: &'a Path,
    streams: &'a Streams,
    uid_base: String,
    seed: Option<u64>,
    drawn: super::ingest::Drawn,
    source: String,
    /// The element names of each state stream decoded by field name (numeric topics, a command that is not
    /// a gait command), once its first message was read.
    stream_names: Vec<Option<Vec<String>>>,
}

impl Ctx<'_> {
    fn accept(
        &self,
        episode: &mut Option<Episode>,
        episodes: &mut Vec<EpisodePart>,
        out: &mut Output,
        fps: u32,
        row: JoinedFrame<ImageData>,
        on_rows: &(dyn Fn(u64) + Sync),
    ) -> Result<(), ConvertError> {
        if episode.as_ref().is_some_and(|e| e.piece != row.piece)
            && let Some(ep) = episode.take()
        {
            self.finish_episode(ep, episodes, out, fps)?;
        }
        let ep = episode.get_or_insert_with(|| Episode {
            piece: row.piece,
            rows: Vec::new(),
            first_row_group: out.row_groups,
            row_bytes: 0,
            written: 0,
            stats: Moments::default(),
            sketches: FloatSketches::default(),
            train: provisional_split(&self.uid(row.piece), self.cfg.validation_fraction)
                == Split::Train,
        });
        ep.row_bytes +=
            row.image.len_bytes() + row.views.iter().map(ImageData::len_bytes).sum::<usize>();
        ep.rows.push(row);
        if ep.rows.len() >= BATCH_ROWS || ep.row_bytes >= BATCH_IMAGE_BYTES {
            let n = ep.rows.len() as u64;
            self.write_rows(ep, out, fps)?;
            on_rows(n);
        }
        Ok(())
    }

    fn uid(&self, piece: u64) -> String {
        if self.cfg.episode_seconds.is_some() {
            format!("{}-p{piece:04}", self.uid_base)
        } else {
            self.uid_base.clone()
        }
    }

    fn finish_episode(
        &self,
        mut ep: Episode,
        episodes: &mut Vec<EpisodePart>,
        out: &mut Output,
        fps: u32,
    ) -> Result<(), ConvertError> {
        if !ep.rows.is_empty() {
            self.write_rows(&mut ep, out, fps)?;
        }
        out.close_row_group(None)?;
        if ep.train {
            out.train_sketches.merge(&ep.sketches);
        }
        episodes.push(EpisodePart {
            uid: self.uid(ep.piece),
            piece: ep.piece,
            file: out.temp.clone(),
            seed: self.seed,
            drawn: self.drawn.clone(),
            source: self.source.clone(),
            rows: ep.written,
            row_groups: ep.first_row_group..out.row_groups,
            stats: ep.stats,
            quantiles: EpisodeQuantiles::of(&ep.sketches),
            task: None,
        });
        Ok(())
    }

    /// Which image of a row each image column holds, in column order: the gridded frame (`None`) or view `k`.
    fn image_sources(&self) -> Vec<Option<usize>> {
        let topics = &self.cfg.topics;
        if topics.cameras.is_empty() {
            return vec![None];
        }
        let mut next_view = 0;
        topics
            .cameras
            .iter()
            .map(|c| {
                (c.topic != topics.image).then(|| {
                    next_view += 1;
                    next_view - 1
                })
            })
            .collect()
    }

    /// The layout of a row whose images (in column order) have the sizes `dims` (width, height); the numeric
    /// columns only `with_numeric` (their length is fixed by the decoder).
    fn layout_of(
        &self,
        row: &JoinedFrame<ImageData>,
        dims: &[(u32, u32)],
        with_numeric: bool,
    ) -> FrameLayout {
        let s = self.streams;
        let numeric = if with_numeric {
            self.cfg
                .topics
                .numeric
                .iter()
                .zip(&s.numeric)
                .map(|(topic, &i)| cols::NumericColumn {
                    column: cols::numeric_column(topic),
                    names: self.stream_names[i]
                        .clone()
                        .expect("invariant: a row with a numeric value comes after its names"),
                })
                .collect()
        } else {
            Vec::new()
        };
        let action_names = match s.command {
            Some(i) if with_numeric => self.stream_names[i].clone().unwrap_or_default(),
            _ => Vec::new(),
        };
        let sources = self.image_sources();
        let image_dims = sources
            .iter()
            .position(Option::is_none)
            .map_or((0, 0), |i| dims[i]);
        let cameras = self
            .cfg
            .topics
            .cameras
            .iter()
            .zip(dims)
            .map(|(c, d)| cols::ImageColumn {
                column: cols::camera_column(&c.name),
                height_px: d.1,
                width_px: d.0,
            })
            .collect();
        FrameLayout {
            image_height_px: image_dims.1,
            image_width_px: image_dims.0,
            joint_count: s.joints.map(|i| row.states[i].len()),
            link_count: s.links.map(|i| row.states[i].len() / 3),
            action_len: s.command.map(|i| row.states[i].len()),
            action_names,
            horizons: self.cfg.horizons.clone(),
            numeric,
            frame_provenance: self.cfg.writes_frame_provenance(),
            mapped: None,
            cameras,
        }
    }

    fn write_rows(&self, ep: &mut Episode, out: &mut Output, fps: u32) -> Result<(), ConvertError> {
        let mut rows = std::mem::take(&mut ep.rows);
        ep.row_bytes = 0;
        let path = self.path;
        // PNG bytes + dimensions + (sampled) pixels for stats of every image column, in parallel.
        let sources = self.image_sources();
        let encoded: Vec<Vec<Encoded>> = rows
            .par_iter_mut()
            .map(|r| {
                let _t = Timer::start(Stage::Png);
                let sampled = r.frame_in_piece % IMAGE_STATS_EVERY == 0;
                let t = r.time_ns;
                sources
                    .iter()
                    .map(|s| {
                        let img = match s {
                            None => &mut r.image,
                            Some(k) => &mut r.views[*k],
                        };
                        to_png(path, t, img, sampled)
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<_, _>>()?;
        let batch_timer = Timer::start(Stage::Batch);
        let dims_of = |e: &[Encoded]| e.iter().map(|x| x.1).collect::<Vec<_>>();
        if out.layout.is_none() {
            let layout = self.layout_of(&rows[0], &dims_of(&encoded[0]), true);
            out.schema = Some(Arc::new(layout.arrow_schema()));
            out.layout = Some(layout);
        }
        let layout = out.layout.as_ref().expect("invariant: set above");
        let schema = out.schema.clone().expect("invariant: set with the layout");
        let plain = FrameLayout {
            numeric: Vec::new(),
            action_names: Vec::new(),
            ..layout.clone()
        };
        for (r, e) in rows.iter().zip(&encoded) {
            let l = self.layout_of(r, &dims_of(e), false);
            if l != plain {
                return Err(ConvertError::LayoutMismatch {
                    path: path.to_owned(),
                    detail: format!(
                        "frame at {} ns has {l:?}, the first frame {plain:?}",
                        r.time_ns
                    ),
                });
            }
        }
        let n = rows.len();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        let arrow_schema::DataType::Struct(image_fields) = cols::image_type() else {
            unreachable!("invariant: the image type is a struct")
        };
        for i in 0..sources.len() {
            // Sized up front: grown as it fills, the values buffer (64-byte aligned, so `realloc` copies it)
            // was copied and page-faulted again at every doubling, a fifth of a ROS camera conversion's CPU.
            let total = encoded.iter().map(|e| e[i].0.len()).sum();
            let mut builder = BinaryBuilder::with_capacity(n, total);
            for e in &encoded {
                builder.append_value(&e[i].0);
            }
            let bytes = builder.finish();
            let paths = StringArray::new_null(n);
            columns.push(Arc::new(StructArray::new(
                image_fields.clone(),
                vec![Arc::new(bytes), Arc::new(paths)],
                None,
            )));
        }
        let s = self.streams;
        let head = |r: &JoinedFrame<ImageData>| r.states[0].clone();
        let mut vector = |f: &dyn Fn(&JoinedFrame<ImageData>) -> Vec<f32>, len: usize| {
            let mut flat = Vec::with_capacity(n * len);
            for r in &rows {
                flat.extend(f(r));
            }
            columns.push(float_list(flat, len));
        };
        vector(
            &|r| {
                let mut v = head(r);
                if let Some(i) = s.joints {
                    v.extend_from_slice(&r.states[i]);
                }
                v
            },
            layout.state_len(),
        );
        vector(&head, 3);
        if let (Some(i), Some(j)) = (s.joints, layout.joint_count) {
            vector(&|r| r.states[i].clone(), j);
        }
        if let (Some(i), Some(l)) = (s.links, layout.link_count) {
            vector(&|r| r.states[i].clone(), 3 * l);
        }
        if let (Some(i), Some(k)) = (s.command, layout.action_len) {
            vector(&|r| r.states[i].clone(), k);
        }
        for (&i, n) in s.numeric.iter().zip(&layout.numeric) {
            vector(&|r| r.states[i].clone(), n.names.len());
        }
        for h in 0..layout.horizons.len() {
            vector(&|r| r.targets[h].to_vec(), 2);
        }
        let frame: Vec<i64> = rows.iter().map(|r| r.frame_in_piece as i64).collect();
        columns.push(Arc::new(Float32Array::from_iter_values(
            frame.iter().map(|&f| timestamp_s(f, fps)),
        )));
        columns.push(Arc::new(Int64Array::from(frame.clone())));
        columns.push(Arc::new(Int64Array::from(vec![0i64; n])));
        columns.push(Arc::new(Int64Array::from(frame)));
        columns.push(Arc::new(Int64Array::from(vec![0i64; n])));
        if layout.frame_provenance {
            let uid = self.uid(ep.piece);
            columns.push(Arc::new(StringArray::from_iter_values(
                std::iter::repeat_n(uid.as_str(), n),
            )));
            columns.push(Arc::new(Int64Array::from_iter_values(
                rows.iter().map(|r| r.time_ns as i64),
            )));
        }
        let batch = RecordBatch::try_new(schema.clone(), columns).map_err(arrow_err(path))?;
        let float_names: Vec<String> = layout.float_columns().into_iter().map(|c| c.0).collect();
        ep.stats.push_batch(&batch, &float_names);
        ep.sketches.push_batch(&batch, &float_names);
        let image_names: Vec<String> = layout.image_columns().into_iter().map(|c| c.0).collect();
        for e in &encoded {
            for (name, e) in image_names.iter().zip(e) {
                if let Some(hist) = &e.2 {
                    ep.stats.push_rgb8_histogram(name, hist);
                }
            }
        }
        drop(batch_timer);
        let _parquet_timer = Timer::start(Stage::Parquet);
        if out.writer.is_none() {
            let file = std::io::BufWriter::with_capacity(
                1 << 20,
                fs_err::File::create(&out.temp).map_err(file_err(FileOp::Create, &out.temp))?,
            );
            let props = frame_writer_properties(
                &image_names,
                self.cfg.page_codecs(),
                vec![(
                    cols::HUGGINGFACE_METADATA_KEY.to_owned(),
                    layout.huggingface_metadata(),
                )],
            );
            out.writer = Some(
                ArrowWriter::try_new(file, schema.clone(), Some(props))
                    .map_err(pq_err(&out.temp))?,
            );
        }
        out.writer
            .as_mut()
            .expect("invariant: opened above")
            .write(&batch)
            .map_err(pq_err(&out.temp))?;
        ep.written += n as u64;
        // A long episode goes on in a new row group: the writer holds one row group's pages in memory.
        out.close_row_group(Some(self.cfg.row_group_bytes()))
    }
}

fn float_list(flat: Vec<f32>, len: usize) -> ArrayRef {
    let item = Arc::new(Field::new("item", arrow_schema::DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(
        item,
        len as i32,
        Arc::new(Float32Array::from(flat)),
        None,
    ))
}

/// A frame's PNG bytes, (width, height) and, when sampled for the stats, the histogram of its rgb8 pixels.
type Encoded = (Vec<u8>, (u32, u32), Option<Box<Rgb8Histogram>>);

/// PNG bytes of a frame (PNG input is passed through, moved out of `img`), its (width, height), and the
/// histogram of its rgb8 pixels when `want_pixels`.
fn to_png(
    path: &Path,
    t: u64,
    img: &mut ImageData,
    want_pixels: bool,
) -> Result<Encoded, ConvertError> {
    let codec = |source| ConvertError::ImageCodec {
        path: path.to_owned(),
        log_time_ns: t,
        source,
    };
    match img {
        ImageData::Png(bytes) => {
            let px = if want_pixels {
                Some(Box::new(rgb8_histogram(
                    image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
                        .map_err(codec)?
                        .to_rgb8()
                        .as_raw(),
                )))
            } else {
                None
            };
            let dims = png_dimensions(bytes).ok_or_else(|| ConvertError::BadImage {
                path: path.to_owned(),
                log_time_ns: t,
                reason: "CompressedImage format png, but the data has no PNG signature and IHDR"
                    .into(),
            })?;
            Ok((std::mem::take(bytes), dims, px))
        }
        ImageData::Jpeg(bytes) => {
            let rgb = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
                .map_err(codec)?
                .to_rgb8();
            let dims = rgb.dimensions();
            let png = encode_png(path, t, rgb.as_raw(), dims.0, dims.1)?;
            Ok((
                png,
                dims,
                want_pixels.then(|| Box::new(rgb8_histogram(rgb.as_raw()))),
            ))
        }
        ImageData::Rgb8 {
            width_px,
            height_px,
            pixels,
        } => {
            let png = encode_png(path, t, pixels, *width_px, *height_px)?;
            Ok((
                png,
                (*width_px, *height_px),
                want_pixels.then(|| Box::new(rgb8_histogram(pixels))),
            ))
        }
    }
}

/// Encodes rgb8 pixels as PNG (lossless): fast compression (fdeflate) with the Paeth filter on every row.
/// On our 128×128 episodes that is ≈ 3× faster than the default adaptive filter (which tries all five per
/// row) for ≈ 5 % more bytes; the `png_encoder_settings` scratch test measures the alternatives.
pub(crate) fn encode_png(
    path: &Path,
    t: u64,
    rgb: &[u8],
    w: u32,
    h: u32,
) -> Result<Vec<u8>, ConvertError> {
    let mut out = Vec::with_capacity(rgb.len() / 4);
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Paeth,
    )
    .write_image(rgb, w, h, image::ExtendedColorType::Rgb8)
    .map_err(|source| ConvertError::ImageCodec {
        path: path.to_owned(),
        log_time_ns: t,
        source,
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_dimensions_come_from_the_ihdr_chunk() {
        let png = encode_png(Path::new("x"), 0, &[7u8; 5 * 3 * 3], 5, 3).unwrap();
        assert_eq!(png_dimensions(&png), Some((5, 3)));
        assert_eq!(png_dimensions(&png[..20]), None);
        assert_eq!(
            png_dimensions(b"\xff\xd8\xff not a png at all, just bytes"),
            None
        );
    }
}
