//! Convert, mapping, writing side (of one recording): resampled rows → PNG images (in parallel), Arrow batches,
//! per-episode stats and the train split's float summaries → a temporary Parquet file with one row group per
//! episode (several for one above the row group bytes). Fed by [`super::worker`] inline, or through a bounded
//! channel from the reading side's thread ([`ToWriter`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::BinaryBuilder;
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{Field, Schema};
use parquet::arrow::ArrowWriter;
use rayon::prelude::*;

use super::extract::StreamNames;
use super::plan::{FeatureKind, Plan, StreamWhat};
use super::resample::Row;
use crate::convert::config::ConvertConfig;
use crate::convert::decode::ImageData;
use crate::convert::error::{ConvertError, FileOp, arrow_err, file_err, pq_err};
use crate::convert::quantile::{EpisodeQuantiles, FloatSketches};
use crate::convert::split::provisional_split;
use crate::convert::stats::{Moments, Rgb8Histogram, rgb8_histogram};
use crate::convert::timing::{Stage, Timer};
use crate::convert::worker::{BATCH_IMAGE_BYTES, EpisodePart, encode_png};
use crate::layout::Split;
use crate::layout::columns::{
    self as cols, FrameLayout, ImageColumn, MappedFeatures, NumericColumn, timestamp_s,
};
use crate::layout::parquet::frame_writer_properties;
use crate::layout::stats::IMAGE_STATS_EVERY;

/// Rows per Arrow batch (and per parallel PNG encode), at most; fewer when their images pass
/// [`BATCH_IMAGE_BYTES`] (three 320×240 rgb8 cameras: 24 rows), so that a batch's pixels and their PNG, Arrow
/// and page copies stay a few tens of megabytes.
const BATCH_ROWS: usize = 128;

/// What the reading side hands the writing side, in order.
pub(super) enum ToWriter {
    /// Each stream's element names as known so far (sent before the rows that need them).
    Names(StreamNames),
    Row(Row<Arc<ImageData>>),
    /// The open episode is kept and ends; its task from the task topic, if any.
    End(Option<String>),
}

/// What the writing side made of a recording.
pub(super) struct Written {
    pub layout: Option<FrameLayout>,
    pub episodes: Vec<EpisodePart>,
    pub train_sketches: FloatSketches,
    pub emitted: u64,
}

pub(super) struct Writer<'a> {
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
    /// Image bytes of `rows`.
    row_bytes: usize,
    /// The batch whose images are encoded and which is not yet written (see [`Writer::write_rows`]).
    encoded: Option<EncodedBatch>,
    written: u64,
    stats: Moments,
    /// The summaries of the episode's floats (merged into `train_sketches` when it ends, if `train`).
    sketches: FloatSketches,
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

