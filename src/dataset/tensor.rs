//! Dataset reader, ndarray batches: `RecordBatch` columns → `Array4<f32>` images (PNG decoded in parallel on
//! the current rayon pool, NCHW in [0, 1], optionally 2×2 area-downsampled), `Array2<f32>` from float
//! fixed-size-list columns and `Vec<i64>` from integer columns. Column slices only, no per-row structs.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::io::Cursor;

use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;
use image::ImageDecoder as _;
use ndarray::{Array2, Array4, Axis};
use rayon::prelude::*;

use super::error::DatasetError;
use crate::layout::columns as cols;

/// How images are turned into tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ImageScale {
    /// As stored.
    #[default]
    Full,
    /// Each output pixel is the mean of a 2×2 block (128² → 64²).
    Half,
}

/// Which columns become which tensors.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TensorSpec {
    /// Decode the image column ([`Self::image_column`]) at this scale; `None`: no images.
    pub image: Option<ImageScale>,
    /// The image column to decode: `None` is `observation.image`; a dataset with several cameras has one
    /// `observation.images.<name>` each (see [`crate::dataset::Info::image_features`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_column: Option<String>,
    /// Float fixed-size-list columns to turn into `Array2<f32>` (e.g. `observation.head_pose`, `action`).
    pub floats: Vec<String>,
}

impl TensorSpec {
    /// The image column this spec decodes (when it asks for images).
    #[must_use]
    pub fn image_column(&self) -> &str {
        self.image_column.as_deref().unwrap_or(cols::IMAGE)
    }

    /// The columns to read for this spec (always `episode_index`, `frame_index` and `index`).
    #[must_use]
    pub fn columns(&self) -> Vec<&str> {
        let mut c: Vec<&str> = Vec::new();
        if self.image.is_some() {
            c.push(self.image_column());
        }
        c.extend(self.floats.iter().map(String::as_str));
        c.extend([cols::EPISODE_INDEX, cols::FRAME_INDEX, cols::INDEX]);
        c
    }

    /// Builds the tensors of a batch read with [`TensorSpec::columns`] (images decoded on the current pool).
    pub fn tensors(&self, batch: &RecordBatch) -> Result<Tensors, DatasetError> {
        let index = int64_column(batch, cols::INDEX)?;
        let images = match self.image {
            Some(scale) => {
                let name = self.image_column();
                Some(decode_images(
                    column(batch, name)?,
                    name,
                    scale,
                    Some(&index),
                )?)
            }
            None => None,
        };
        let mut floats = BTreeMap::new();
        for name in &self.floats {
            floats.insert(name.clone(), float_matrix(column(batch, name)?, name)?);
        }
        Ok(Tensors {
            images,
            floats,
            episode_index: int64_column(batch, cols::EPISODE_INDEX)?,
            frame_index: int64_column(batch, cols::FRAME_INDEX)?,
            index,
        })
    }
}

/// One batch as tensors; row `i` of every field is the same frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensors {
    /// N × 3 × H × W in [0, 1].
    pub images: Option<Array4<f32>>,
    /// N × D per float column.
    pub floats: BTreeMap<String, Array2<f32>>,
    pub episode_index: Vec<i64>,
    pub frame_index: Vec<i64>,
    /// Row number over the dataset.
    pub index: Vec<i64>,
}

impl Tensors {
    #[must_use]
    pub fn rows(&self) -> usize {
        self.index.len()
    }
}

fn column<'a>(batch: &'a RecordBatch, name: &str) -> Result<&'a dyn Array, DatasetError> {
    batch
        .column_by_name(name)
        .map(AsRef::as_ref)
        .ok_or_else(|| DatasetError::MissingColumn {
            path: "(batch)".into(),
            column: name.to_owned(),
        })
}

/// An `int64` column as a `Vec<i64>`.
pub fn int64_column(batch: &RecordBatch, name: &str) -> Result<Vec<i64>, DatasetError> {
    let col = column(batch, name)?;
    col.as_primitive_opt::<Int64Type>()
        .map(|a| a.values().to_vec())
        .ok_or_else(|| DatasetError::ColumnType {
            column: name.to_owned(),
            expected: "int64",
            found: col.data_type().to_string(),
        })
}

/// A `fixed_size_list<float32>[D]` column as an N × D matrix (one copy of the values slice).
pub fn float_matrix(col: &dyn Array, name: &str) -> Result<Array2<f32>, DatasetError> {
    let wrong = || DatasetError::ColumnType {
        column: name.to_owned(),
        expected: "fixed_size_list<float32>",
        found: col.data_type().to_string(),
    };
    let list = col.as_fixed_size_list_opt().ok_or_else(wrong)?;
    if list.value_type() != DataType::Float32 {
        return Err(wrong());
    }
    let dim = list.value_length() as usize;
    let values = list.values().as_primitive::<Float32Type>().values();
    let start = list.offset() * dim;
    let flat = values[start..start + list.len() * dim].to_vec();
    Ok(Array2::from_shape_vec((list.len(), dim), flat).expect("invariant: len × dim values"))
}

