//! Convert, mapping, worker (one rayon task per recording): the recording's files in order → extracted
//! samples → [`Reorder`] → [`Resampler`] → features of each frame → [`Composer`] → a temporary Parquet file
//! with one row group per episode (several for one above the row group bytes), as [`crate::convert::worker`]
//! writes our episodes (PNG images, float
//! vectors, the index columns, per-episode stats and the train split's float summaries), so that
//! `convert::assemble` and `convert::meta` finish the dataset unchanged.
//!
//! Memory: the reorder window, the samples within each stream's tolerance, the derived features' look-ahead,
//! one batch of rows, and the open row group's encoded pages (at most the config's row group bytes, 64 MiB by
//! default: a longer episode goes on in the next row group).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray,
    StructArray,
};
use arrow_schema::{Field, Schema};
use parquet::arrow::ArrowWriter;
use rayon::prelude::*;

use super::extract::{FileExtractors, Got, Payload, StreamNames};
use super::plan::{FeatureKind, Plan, StreamWhat};
use super::resample::{Composer, Event, Out, Reorder, Resampler, Row};
use crate::convert::config::ConvertConfig;
use crate::convert::decode::ImageData;
use crate::convert::error::{ConvertError, FileOp, arrow_err, file_err, io_err, pq_err};
use crate::convert::quantile::FloatSketches;
use crate::convert::source::{Flow, SourceEnd, SourceRecord, read_mcap};
use crate::convert::split::provisional_split;
use crate::convert::stats::{Moments, Rgb8Histogram, rgb8_histogram};
use crate::convert::worker::{EpisodePart, FileOutput, encode_png};
use crate::layout::Split;
use crate::layout::columns::{
    self as cols, FrameLayout, ImageColumn, MappedFeatures, NumericColumn, timestamp_s,
};
use crate::layout::manifest::{Damage, DamagedSpan, JoinCounts};
use crate::layout::parquet::frame_writer_properties;
use crate::layout::stats::IMAGE_STATS_EVERY;

/// Rows per Arrow batch (and per parallel PNG encode).
const BATCH_ROWS: usize = 128;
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

/// Converts one recording into `temp`.
pub(crate) fn convert_recording(
    cfg: &ConvertConfig,
    plan: &Plan,
    rec: &Recording,
    temp: &Path,
    on_rows: &(dyn Fn(u64) + Sync),
) -> Result<FileOutput, ConvertError> {
    let mut bytes_in = 0;
    for f in &rec.files {
        bytes_in += fs_err::metadata(f).map_err(io_err(f))?.len();
    }
    let cut = plan.rules.gap_ns.is_some()
        || plan.rules.seconds_ns.is_some()
        || plan.marker_topic.is_some();
    let mut p = Pipeline {
        reorder: Reorder::new(REORDER_WINDOW_NS),
        down: Downstream {
            plan,
            resampler: Resampler::new(plan.rules.clone()),
            composer: Composer::new(plan.derived(), plan.min_rows),
            missing: BTreeMap::new(),
            no_state: 0,
            writer: Writer {
                cfg,
                plan,
                temp: temp.to_owned(),
                names: vec![None; plan.streams.len()],
                uid_base: rec.stem(),
                numbered: cut,
                source: rec
                    .path
                    .file_name()
                    .map_or_else(String::new, |s| s.to_string_lossy().into_owned()),
                episode: 0,
                rows: Vec::new(),
                written: 0,
                stats: Moments::default(),
                train: false,
                parquet: None,
                layout: None,
                schema: None,
                row_groups: 0,
                first_row_group: 0,
                episodes: Vec::new(),
                train_sketches: FloatSketches::default(),
                emitted: 0,
                on_rows,
            },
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
                    &mut p.down.writer.names,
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
                    match ex.message(
                        file,
                        channel_id,
                        log_time_ns,
                        data,
                        &mut p.down.writer.names,
                        &mut got,
                    ) {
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
        mut writer,
        ..
    } = down;
    if let Some(w) = writer.parquet.take() {
        w.close().map_err(pq_err(&writer.temp))?;
    }
    let rc = resampler.counts;
    let cc = composer.counts;
    let counts = JoinCounts {
        frames_in: rc.frames,
        emitted: writer.emitted,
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
        layout: writer.layout.take(),
        episodes: std::mem::take(&mut writer.episodes),
        counts,
        no_state_by_topic: missing,
        damage,
        bytes_in,
        train_sketches: std::mem::take(&mut writer.train_sketches),
    })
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
            writer,
            missing,
            no_state,
            plan,
            ..
        } = &mut self.down;
        resampler.finish(&mut |o| on_out(plan, composer, writer, missing, no_state, o))
    }
}

