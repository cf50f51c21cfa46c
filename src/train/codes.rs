//! train (output): `codes.parquet` — one row per frame of both splits: episode_index, frame_index, split, the
//! code as `fixed_size_list<float32>[latent]`, head x_m, y_m, yaw_rad. Reads codes and frames, writes Parquet
//! (zstd) through Arrow builders, with the run's config in the key-value metadata.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray,
};
use arrow_schema::{DataType, Field, Schema};
use ndarray::ArrayView2;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

/// Column names of `codes.parquet`.
pub(crate) const CODE: &str = "code";
pub(crate) const SPLIT: &str = "split";
pub(crate) const HEAD_X_M: &str = "head_x_m";
pub(crate) const HEAD_Y_M: &str = "head_y_m";
pub(crate) const HEAD_YAW_RAD: &str = "head_yaw_rad";

#[derive(Debug, thiserror::Error)]
pub enum CodesError {
    #[error("cannot write {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot encode {path}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("cannot build the record batch for {path}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow_schema::ArrowError,
    },
}

/// One split's rows.
#[derive(Debug, Clone, Copy)]
pub struct CodeRows<'a> {
    pub split: &'static str,
    pub episode_index: &'a [i64],
    pub frame_index: &'a [i64],
    /// `[N, latent]`.
    pub codes: ArrayView2<'a, f32>,
    /// `[N, 3]`.
    pub head_pose: ArrayView2<'a, f32>,
}

/// The Arrow schema of `codes.parquet` for a code of `latent` values.
#[must_use]
pub fn schema(latent: usize) -> Schema {
    Schema::new(vec![
        Field::new(
            crate::layout::columns::EPISODE_INDEX,
            DataType::Int64,
            false,
        ),
        Field::new(crate::layout::columns::FRAME_INDEX, DataType::Int64, false),
        Field::new(SPLIT, DataType::Utf8, false),
        Field::new(
            CODE,
            DataType::FixedSizeList(
                Arc::new(Field::new("item", DataType::Float32, false)),
                latent as i32,
            ),
            false,
        ),
        Field::new(HEAD_X_M, DataType::Float32, false),
        Field::new(HEAD_Y_M, DataType::Float32, false),
        Field::new(HEAD_YAW_RAD, DataType::Float32, false),
    ])
}

/// Writes `path` with one row group per split; `config_json` goes into the key-value metadata as `snakefarm`.
pub fn write(path: &Path, splits: &[CodeRows<'_>], config_json: &str) -> Result<(), CodesError> {
    let latent = splits.first().map_or(0, |s| s.codes.ncols());
    let schema = Arc::new(schema(latent));
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_key_value_metadata(Some(vec![KeyValue::new(
            "snakefarm".into(),
            config_json.to_string(),
        )]))
        .build();
    let file = fs_err::File::create(path).map_err(|source| CodesError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let parquet = |source| CodesError::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let mut writer =
        ArrowWriter::try_new(file.into_parts().0, schema.clone(), Some(props)).map_err(parquet)?;
    for s in splits {
        let n = s.episode_index.len();
        let values = Float32Array::from(
            s.codes
                .as_standard_layout()
                .iter()
                .copied()
                .collect::<Vec<f32>>(),
        );
        let item = Arc::new(Field::new("item", DataType::Float32, false));
        let list = FixedSizeListArray::try_new(item, latent as i32, Arc::new(values), None)
            .map_err(|source| CodesError::Arrow {
                path: path.to_path_buf(),
                source,
            })?;
        let col =
            |c: usize| Arc::new(Float32Array::from(s.head_pose.column(c).to_vec())) as ArrayRef;
        let columns: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(s.episode_index.to_vec())),
            Arc::new(Int64Array::from(s.frame_index.to_vec())),
            Arc::new(StringArray::from(vec![s.split; n])),
            Arc::new(list),
            col(0),
            col(1),
            col(2),
        ];
        let batch =
            RecordBatch::try_new(schema.clone(), columns).map_err(|source| CodesError::Arrow {
                path: path.to_path_buf(),
                source,
            })?;
        writer.write(&batch).map_err(parquet)?;
        writer.flush().map_err(parquet)?;
    }
    writer.close().map_err(parquet)?;
    Ok(())
}
