//! Layout, Parquet settings: how the pages of data files and of the small `meta/` tables are written (zstd,
//! the PNG bytes' own codec, no dictionary but for `episode_uid`, one row group per episode unless it passes
//! [`ROW_GROUP_BYTES`], the `huggingface` key-value metadata). Shared by `convert` and `merge`; see
//! `docs/dataset-format.md`, "Data files".

use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use serde::{Deserialize, Serialize};

use super::columns as cols;
use super::manifest::{DatasetSettings, ImageZstdLevel};

/// A row group is closed once its column data, as the writer estimates it (encoded pages, compressed, plus the
/// open page), reaches this many bytes; the episode goes on in the next row group of the same data file. An
/// episode is one row group up to here (ours are far below it), and the writer holds at most one row group in
/// memory, so `convert`'s memory does not grow with an episode's length. Well below the Hugging Face
/// viewer's limit on a row group (≈ 286 MiB).
pub const ROW_GROUP_BYTES: u64 = 64 << 20;

/// The zstd level of datasets whose manifest does not record one.
const DEFAULT_ZSTD_LEVEL: i32 = 1;

/// How the pages of frame files are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PageCodecs {
    /// zstd level of every column but the PNG bytes.
    pub zstd_level: i32,
    /// zstd level of the PNG bytes; `None`: uncompressed (PNG is compressed already: zstd on it costs most of
    /// the encode time and saves ≈ 27 % on the peer's scene, where consecutive frames share the background).
    pub image_zstd_level: Option<i32>,
}

impl PageCodecs {
    /// The codecs recorded in a dataset's manifest; datasets older than `image_zstd_level` compressed the PNG
    /// bytes at `zstd_level`.
    #[must_use]
    pub fn recorded(settings: &DatasetSettings) -> PageCodecs {
        let zstd_level = settings.zstd_level.unwrap_or(DEFAULT_ZSTD_LEVEL);
        PageCodecs {
            zstd_level,
            image_zstd_level: match settings.image_zstd_level {
                ImageZstdLevel::Absent => Some(zstd_level),
                ImageZstdLevel::Uncompressed => None,
                ImageZstdLevel::Zstd(l) => Some(l),
            },
        }
    }
}

/// Parquet writer properties of every frame file of our episodes' layout: zstd (the PNG bytes as `codecs`
/// says), no dictionary or statistics on the image bytes, the `huggingface` key (unless `extra` has one: then
/// that, in its place) and any `extra` key-value pairs.
#[must_use]
pub fn writer_properties(codecs: PageCodecs, extra: Vec<(String, String)>) -> WriterProperties {
    frame_writer_properties(&[cols::IMAGE.to_owned()], codecs, extra)
}

/// [`writer_properties`] of a frame file whose image columns are `images` (a mapped dataset's
/// `observation.images.*`).
#[must_use]
pub fn frame_writer_properties(
    images: &[String],
    codecs: PageCodecs,
    mut extra: Vec<(String, String)>,
) -> WriterProperties {
    let hf = match extra
        .iter()
        .position(|(k, _)| k == cols::HUGGINGFACE_METADATA_KEY)
    {
        Some(i) => extra.remove(i).1,
        None => cols::huggingface_metadata(),
    };
    let mut kv = vec![parquet::file::metadata::KeyValue::new(
        cols::HUGGINGFACE_METADATA_KEY.to_owned(),
        hf,
    )];
    kv.extend(
        extra
            .into_iter()
            .map(|(k, v)| parquet::file::metadata::KeyValue::new(k, v)),
    );
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(codecs.zstd_level).unwrap_or_default(),
        ))
        .set_dictionary_enabled(false)
        .set_column_dictionary_enabled(ColumnPath::new(vec![cols::EPISODE_UID.to_owned()]), true);
    for image in images {
        let image_bytes = ColumnPath::new(vec![image.clone(), "bytes".to_owned()]);
        b = b
            .set_column_statistics_enabled(image_bytes.clone(), EnabledStatistics::None)
            .set_column_compression(
                image_bytes,
                codecs
                    .image_zstd_level
                    .map_or(Compression::UNCOMPRESSED, |l| {
                        Compression::ZSTD(ZstdLevel::try_new(l).unwrap_or_default())
                    }),
            );
    }
    b.set_max_row_group_row_count(None)
        .set_key_value_metadata(Some(kv))
        .build()
}

/// Writer properties of the small `meta/` tables (tasks, episodes): zstd at its default level.
#[must_use]
pub fn table_properties() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build()
}