struct Downstream<'a> {
    plan: &'a Plan,
    resampler: Resampler<Payload>,
    composer: Composer<Arc<ImageData>>,
    /// Dropped frames per feature that had no value (a frame may count for several).
    missing: BTreeMap<String, u64>,
    no_state: u64,
    writer: Writer<'a>,
}

impl Downstream<'_> {
    fn event(&mut self, t: u64, e: Event<Payload>) -> Result<(), ConvertError> {
        let Downstream {
            resampler,
            composer,
            writer,
            missing,
            no_state,
            plan,
            ..
        } = self;
        resampler.push(t, e, &mut |o| {
            on_out(plan, composer, writer, missing, no_state, o)
        })
    }
}

fn on_out(
    plan: &Plan,
    composer: &mut Composer<Arc<ImageData>>,
    writer: &mut Writer<'_>,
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
                &mut |r| writer.row(r),
            )
        }
        Out::End { task } => {
            let kept = composer.end(&mut |r| writer.row(r))?;
            if kept {
                writer.end_episode(task)?;
            }
            Ok(())
        }
    }
}

struct Writer<'a> {
    cfg: &'a ConvertConfig,
    plan: &'a Plan,
    temp: PathBuf,
    /// Each stream's element names, once known.
    names: StreamNames,
    uid_base: String,
    /// Whether a recording may give several episodes (uids then numbered).
    numbered: bool,
    source: String,
    /// Episodes of this recording kept so far.
    episode: u64,
    rows: Vec<Row<Arc<ImageData>>>,
    written: u64,
    stats: Moments,
    train: bool,
    parquet: Option<ArrowWriter<std::io::BufWriter<fs_err::File>>>,
    layout: Option<FrameLayout>,
    schema: Option<Arc<Schema>>,
    /// Row groups closed so far, and the open episode's first.
    row_groups: usize,
    first_row_group: usize,
    episodes: Vec<EpisodePart>,
    train_sketches: FloatSketches,
    emitted: u64,
    on_rows: &'a (dyn Fn(u64) + Sync),
}