thread_local! {
    /// Decoded RGB8 pixels of the last image, reused by the next decode on this thread.
    static RGB: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) };
}

/// Decodes one PNG into `out` (3 × h × w, or 3 × h/2 × w/2 for [`ImageScale::Half`]) in [0, 1].
fn decode_into(
    png: &[u8],
    scale: ImageScale,
    (w, h): (u32, u32),
    row: usize,
    index: Option<i64>,
    out: &mut [f32],
) -> Result<(), DatasetError> {
    let err = |source| DatasetError::ImageDecode { row, index, source };
    let dec = image::codecs::png::PngDecoder::new(Cursor::new(png)).map_err(err)?;
    let (fw, fh) = dec.dimensions();
    if (fw, fh) != (w, h) {
        return Err(DatasetError::ImageShape {
            row,
            index,
            expected_w: w,
            expected_h: h,
            found_w: fw,
            found_h: fh,
        });
    }
    RGB.with_borrow_mut(|rgb| -> Result<(), DatasetError> {
        if dec.color_type() == image::ColorType::Rgb8 {
            rgb.resize(dec.total_bytes() as usize, 0);
            dec.read_image(rgb).map_err(err)?;
        } else {
            let img = image::DynamicImage::from_decoder(dec).map_err(err)?;
            *rgb = img.to_rgb8().into_raw();
        }
        let (w, h) = (w as usize, h as usize);
        match scale {
            ImageScale::Full => {
                let plane = w * h;
                let (red, rest) = out.split_at_mut(plane);
                let (green, blue) = rest.split_at_mut(plane);
                for (i, px) in rgb.chunks_exact(3).enumerate() {
                    red[i] = f32::from(px[0]) / 255.0;
                    green[i] = f32::from(px[1]) / 255.0;
                    blue[i] = f32::from(px[2]) / 255.0;
                }
            }
            ImageScale::Half => {
                let (ow, oh) = (w / 2, h / 2);
                let plane = ow * oh;
                for y in 0..oh {
                    let top = &rgb[(2 * y) * w * 3..(2 * y + 1) * w * 3];
                    let bottom = &rgb[(2 * y + 1) * w * 3..(2 * y + 2) * w * 3];
                    for x in 0..ow {
                        for c in 0..3 {
                            let s = u32::from(top[6 * x + c])
                                + u32::from(top[6 * x + 3 + c])
                                + u32::from(bottom[6 * x + c])
                                + u32::from(bottom[6 * x + 3 + c]);
                            out[c * plane + y * ow + x] = s as f32 / (4.0 * 255.0);
                        }
                    }
                }
            }
        }
        Ok(())
    })
}

/// The `struct<bytes, path>` PNG column as N × 3 × H × W in [0, 1], decoded in parallel on the current rayon
/// pool (call it inside `pool.install`). `index` (the dataset `index` column) only labels errors, which name
/// the column `observation.image`.
pub fn images_nchw(
    col: &dyn Array,
    scale: ImageScale,
    index: Option<&[i64]>,
) -> Result<Array4<f32>, DatasetError> {
    decode_images(col, cols::IMAGE, scale, index)
}

/// [`images_nchw`] of the image column `name` (which errors name).
fn decode_images(
    col: &dyn Array,
    name: &str,
    scale: ImageScale,
    index: Option<&[i64]>,
) -> Result<Array4<f32>, DatasetError> {
    let wrong = || DatasetError::ColumnType {
        column: name.to_owned(),
        expected: "struct<bytes: binary, path: string>",
        found: col.data_type().to_string(),
    };
    let st = col.as_struct_opt().ok_or_else(wrong)?;
    let bytes = st.column_by_name("bytes").ok_or_else(wrong)?;
    let bytes = bytes.as_binary_opt::<i32>().ok_or_else(wrong)?;
    let n = st.len();
    let label = |i: usize| index.and_then(|x| x.get(i).copied());
    let get = |i: usize| -> Result<&[u8], DatasetError> {
        if st.is_null(i) || bytes.is_null(i) {
            Err(DatasetError::NullImage { row: i })
        } else {
            Ok(bytes.value(i))
        }
    };
    if n == 0 {
        return Ok(Array4::zeros((0, 3, 0, 0)));
    }
    let (w, h) = image::codecs::png::PngDecoder::new(Cursor::new(get(0)?))
        .map_err(|source| DatasetError::ImageDecode {
            row: 0,
            index: label(0),
            source,
        })?
        .dimensions();
    let (ow, oh) = match scale {
        ImageScale::Full => (w, h),
        ImageScale::Half => {
            if w % 2 != 0 || h % 2 != 0 {
                return Err(DatasetError::OddDownsample {
                    width: w,
                    height: h,
                });
            }
            (w / 2, h / 2)
        }
    };
    let mut out = Array4::<f32>::zeros((n, 3, oh as usize, ow as usize));
    out.axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .try_for_each(|(i, mut slot)| {
            let dst = slot
                .as_slice_mut()
                .expect("invariant: a standard-layout array's outer slices are contiguous");
            decode_into(get(i)?, scale, (w, h), i, label(i), dst)
        })?;
    Ok(out)
}

