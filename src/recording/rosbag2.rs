//! Recording, rosbag2 bags: a directory with rosbag2's `metadata.yaml` → its MCAP files in the order the bag
//! description lists them (a recording split over several files is one recording in that order).
//!
//! Only what is needed to read the bag as one recording is parsed here (`relative_file_paths`, `files[].path`);
//! `inspect` reports the rest of the description.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// File name of rosbag2's bag description.
pub(crate) const METADATA_YAML: &str = "metadata.yaml";

/// Why a bag's files cannot be listed.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a rosbag2 bag description")]
    Yaml {
        path: PathBuf,
        #[source]
        source: serde_yaml_ng::Error,
    },
    #[error("{path} lists {file}, which is not a file in {dir}", dir = dir.display())]
    Missing {
        path: PathBuf,
        file: String,
        dir: PathBuf,
    },
    #[error(
        "{path} lists {file}, which is not an MCAP file (rosbag2 file compression and SQLite storage are not read)"
    )]
    NotMcap { path: PathBuf, file: String },
    #[error("{path} lists no files and {dir} holds no *.mcap file", dir = dir.display())]
    Empty { path: PathBuf, dir: PathBuf },
}

#[derive(Debug, Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: Listing,
}

#[derive(Debug, Deserialize)]
struct Listing {
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    files: Vec<FileEntry>,
}

#[derive(Debug, Deserialize)]
struct FileEntry {
    path: String,
}

/// Whether `dir` is a rosbag2 bag (a directory holding a `metadata.yaml`).
#[must_use]
pub fn is_bag(dir: &Path) -> bool {
    dir.is_dir() && dir.join(METADATA_YAML).is_file()
}

/// The MCAP files of the bag in `dir`, in the order its `metadata.yaml` lists them (`relative_file_paths`,
/// else `files[].path`; each relative to `dir`). A description that lists no file gives the directory's
/// `*.mcap` files in name order. A listed file that is absent, or that is not MCAP, is an error.
pub fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    let yaml = dir.join(METADATA_YAML);
    let text = fs_err::read_to_string(&yaml).map_err(|source| BagError::Io {
        path: yaml.clone(),
        source,
    })?;
    let meta: MetadataFile = serde_yaml_ng::from_str(&text).map_err(|source| BagError::Yaml {
        path: yaml.clone(),
        source,
    })?;
    let listing = meta.rosbag2_bagfile_information;
    let listed: Vec<String> = if listing.relative_file_paths.is_empty() {
        listing.files.into_iter().map(|f| f.path).collect()
    } else {
        listing.relative_file_paths
    };
    let mut out = Vec::with_capacity(listed.len());
    for file in listed {
        // rosbag2 before Humble wrote paths with the bag directory in front: take the name in `dir`.
        let direct = dir.join(&file);
        let path = if direct.is_file() {
            direct
        } else {
            match Path::new(&file).file_name().map(|n| dir.join(n)) {
                Some(p) if p.is_file() => p,
                _ => {
                    return Err(BagError::Missing {
                        path: yaml,
                        file,
                        dir: dir.to_owned(),
                    });
                }
            }
        };
        if path.extension().is_none_or(|e| e != "mcap") {
            return Err(BagError::NotMcap { path: yaml, file });
        }
        if !out.contains(&path) {
            out.push(path);
        }
    }
    if out.is_empty() {
        let mut found: Vec<PathBuf> = fs_err::read_dir(dir)
            .map_err(|source| BagError::Io {
                path: dir.to_owned(),
                source,
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        found.sort();
        if found.is_empty() {
            return Err(BagError::Empty {
                path: yaml,
                dir: dir.to_owned(),
            });
        }
        out = found;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bag(files: &[&str], yaml: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for f in files {
            std::fs::write(dir.path().join(f), b"").unwrap();
        }
        std::fs::write(dir.path().join(METADATA_YAML), yaml).unwrap();
        dir
    }

    #[test]
    fn files_come_in_the_order_the_description_lists_them() {
        let d = bag(
            &["b_0.mcap", "a_1.mcap"],
            "rosbag2_bagfile_information:\n  relative_file_paths:\n  - b_0.mcap\n  - a_1.mcap\n",
        );
        let names: Vec<String> = bag_files(d.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["b_0.mcap", "a_1.mcap"]);
        // `files[].path` when `relative_file_paths` is absent; old paths with the bag directory in front.
        let d = bag(
            &["x_1.mcap", "x_0.mcap"],
            "rosbag2_bagfile_information:\n  files:\n  - path: x/x_1.mcap\n  - path: x/x_0.mcap\n",
        );
        let names: Vec<String> = bag_files(d.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["x_1.mcap", "x_0.mcap"]);
    }

    #[test]
    fn a_listed_file_that_is_absent_or_not_mcap_is_an_error() {
        let d = bag(
            &["a_0.mcap"],
            "rosbag2_bagfile_information:\n  relative_file_paths: [a_0.mcap, a_1.mcap]\n",
        );
        let e = bag_files(d.path()).unwrap_err().to_string();
        assert!(e.contains("lists a_1.mcap, which is not a file"), "{e}");
        let d = bag(
            &["a_0.db3"],
            "rosbag2_bagfile_information:\n  relative_file_paths: [a_0.db3]\n",
        );
        assert!(matches!(bag_files(d.path()), Err(BagError::NotMcap { .. })));
        let d = bag(&["z.mcap", "y.mcap"], "rosbag2_bagfile_information: {}\n");
        let names: Vec<String> = bag_files(d.path())
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["y.mcap", "z.mcap"]);
        let d = bag(&[], "not: [a bag\n");
        assert!(matches!(bag_files(d.path()), Err(BagError::Yaml { .. })));
    }
}