impl<'a> Writer<'a> {
    /// The writer of recording `source` (its file name) into `temp`; `uid_base`: what its episodes are named
    /// after, numbered when `numbered`.
    pub fn new(
        cfg: &'a ConvertConfig,
        plan: &'a Plan,
        temp: &Path,
        (uid_base, numbered, source): (String, bool, String),
        on_rows: &'a (dyn Fn(u64) + Sync),
    ) -> Writer<'a> {
        Writer {
            cfg,
            plan,
            temp: temp.to_owned(),
            names: vec![None; plan.streams.len()],
            uid_base,
            numbered,
            source,
            episode: 0,
            rows: Vec::new(),
            row_bytes: 0,
            encoded: None,
            written: 0,
            stats: Moments::default(),
            sketches: FloatSketches::default(),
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
        }
    }

    /// One item of the reading side.
    pub fn take(&mut self, m: ToWriter) -> Result<(), ConvertError> {
        match m {
            ToWriter::Names(names) => {
                self.names = names;
                Ok(())
            }
            ToWriter::Row(r) => self.row(r),
            ToWriter::End(task) => self.end_episode(task),
        }
    }

    /// Closes the file.
    pub fn finish(mut self) -> Result<Written, ConvertError> {
        debug_assert!(
            self.encoded.is_none() && self.rows.is_empty(),
            "invariant: an episode's rows are followed by its end"
        );
        if let Some(w) = self.parquet.take() {
            let _t = Timer::start(Stage::Parquet);
            w.close().map_err(pq_err(&self.temp))?;
        }
        Ok(Written {
            layout: self.layout,
            episodes: self.episodes,
            train_sketches: self.train_sketches,
            emitted: self.emitted,
        })
    }

    /// Each stream's element names as the writer knows them.
    pub fn names(&self) -> &StreamNames {
        &self.names
    }

    fn uid(&self) -> String {
        if self.numbered {
            format!("{}-e{:04}", self.uid_base, self.episode)
        } else {
            self.uid_base.clone()
        }
    }

    fn row(&mut self, r: Row<Arc<ImageData>>) -> Result<(), ConvertError> {
        if self.rows.is_empty() && self.encoded.is_none() && self.written == 0 {
            self.first_row_group = self.row_groups;
            self.train =
                provisional_split(&self.uid(), self.cfg.validation_fraction) == Split::Train;
        }
        self.row_bytes += r.images.iter().map(|i| i.len_bytes()).sum::<usize>();
        self.rows.push(r);
        if self.rows.len() >= BATCH_ROWS || self.row_bytes >= BATCH_IMAGE_BYTES {
            self.write_rows()?;
        }
        Ok(())
    }

    /// Closes the episode's row group; `task`: the latest text on the task topic, if any.
    fn end_episode(&mut self, task: Option<String>) -> Result<(), ConvertError> {
        if !self.rows.is_empty() {
            self.write_rows()?;
        }
        if let Some(batch) = self.encoded.take() {
            self.write_batch(batch)?;
        }
        if self.written == 0 {
            return Ok(());
        }
        self.close_row_group(None)?;
        let sketches = std::mem::take(&mut self.sketches);
        if self.train {
            self.train_sketches.merge(&sketches);
        }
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
            quantiles: EpisodeQuantiles::of(&sketches),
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
            action_names: Vec::new(),
            horizons: Vec::new(),
            numeric: Vec::new(),
            frame_provenance: self.cfg.writes_frame_provenance(),
            mapped: Some(MappedFeatures { images, vectors }),
            cameras: Vec::new(),
        })
    }

    /// Hands the batch of rows on: its images are encoded (PNG, on the pool) while the batch before it, whose
    /// images are done, is written (Arrow, stats, Parquet, on this thread), so that the pool's other threads
    /// are not idle while this one writes. At most one batch is encoded ahead of the writing; the batches, and
    /// so the bytes, are the same with one thread as with several.
    fn write_rows(&mut self) -> Result<(), ConvertError> {
        let rows = std::mem::take(&mut self.rows);
        self.row_bytes = 0;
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
        let before = self.encoded.take();
        let first_frame = self.written + before.as_ref().map_or(0, |b| b.rows.len() as u64);
        let (encoded, written) = rayon::join(
            move || encode_batch(&path, rows, &resize, first_frame),
            || before.map_or(Ok(()), |b| self.write_batch(b)),
        );
        // In order: the error of the earlier batch first.
        written?;
        self.encoded = Some(encoded?);
        Ok(())
    }

    /// Writes a batch whose images are encoded: Arrow columns, the episode's stats, Parquet.
    fn write_batch(&mut self, batch: EncodedBatch) -> Result<(), ConvertError> {
        let EncodedBatch { rows, encoded } = batch;
        let n = rows.len();
        let plan = self.plan;
        let path = self.temp.clone();
        let batch_timer = Timer::start(Stage::Batch);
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
            // In a buffer of its size: grown, it cost reallocation copies and fresh pages.
            let len = encoded.iter().map(|e| e[c].0.len()).sum();
            let mut bytes = BinaryBuilder::with_capacity(n, len);
            for e in &encoded {
                bytes.append_value(&e[c].0);
            }
            columns.push(Arc::new(StructArray::new(
                image_fields.clone(),
                vec![Arc::new(bytes.finish()), Arc::new(StringArray::new_null(n))],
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
        self.sketches.push_batch(&batch, &float_names);
        for e in &encoded {
            for ((c, _, _), x) in image_cols.iter().zip(e) {
                if let Some(hist) = &x.2 {
                    self.stats.push_rgb8_histogram(c, hist);
                }
            }
        }
        drop(batch_timer);
        let _parquet_timer = Timer::start(Stage::Parquet);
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

/// A batch of rows (their images dropped) and their images encoded, per row and image column.
struct EncodedBatch {
    rows: Vec<Row<Arc<ImageData>>>,
    encoded: Vec<Vec<Encoded>>,
}

/// PNG bytes, dimensions and sampled histograms of a batch's images, per row and image column, in parallel;
/// `first_frame`: the episode's frame index of its first row.
fn encode_batch(
    path: &Path,
    mut rows: Vec<Row<Arc<ImageData>>>,
    resize: &[Option<[u32; 2]>],
    first_frame: u64,
) -> Result<EncodedBatch, ConvertError> {
    let encoded: Vec<Vec<Encoded>> = rows
        .par_iter()
        .enumerate()
        .map(|(i, r)| {
            let _t = Timer::start(Stage::Png);
            let sample = (first_frame + i as u64).is_multiple_of(IMAGE_STATS_EVERY);
            r.images
                .iter()
                .zip(resize)
                .map(|(img, rs)| to_png(path, r.t_ns, img, *rs, sample))
                .collect()
        })
        .collect::<Result<_, _>>()?;
    // The pixels are not needed any more: dropped here, not held while the batch waits to be written.
    for r in &mut rows {
        r.images.clear();
    }
    Ok(EncodedBatch { rows, encoded })
}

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
    // rgb8 at its own size: encoded from the message's pixels, not a copy of them.
    if let ImageData::Rgb8 {
        width_px,
        height_px,
        pixels,
    } = img
        && resize.is_none_or(|[w, h]| (w, h) == (*width_px, *height_px))
        && pixels.len() == *width_px as usize * *height_px as usize * 3
    {
        let png = encode_png(path, t, pixels, *width_px, *height_px)?;
        return Ok((
            png,
            (*width_px, *height_px),
            sample.then(|| Box::new(rgb8_histogram(pixels))),
        ));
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