impl Writer<'_> {
    fn uid(&self) -> String {
        if self.numbered {
            format!("{}-e{:04}", self.uid_base, self.episode)
        } else {
            self.uid_base.clone()
        }
    }

    fn row(&mut self, r: Row<Arc<ImageData>>) -> Result<(), ConvertError> {
        if self.rows.is_empty() && self.written == 0 {
            self.first_row_group = self.row_groups;
            self.train =
                provisional_split(&self.uid(), self.cfg.validation_fraction) == Split::Train;
        }
        self.rows.push(r);
        if self.rows.len() >= BATCH_ROWS {
            self.write_rows()?;
        }
        Ok(())
    }

    /// Closes the episode's row group; `task`: the latest text on the task topic, if any.
    fn end_episode(&mut self, task: Option<String>) -> Result<(), ConvertError> {
        if !self.rows.is_empty() {
            self.write_rows()?;
        }
        if self.written == 0 {
            return Ok(());
        }
        self.close_row_group(None)?;
        self.episodes.push(EpisodePart {
            uid: self.uid(),
            piece: self.episode,
            file: self.temp.clone(),
            seed: None,
            drawn: super::super::ingest::Drawn::new(),
            source: self.source.clone(),
            rows: self.written,
            row_groups: self.first_row_group..self.row_groups,
            stats: std::mem::take(&mut self.stats),
            task,
        });
        self.episode += 1;
        self.written = 0;
        Ok(())
    }

    /// Closes the open row group if it holds rows (and, with `at_least`, only once its column data reached
    /// that many bytes).
    fn close_row_group(&mut self, at_least: Option<u64>) -> Result<(), ConvertError> {
        let Some(w) = self.parquet.as_mut() else {
            return Ok(());
        };
        if w.in_progress_rows() == 0 || at_least.is_some_and(|b| (w.in_progress_size() as u64) < b)
        {
            return Ok(());
        }
        w.flush().map_err(pq_err(&self.temp))?;
        self.row_groups += 1;
        Ok(())
    }

    fn layout_of(
        &self,
        rows: &[Row<Arc<ImageData>>],
        dims: &[(u32, u32)],
    ) -> Result<FrameLayout, ConvertError> {
        let plan = self.plan;
        let images = plan
            .images
            .iter()
            .zip(dims)
            .map(|(f, &(w, h))| ImageColumn {
                column: f.name.clone(),
                height_px: h,
                width_px: w,
            })
            .collect();
        let mut vectors: Vec<NumericColumn> = Vec::new();
        for (i, f) in plan.vectors.iter().enumerate() {
            let names = match &f.kind {
                FeatureKind::Vector(ss) => {
                    let mut n = Vec::new();
                    for &s in ss {
                        n.extend(self.names[s].clone().unwrap_or_default());
                    }
                    n
                }
                FeatureKind::Derived(_, of) | FeatureKind::Target(of, _) => {
                    vectors[*of].names.clone()
                }
                FeatureKind::Image(_) => unreachable!("invariant: vectors are not images"),
            };
            let len = rows[0].vectors[i].len();
            if names.len() != len {
                return Err(ConvertError::LayoutMismatch {
                    path: self.temp.clone(),
                    detail: format!("{} has {len} values and {} names", f.name, names.len()),
                });
            }
            vectors.push(NumericColumn {
                column: f.name.clone(),
                names,
            });
        }
        Ok(FrameLayout {
            image_height_px: 0,
            image_width_px: 0,
            joint_count: None,
            link_count: None,
            action_len: None,
            horizons: Vec::new(),
            numeric: Vec::new(),
            frame_provenance: self.cfg.writes_frame_provenance(),
            mapped: Some(MappedFeatures { images, vectors }),
            cameras: Vec::new(),
        })
    }

    fn write_rows(&mut self) -> Result<(), ConvertError> {
        let rows = std::mem::take(&mut self.rows);
        let n = rows.len();
        let plan = self.plan;
        let path = self.temp.clone();
        let resize: Vec<Option<[u32; 2]>> = plan
            .images
            .iter()
            .map(|f| match (&f.kind, f) {
                (FeatureKind::Image(s), _) => match &plan.streams[*s].what {
                    StreamWhat::Image { resize, .. } => *resize,
                    StreamWhat::Numeric(_) => None,
                },
                _ => None,
            })
            .collect();
        let first_frame = self.written;
        // PNG bytes, dimensions and sampled histograms, per row and image column, in parallel.
        let encoded: Vec<Vec<Encoded>> = rows
            .par_iter()
            .enumerate()
            .map(|(i, r)| {
                let sample = (first_frame + i as u64).is_multiple_of(IMAGE_STATS_EVERY);
                r.images
                    .iter()
                    .zip(&resize)
                    .map(|(img, rs)| to_png(&path, r.t_ns, img, *rs, sample))
                    .collect()
            })
            .collect::<Result<_, _>>()?;
        if self.layout.is_none() {
            let dims: Vec<(u32, u32)> = encoded[0].iter().map(|e| e.1).collect();
            let layout = self.layout_of(&rows, &dims)?;
            self.schema = Some(Arc::new(layout.arrow_schema()));
            self.layout = Some(layout);
        }
        let layout = self.layout.as_ref().expect("invariant: set above");
        let schema = self.schema.clone().expect("invariant: set with the layout");
        let image_cols = layout.image_columns();
        let float_cols = layout.float_columns();
        for (r, e) in rows.iter().zip(&encoded) {
            for ((c, h, w), x) in image_cols.iter().zip(e) {
                if x.1 != (*w, *h) {
                    return Err(ConvertError::LayoutMismatch {
                        path: path.clone(),
                        detail: format!(
                            "{c}: the frame at {} ns is {}x{}, the first {w}x{h} (give `resize = [w, h]`)",
                            r.t_ns, x.1.0, x.1.1
                        ),
                    });
                }
            }
            for ((c, len, _), v) in float_cols.iter().zip(&r.vectors) {
                if v.len() != *len {
                    return Err(ConvertError::LayoutMismatch {
                        path: path.clone(),
                        detail: format!(
                            "{c}: the frame at {} ns has {} values, the first {len}",
                            r.t_ns,
                            v.len()
                        ),
                    });
                }
            }
        }
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        let arrow_schema::DataType::Struct(image_fields) = cols::image_type() else {
            unreachable!("invariant: the image type is a struct")
        };
        for c in 0..image_cols.len() {
            let bytes = BinaryArray::from_iter_values(encoded.iter().map(|e| e[c].0.as_slice()));
            columns.push(Arc::new(StructArray::new(
                image_fields.clone(),
                vec![Arc::new(bytes), Arc::new(StringArray::new_null(n))],
                None,
            )));
        }
        for (i, (_, len, _)) in float_cols.iter().enumerate() {
            let mut flat = Vec::with_capacity(n * len);
            for r in &rows {
                flat.extend_from_slice(&r.vectors[i]);
            }
            let item = Arc::new(Field::new("item", arrow_schema::DataType::Float32, true));
            columns.push(Arc::new(FixedSizeListArray::new(
                item,
                *len as i32,
                Arc::new(Float32Array::from(flat)),
                None,
            )));
        }
        let frame: Vec<i64> = (0..n as i64).map(|i| self.written as i64 + i).collect();
        columns.push(Arc::new(Float32Array::from_iter_values(
            frame.iter().map(|&f| timestamp_s(f, plan.fps)),
        )));
        columns.push(Arc::new(Int64Array::from(frame.clone())));
        columns.push(Arc::new(Int64Array::from(vec![0i64; n])));
        columns.push(Arc::new(Int64Array::from(frame)));
        columns.push(Arc::new(Int64Array::from(vec![0i64; n])));
        if self.cfg.writes_frame_provenance() {
            let uid = self.uid();
            columns.push(Arc::new(StringArray::from_iter_values(
                std::iter::repeat_n(uid.as_str(), n),
            )));
            columns.push(Arc::new(Int64Array::from_iter_values(
                rows.iter().map(|r| r.t_ns as i64),
            )));
        }
        let batch = RecordBatch::try_new(schema.clone(), columns).map_err(arrow_err(&path))?;
        let float_names: Vec<String> = float_cols.into_iter().map(|c| c.0).collect();
        self.stats.push_batch(&batch, &float_names);
        if self.train {
            self.train_sketches.push_batch(&batch, &float_names);
        }
        for e in &encoded {
            for ((c, _, _), x) in image_cols.iter().zip(e) {
                if let Some(hist) = &x.2 {
                    self.stats.push_rgb8_histogram(c, hist);
                }
            }
        }
        if self.parquet.is_none() {
            let file = std::io::BufWriter::with_capacity(
                1 << 20,
                fs_err::File::create(&path).map_err(file_err(FileOp::Create, &path))?,
            );
            let images: Vec<String> = image_cols.iter().map(|c| c.0.clone()).collect();
            let props = frame_writer_properties(
                &images,
                self.cfg.page_codecs(),
                vec![(
                    cols::HUGGINGFACE_METADATA_KEY.to_owned(),
                    layout.huggingface_metadata(),
                )],
            );
            self.parquet = Some(
                ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(pq_err(&path))?,
            );
        }
        self.parquet
            .as_mut()
            .expect("invariant: opened above")
            .write(&batch)
            .map_err(pq_err(&path))?;
        self.written += n as u64;
        self.emitted += n as u64;
        (self.on_rows)(n as u64);
        // A long episode goes on in a new row group: the writer holds one row group's pages in memory.
        self.close_row_group(Some(self.cfg.row_group_bytes()))
    }
}

