//! Check, rules: every rule `check` knows, with the name printed beside each problem. The list is written once
//! (the macro below) so that [`Rule::ALL`] cannot miss a variant; `tests/it/check.rs` breaks each one.

use serde::Serialize;

macro_rules! rules {
    ($($(#[$doc:meta])* $variant:ident => $name:literal,)*) => {
        /// A rule of the dataset layout (`docs/dataset-format.md`, "What check checks").
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
        #[serde(rename_all = "kebab-case")]
        pub enum Rule {
            $($(#[$doc])* $variant,)*
        }

        impl Rule {
            /// Every rule, in declaration order.
            pub const ALL: &[Rule] = &[$(Rule::$variant,)*];

            /// The name printed with each problem (its serde name too).
            #[must_use]
            pub fn as_str(self) -> &'static str {
                match self {
                    $(Rule::$variant => $name,)*
                }
            }
        }
    };
}

rules! {
    /// The files of the profile exist and can be read.
    Layout => "layout",
    /// `README.md` has a `configs:` block listing exactly the data files of each split.
    Card => "card",
    /// `meta/info.json`: version, fps, path template, features (LeRobot dtypes), totals, splits.
    Info => "info",
    /// `meta/tasks.parquet` has the pandas index metadata (`index_columns: ["task"]`).
    Tasks => "tasks",
    /// The frame table's columns and types, and the `huggingface` key naming only the image column.
    Schema => "schema",
    /// Images are `struct<bytes, path>` PNGs of the layout's size that decode, path null.
    Image => "image",
    /// `index` contiguous over the dataset, `episode_index` 0..E-1, `frame_index` 0..len-1, `task_index` valid.
    Indices => "indices",
    /// `timestamp == frame_index / fps` exactly.
    Timestamp => "timestamp",
    /// No row group holds two episodes (an episode above the row group bytes goes on over row groups of its
    /// file), each row group below the viewer's size limit.
    RowGroups => "row-groups",
    /// Data files below the cap (unless one episode alone is larger).
    FileSize => "file-size",
    /// A file never mixes splits; train episodes come first.
    SplitAlignment => "split-alignment",
    /// No episode uid in two episodes or two splits.
    SplitLeak => "split-leak",
    /// `meta/episodes` agrees with the data.
    EpisodesMeta => "episodes-meta",
    /// `meta/stats.json` has every feature with the right shapes and the values of the train split.
    Stats => "stats",
    /// `manifest.json` agrees with the data.
    Manifest => "manifest",
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_serde_names_and_distinct() {
        let mut seen = std::collections::BTreeSet::new();
        for &r in Rule::ALL {
            assert_eq!(
                serde_json::to_value(r).unwrap(),
                serde_json::Value::from(r.as_str())
            );
            assert!(seen.insert(r.as_str()), "{r:?}");
        }
        assert_eq!(Rule::ALL.len(), 15);
    }
}
