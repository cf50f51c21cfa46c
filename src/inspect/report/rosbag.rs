//! Inspect, rosbag2: the reports of the MCAP files of one directory + its `metadata.yaml` (rosbag2's own bag
//! description) → a [`BagReport`]: the bag as a whole (files in order, total messages, time span, topics with
//! their types), and where the description and the files disagree.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::InspectReport;

/// File name of rosbag2's bag description.
pub(crate) const METADATA_YAML: &str = "metadata.yaml";

#[derive(Debug, Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: Metadata,
}

#[derive(Debug, Deserialize)]
struct Nanoseconds {
    nanoseconds: u64,
}

#[derive(Debug, Deserialize)]
struct SinceEpoch {
    nanoseconds_since_epoch: u64,
}

#[derive(Debug, Deserialize)]
struct Metadata {
    #[serde(default)]
    version: Option<u64>,
    #[serde(default)]
    storage_identifier: Option<String>,
    #[serde(default)]
    duration: Option<Nanoseconds>,
    #[serde(default)]
    starting_time: Option<SinceEpoch>,
    #[serde(default)]
    message_count: Option<u64>,
    #[serde(default)]
    topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    files: Vec<FileEntry>,
    #[serde(default)]
    ros_distro: Option<String>,
    #[serde(default)]
    compression_format: Option<String>,
}

#[derive(Debug, Deserialize)]
struct TopicWithCount {
    topic_metadata: TopicMetadata,
    #[serde(default)]
    message_count: u64,
}

#[derive(Debug, Deserialize)]
struct TopicMetadata {
    name: String,
    #[serde(rename = "type")]
    type_name: String,
    #[serde(default)]
    serialization_format: String,
}

#[derive(Debug, Deserialize)]
struct FileEntry {
    path: String,
    #[serde(default)]
    message_count: Option<u64>,
}

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BagTopic {
    pub name: String,
    /// The message type as `metadata.yaml` names it (`sensor_msgs/msg/Image`).
    pub type_name: String,
    pub serialization_format: String,
    /// What `metadata.yaml` says.
    pub message_count: u64,
    /// What the files hold (summed over them), where they say.
    pub messages_in_files: Option<u64>,
}

/// One file of a bag, in the bag's order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BagFile {
    /// Relative to the bag directory.
    pub path: String,
    /// What `metadata.yaml` says.
    pub message_count: Option<u64>,
    /// What the file holds (`None` when it is missing or could not be read).
    pub messages_in_file: Option<u64>,
}

/// A rosbag2 directory as a whole.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BagReport {
    pub path: PathBuf,
    pub version: Option<u64>,
    pub storage_identifier: Option<String>,
    pub ros_distro: Option<String>,
    pub compression_format: Option<String>,
    /// What `metadata.yaml` says.
    pub message_count: Option<u64>,
    pub starting_time_ns: Option<u64>,
    pub duration_ns: Option<u64>,
    /// Summed over the files read.
    pub messages_in_files: u64,
    /// From the first message to the last, over the files read.
    pub files_duration_ns: Option<u64>,
    pub files: Vec<BagFile>,
    pub topics: Vec<BagTopic>,
    /// Where `metadata.yaml` and the files disagree, or why it could not be read.
    pub problems: Vec<String>,
}

/// One report per directory of `files` that has a `metadata.yaml`, in path order.
pub(crate) fn bag_reports(files: &[InspectReport]) -> Vec<BagReport> {
    let mut dirs: BTreeMap<PathBuf, Vec<&InspectReport>> = BTreeMap::new();
    for r in files {
        if let Some(dir) = r.path.parent()
            && dir.join(METADATA_YAML).is_file()
        {
            dirs.entry(dir.to_owned()).or_default().push(r);
        }
    }
    dirs.into_iter()
        .map(|(dir, reports)| bag_report(&dir, &reports))
        .collect()
}