#[cfg(test)]
#[allow(
    clippy::float_cmp,
    reason = "the expected values are computed by the same expression as the decoder's"
)]
mod tests {
    use std::sync::Arc;

    use arrow_array::{BinaryArray, FixedSizeListArray, Float32Array, StringArray, StructArray};
    use arrow_schema::Field;
    use image::ImageEncoder as _;

    use super::*;

    fn png(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> Vec<u8> {
        let mut px = Vec::new();
        for y in 0..h {
            for x in 0..w {
                px.extend(f(x, y));
            }
        }
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&px, w, h, image::ExtendedColorType::Rgb8)
            .unwrap();
        out
    }

    fn image_column(pngs: &[Vec<u8>]) -> StructArray {
        let bytes = BinaryArray::from_iter_values(pngs.iter().map(Vec::as_slice));
        let paths = StringArray::new_null(pngs.len());
        let arrow_schema::DataType::Struct(fields) = cols::image_type() else {
            unreachable!()
        };
        StructArray::new(fields, vec![Arc::new(bytes), Arc::new(paths)], None)
    }

    #[test]
    fn images_decode_to_nchw_unit_range() {
        let a = png(4, 2, |x, y| [(x * 60) as u8, (y * 255) as u8, 51]);
        let b = png(4, 2, |_, _| [255, 0, 0]);
        let col = image_column(&[a, b]);
        let t = images_nchw(&col, ImageScale::Full, None).unwrap();
        assert_eq!(t.shape(), &[2, 3, 2, 4]);
        assert_eq!(t[[0, 0, 0, 3]], 180.0 / 255.0);
        assert_eq!(t[[0, 1, 1, 0]], 1.0);
        assert_eq!(t[[0, 2, 1, 2]], 0.2);
        assert_eq!(t[[1, 0, 1, 1]], 1.0);
        assert_eq!(t[[1, 1, 1, 1]], 0.0);
    }

    #[test]
    fn half_scale_is_the_2x2_mean() {
        let a = png(4, 4, |x, y| [(x * 10 + y) as u8, 0, 255]);
        let t = images_nchw(&image_column(&[a]), ImageScale::Half, None).unwrap();
        assert_eq!(t.shape(), &[1, 3, 2, 2]);
        // Block (x 2..4, y 0..2): red 20, 30, 21, 31 → 25.5.
        assert_eq!(t[[0, 0, 0, 1]], 25.5 / 255.0);
        assert_eq!(t[[0, 2, 1, 1]], 1.0);
        let odd = png(3, 2, |_, _| [0, 0, 0]);
        assert!(matches!(
            images_nchw(&image_column(&[odd]), ImageScale::Half, None),
            Err(DatasetError::OddDownsample { width: 3, .. })
        ));
    }

    #[test]
    fn bad_images_name_their_row() {
        let good = png(2, 2, |_, _| [1, 2, 3]);
        let other_size = png(4, 2, |_, _| [1, 2, 3]);
        let err = images_nchw(
            &image_column(&[good.clone(), other_size]),
            ImageScale::Full,
            Some(&[10, 11]),
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                DatasetError::ImageShape {
                    row: 1,
                    index: Some(11),
                    found_w: 4,
                    ..
                }
            ),
            "{err}"
        );
        let err = images_nchw(
            &image_column(&[good, b"not a png".to_vec()]),
            ImageScale::Full,
            None,
        )
        .unwrap_err();
        assert!(
            matches!(err, DatasetError::ImageDecode { row: 1, .. }),
            "{err}"
        );
    }

    #[test]
    fn float_lists_become_matrices_respecting_offsets() {
        let values = Float32Array::from((0..12).map(|v| v as f32).collect::<Vec<_>>());
        let list = FixedSizeListArray::new(
            Arc::new(Field::new("item", DataType::Float32, true)),
            3,
            Arc::new(values),
            None,
        );
        let sliced = list.slice(1, 2);
        let m = float_matrix(&sliced, "x").unwrap();
        assert_eq!(m, ndarray::arr2(&[[3.0, 4.0, 5.0], [6.0, 7.0, 8.0]]));
        let err = float_matrix(&Float32Array::from(vec![1.0]), "x").unwrap_err();
        assert!(matches!(err, DatasetError::ColumnType { .. }));
    }
}