/// A frame's PNG bytes, (width, height) and, when sampled, its rgb8 histogram.
type Encoded = (Vec<u8>, (u32, u32), Option<Box<Rgb8Histogram>>);

fn to_png(
    path: &Path,
    t: u64,
    img: &ImageData,
    resize: Option<[u32; 2]>,
    sample: bool,
) -> Result<Encoded, ConvertError> {
    let codec = |source| ConvertError::ImageCodec {
        path: path.to_owned(),
        log_time_ns: t,
        source,
    };
    if let (ImageData::Png(bytes), None) = (img, resize)
        && let Some(dims) = crate::layout::png::png_dimensions(bytes)
    {
        let hist = if sample {
            let rgb = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
                .map_err(codec)?
                .to_rgb8();
            Some(Box::new(rgb8_histogram(rgb.as_raw())))
        } else {
            None
        };
        return Ok((bytes.clone(), dims, hist));
    }
    let rgb: image::RgbImage = match img {
        ImageData::Png(bytes) => {
            image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
                .map_err(codec)?
                .to_rgb8()
        }
        ImageData::Jpeg(bytes) => {
            image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
                .map_err(codec)?
                .to_rgb8()
        }
        ImageData::Rgb8 {
            width_px,
            height_px,
            pixels,
        } => image::RgbImage::from_raw(*width_px, *height_px, pixels.clone()).ok_or_else(|| {
            ConvertError::BadImage {
                path: path.to_owned(),
                log_time_ns: t,
                reason: format!("{} bytes for {width_px}x{height_px} rgb8", pixels.len()),
            }
        })?,
    };
    let rgb = match resize {
        Some([w, h]) if rgb.dimensions() != (w, h) => {
            image::imageops::resize(&rgb, w, h, image::imageops::FilterType::Triangle)
        }
        _ => rgb,
    };
    let (w, h) = rgb.dimensions();
    let png = encode_png(path, t, rgb.as_raw(), w, h)?;
    Ok((
        png,
        (w, h),
        sample.then(|| Box::new(rgb8_histogram(rgb.as_raw()))),
    ))
}