fn bag_report(dir: &Path, reports: &[&InspectReport]) -> BagReport {
    let yaml = dir.join(METADATA_YAML);
    let parsed = fs_err::read_to_string(&yaml)
        .map_err(|e| e.to_string())
        .and_then(|text| {
            serde_yaml_ng::from_str::<MetadataFile>(&text)
                .map_err(|e| format!("{} is not a rosbag2 bag description: {e}", yaml.display()))
        });
    let by_name: BTreeMap<String, &InspectReport> = reports
        .iter()
        .filter_map(|r| Some((r.path.file_name()?.to_string_lossy().into_owned(), *r)))
        .collect();
    let mut problems = Vec::new();
    let meta = match parsed {
        Ok(m) => Some(m.rosbag2_bagfile_information),
        Err(e) => {
            problems.push(e);
            None
        }
    };
    let mut files: Vec<BagFile> = Vec::new();
    if let Some(m) = &meta {
        let listed: Vec<(String, Option<u64>)> = if m.files.is_empty() {
            m.relative_file_paths
                .iter()
                .map(|p| (p.clone(), None))
                .collect()
        } else {
            m.files
                .iter()
                .map(|f| (f.path.clone(), f.message_count))
                .collect()
        };
        for (path, count) in listed {
            let name = Path::new(&path)
                .file_name()
                .map_or_else(|| path.clone(), |n| n.to_string_lossy().into_owned());
            let in_file = by_name.get(&name).and_then(|r| r.message_count);
            if !by_name.contains_key(&name) {
                problems.push(format!(
                    "{path} is listed in {METADATA_YAML} but was not read"
                ));
            }
            if let (Some(a), Some(b)) = (count, in_file)
                && a != b
            {
                problems.push(format!(
                    "{path}: {METADATA_YAML} says {a} messages, the file holds {b}"
                ));
            }
            files.push(BagFile {
                path,
                message_count: count,
                messages_in_file: in_file,
            });
        }
    }
    for (name, r) in &by_name {
        if !files.iter().any(|f| f.path.ends_with(name.as_str())) {
            if meta.is_some() {
                problems.push(format!(
                    "{name} is in the directory but not listed in {METADATA_YAML}"
                ));
            }
            files.push(BagFile {
                path: name.clone(),
                message_count: None,
                messages_in_file: r.message_count,
            });
        }
    }
    let messages_in_files = reports
        .iter()
        .map(|r| r.message_count.unwrap_or(0))
        .fold(0u64, u64::saturating_add);
    let start = reports.iter().filter_map(|r| r.message_start_time_ns).min();
    let end = reports.iter().filter_map(|r| r.message_end_time_ns).max();
    let mut topic_counts: BTreeMap<&str, Option<u64>> = BTreeMap::new();
    for r in reports {
        for c in &r.channels {
            let n = topic_counts.entry(c.topic.as_str()).or_insert(Some(0));
            *n = match (*n, c.message_count) {
                (Some(a), Some(b)) => Some(a.saturating_add(b)),
                _ => None,
            };
        }
    }
    let topics = meta.as_ref().map_or_else(Vec::new, |m| {
        let mut topics: Vec<BagTopic> = m
            .topics_with_message_count
            .iter()
            .map(|t| BagTopic {
                name: t.topic_metadata.name.clone(),
                type_name: t.topic_metadata.type_name.clone(),
                serialization_format: t.topic_metadata.serialization_format.clone(),
                message_count: t.message_count,
                messages_in_files: topic_counts
                    .get(t.topic_metadata.name.as_str())
                    .copied()
                    .flatten(),
            })
            .collect();
        topics.sort_by(|a, b| a.name.cmp(&b.name));
        topics
    });
    for t in &topics {
        if let Some(n) = t.messages_in_files
            && n != t.message_count
            && problems.iter().all(|p| !p.contains("not read"))
        {
            problems.push(format!(
                "topic {}: {METADATA_YAML} says {} messages, the files hold {n}",
                t.name, t.message_count
            ));
        }
    }
    if let Some(m) = &meta
        && let Some(count) = m.message_count
        && count != messages_in_files
        && files.iter().all(|f| f.messages_in_file.is_some())
    {
        problems.push(format!(
            "{METADATA_YAML} says {count} messages, the files hold {messages_in_files}"
        ));
    }
    BagReport {
        path: dir.to_owned(),
        version: meta.as_ref().and_then(|m| m.version),
        storage_identifier: meta.as_ref().and_then(|m| m.storage_identifier.clone()),
        ros_distro: meta
            .as_ref()
            .and_then(|m| m.ros_distro.clone())
            .filter(|d| !d.is_empty()),
        compression_format: meta
            .as_ref()
            .and_then(|m| m.compression_format.clone())
            .filter(|c| !c.is_empty()),
        message_count: meta.as_ref().and_then(|m| m.message_count),
        starting_time_ns: meta
            .as_ref()
            .and_then(|m| m.starting_time.as_ref())
            .map(|s| s.nanoseconds_since_epoch),
        duration_ns: meta
            .as_ref()
            .and_then(|m| m.duration.as_ref())
            .map(|d| d.nanoseconds),
        messages_in_files,
        files_duration_ns: start.zip(end).map(|(a, b)| b.saturating_sub(a)),
        files,
        topics,
        problems,
    }
}
