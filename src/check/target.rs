//! Check, the dataset under check: one `convert` or `merge` wrote (its `manifest.json` says what the frames
//! hold), or any other LeRobot v3 dataset — written by LeRobot, or by its tools from one of ours — described by
//! its `meta/info.json` alone. Either way the rules see the same [`Target`]: data files, fps, the frame schema
//! expected, the image columns and the float columns whose statistics are recomputed.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_schema::{DataType, Field, Schema};

use super::Rule;
use crate::convert::config::DEFAULT_MAX_FILE_BYTES;
use crate::dataset::DatasetError;
use crate::dataset::dir::{self, DatasetDir};
use crate::layout::columns::{float_list_type, image_type};
use crate::layout::info::InfoJson;
use crate::layout::{Manifest, Profile, profile};

/// The rules that need our `manifest.json` (or what only our writer promises), with the reason each is
/// skipped on a dataset without one.
pub(crate) const SKIPPED_WITHOUT_MANIFEST: [(Rule, &str); 3] = [
    (Rule::Manifest, "skipped: no manifest.json"),
    (
        Rule::Card,
        "skipped: no manifest.json (the README.md card with `configs:` is ours; LeRobot writes one only when it \
         pushes to the Hub)",
    ),
    (
        Rule::SplitAlignment,
        "skipped: no manifest.json (LeRobot's tools pack episodes of both splits into one file and renumber \
         them; the split is each episode's `split` in meta/episodes, train where it has none)",
    ),
];

/// What the rules check a dataset against.
#[derive(Debug)]
pub struct Target {
    pub root: PathBuf,
    /// Relative to `root`, in dataset order.
    pub data_files: Vec<String>,
    pub profile: Profile,
    pub fps: u32,
    /// Ours; `None` for another LeRobot dataset (the rules of [`SKIPPED_WITHOUT_MANIFEST`] are skipped).
    pub manifest: Option<Manifest>,
    /// The frame schema: ours in column order; another dataset's from its `info.json` features (order free).
    pub schema: Schema,
    /// Image columns and their (width, height).
    pub images: Vec<(String, (u32, u32))>,
    /// The `fixed_size_list<float32>` columns whose statistics `stats.json` has (ours: recomputed exactly).
    pub floats: Vec<String>,
    /// Data files are closed before this size (unless one episode alone is larger).
    pub max_file_bytes: u64,
}

impl Target {
    /// Ours, from its manifest.
    #[must_use]
    pub fn ours(ds: DatasetDir) -> Target {
        let m = ds.manifest;
        let layout = &m.layout;
        Target {
            profile: m.profile,
            fps: m.fps,
            schema: layout.arrow_schema(),
            images: layout
                .image_columns()
                .into_iter()
                .map(|(c, h, w)| (c, (w, h)))
                .collect(),
            floats: layout.float_columns().into_iter().map(|c| c.0).collect(),
            max_file_bytes: m
                .config
                .settings()
                .max_file_bytes
                .unwrap_or(DEFAULT_MAX_FILE_BYTES),
            root: ds.root,
            data_files: ds.data_files,
            manifest: Some(m),
        }
    }

    /// Any LeRobot v3 dataset at `root`, from its `meta/info.json`; the error says why it is not one.
    pub fn lerobot(root: &Path) -> Result<Target, DatasetError> {
        let info: InfoJson = dir::read_json(&root.join(profile::INFO))?;
        let data_files = dir::list_data_files(root, Profile::Lerobot)?;
        let mut fields = Vec::new();
        let mut images = Vec::new();
        let mut floats = Vec::new();
        for (name, f) in &info.features {
            let scalar = f.shape.len() == 1 && f.shape[0] == 1;
            let ty = match f.dtype.as_str() {
                "image" => {
                    let (h, w) = match f.shape.as_slice() {
                        [h, w, ..] => (*h as u32, *w as u32),
                        _ => (0, 0),
                    };
                    images.push((name.clone(), (w, h)));
                    Some(image_type())
                }
                // Videos are in MP4 files, not in the frames.
                "video" => None,
                "string" => Some(DataType::Utf8),
                dtype => {
                    let item = match dtype {
                        "float32" => DataType::Float32,
                        "float64" => DataType::Float64,
                        "int64" => DataType::Int64,
                        "bool" => DataType::Boolean,
                        // Not a LeRobot dtype: the `info` rule names it; no column type is expected.
                        _ => DataType::Null,
                    };
                    if scalar || item == DataType::Null {
                        Some(item)
                    } else if f.shape.len() == 1 {
                        if item == DataType::Float32 {
                            floats.push(name.clone());
                            Some(float_list_type(f.shape[0]))
                        } else {
                            Some(DataType::FixedSizeList(
                                Arc::new(Field::new("item", item, true)),
                                f.shape[0] as i32,
                            ))
                        }
                    } else {
                        // Multi-dimensional features (Hugging Face Array2D…): the column must exist.
                        Some(DataType::Null)
                    }
                }
            };
            if let Some(ty) = ty {
                fields.push(Field::new(name, ty, true));
            }
        }
        Ok(Target {
            root: root.to_owned(),
            data_files,
            profile: Profile::Lerobot,
            fps: info.fps,
            manifest: None,
            schema: Schema::new(fields),
            images,
            floats,
            max_file_bytes: info.data_files_size_in_mb.max(1) * 1024 * 1024,
        })
    }

    /// Whether `convert` or `merge` wrote it (it has our manifest).
    #[must_use]
    pub(crate) fn is_ours(&self) -> bool {
        self.manifest.is_some()
    }

    /// The episodes table path (LeRobot and arrow profiles).
    #[must_use]
    pub(crate) fn episodes_table(&self) -> PathBuf {
        self.root.join(self.profile.episodes_table())
    }
}

/// Whether a column of type `got` holds what a feature of type `want` describes: list item names and
/// nullability aside (pyarrow names them `element`, we `item`), nested types compared the same way; a `Null`
/// want accepts any column.
#[must_use]
pub(crate) fn same_type(got: &DataType, want: &DataType) -> bool {
    match (got, want) {
        (_, DataType::Null)
        | (DataType::LargeUtf8 | DataType::Utf8View, DataType::Utf8)
        | (DataType::LargeBinary | DataType::BinaryView, DataType::Binary) => true,
        (DataType::FixedSizeList(a, n), DataType::FixedSizeList(b, m)) => {
            n == m && same_type(a.data_type(), b.data_type())
        }
        (
            DataType::List(a) | DataType::LargeList(a),
            DataType::List(b) | DataType::LargeList(b),
        ) => same_type(a.data_type(), b.data_type()),
        (DataType::Struct(a), DataType::Struct(b)) => {
            a.len() == b.len()
                && a.iter()
                    .zip(b.iter())
                    .all(|(x, y)| x.name() == y.name() && same_type(x.data_type(), y.data_type()))
        }
        _ => got == want,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn types_compare_without_item_names() {
        let element =
            DataType::FixedSizeList(Arc::new(Field::new("element", DataType::Float32, false)), 3);
        assert!(same_type(&element, &float_list_type(3)));
        assert!(!same_type(&element, &float_list_type(4)));
        assert!(!same_type(&DataType::Float64, &DataType::Float32));
        assert!(same_type(&image_type(), &image_type()));
        assert!(same_type(&DataType::Int64, &DataType::Null));
    }
}
