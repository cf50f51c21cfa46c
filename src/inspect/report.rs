//! Inspect, report: one MCAP file → an [`InspectReport`] (what upstream `mcap info` prints, plus the episode
//! metadata and image frame sizes), from the summary when it is usable, else from a scan of the data section.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::ChunkIndex;
use mcap::sans_io::IndexedReaderOptions;
use mcap::sans_io::indexed_reader::ReadOrder;
use serde::{Deserialize, Serialize};

use crate::recording::reader::{Damage, McapFile, ReadError, ScanOptions, SummaryRead};
use crate::schema::topics::{EPISODE_METADATA_NAME, metadata_keys};

use super::InspectError;
use super::census::Census;
use super::decode::{Decoder, ImageInfo, image_info, is_image_schema};

pub(crate) mod rosbag;

/// How `inspect` runs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InspectConfig {
    /// Scan the data section even when the summary is usable.
    pub force_scan: bool,
}

/// Where the numbers of a report come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ReportSource {
    /// The summary section (statistics, indexes): constant time.
    Summary,
    /// A scan of the data section, because of `reason`.
    Scan { reason: String },
}

/// Chunks of one compression.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CodecStats {
    /// `zstd`, `lz4`, or `none`.
    pub compression: String,
    pub chunk_count: u64,
    pub compressed_bytes: u64,
    pub uncompressed_bytes: u64,
    /// Uncompressed / compressed.
    pub ratio: f64,
}

/// Sizes and time overlaps of the chunks.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ChunkStats {
    pub count: u64,
    pub min_uncompressed_bytes: u64,
    pub max_uncompressed_bytes: u64,
    pub mean_uncompressed_bytes: f64,
    /// Chunks whose log-time range starts before an earlier chunk's range ends.
    pub overlapping: u64,
    /// The most chunks whose log-time ranges cover one instant.
    pub max_concurrent: u64,
}

/// One row per channel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelRow {
    pub id: u16,
    pub topic: String,
    /// Unknown when the summary has no statistics.
    pub message_count: Option<u64>,
    /// Messages per second over the file's duration.
    pub rate_hz: Option<f64>,
    pub message_encoding: String,
    pub schema_id: u16,
    pub schema_name: Option<String>,
    pub schema_encoding: Option<String>,
    /// Frame size and encoding of the first frame, for image channels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image: Option<ImageInfo>,
    /// Why the first frame could not be described.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image_error: Option<String>,
}

/// An attachment.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AttachmentRow {
    pub name: String,
    pub media_type: String,
    pub log_time_ns: u64,
    pub data_bytes: u64,
}

/// What a snakefarm episode file says about how it was made (metadata record `snakefarm.episode`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeInfo {
    pub episode_uid: Option<String>,
    pub episode_index: Option<u64>,
    pub run_seed: Option<u64>,
    pub episode_seed: Option<u64>,
    pub fps: Option<f64>,
    pub snakefarm_version: Option<String>,
    /// The generation config, parsed from JSON (the raw string when it is not JSON).
    pub config: Option<serde_json::Value>,
    /// The values drawn for this episode by domain randomisation (`rand.*` keys), by key.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub drawn: BTreeMap<String, String>,
}

/// What is in one MCAP file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InspectReport {
    pub path: PathBuf,
    pub file_size_bytes: u64,
    pub source: ReportSource,
    pub library: Option<String>,
    pub profile: Option<String>,
    pub message_count: Option<u64>,
    pub message_start_time_ns: Option<u64>,
    pub message_end_time_ns: Option<u64>,
    pub duration_ns: Option<u64>,
    pub compression: Vec<CodecStats>,
    pub chunks: ChunkStats,
    pub channels: Vec<ChannelRow>,
    pub schema_count: u64,
    pub channel_count: u64,
    pub attachment_count: u64,
    pub metadata_count: u64,
    pub attachments: Vec<AttachmentRow>,
    /// Names of the metadata records, in file order.
    pub metadata_names: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episode: Option<EpisodeInfo>,
    /// Damage the scan met (empty when the summary was used).
    pub damage: Vec<Damage>,
}

/// Inspects one file.
pub fn inspect_file(path: &Path, config: &InspectConfig) -> Result<InspectReport, InspectError> {
    let mut file = McapFile::open(path)?;
    let summary_read = file.read_summary();
    let reason = match (&summary_read, config.force_scan) {
        (_, true) => Some("asked to scan".to_owned()),
        (Err(e), _) => Some(format!("summary unreadable: {}", error_chain(e))),
        (Ok(SummaryRead { footer: None, .. }), _) => Some("no footer".to_owned()),
        (Ok(SummaryRead { summary: None, .. }), _) => Some("no summary section".to_owned()),
        (
            Ok(SummaryRead {
                summary: Some(s), ..
            }),
            _,
        ) if s.stats.is_none() => Some("the summary has no statistics".to_owned()),
        (Ok(_), false) => None,
    };
    match (reason, summary_read) {
        (None, Ok(read)) => from_summary(&mut file, &read),
        (Some(reason), _) => from_scan(&mut file, reason),
        (None, Err(e)) => Err(e.into()),
    }
}

fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(inner) = source {
        s.push_str(": ");
        s.push_str(&inner.to_string());
        source = inner.source();
    }
    s
}

fn from_summary(file: &mut McapFile, read: &SummaryRead) -> Result<InspectReport, InspectError> {
    let summary = read
        .summary
        .as_ref()
        .expect("invariant: from_summary is called with a summary");
    let stats = summary
        .stats
        .as_ref()
        .expect("invariant: from_summary is called with statistics");
    let header = file.read_header()?;
    let duration_ns = (stats.message_count > 0)
        .then(|| stats.message_end_time - stats.message_start_time.min(stats.message_end_time));
    let mut decoder = Decoder::default();
    let mut channels: Vec<ChannelRow> = Vec::new();
    let mut ids: Vec<&u16> = summary.channels.keys().collect();
    ids.sort();
    for id in ids {
        let channel = &summary.channels[id];
        let count = stats.channel_message_counts.get(id).copied().unwrap_or(0);
        let mut row = ChannelRow {
            id: *id,
            topic: channel.topic.clone(),
            message_count: Some(count),
            rate_hz: rate_hz(count, duration_ns),
            message_encoding: channel.message_encoding.clone(),
            schema_id: channel.schema.as_ref().map_or(0, |s| s.id),
            schema_name: channel.schema.as_ref().map(|s| s.name.clone()),
            schema_encoding: channel.schema.as_ref().map(|s| s.encoding.clone()),
            image: None,
            image_error: None,
        };
        if let Some(schema) = channel
            .schema
            .as_ref()
            .filter(|s| is_image_schema(&s.name, &s.encoding))
            && count > 0
        {
            let mut first: Option<Vec<u8>> = None;
            let options = IndexedReaderOptions::new()
                .with_order(ReadOrder::File)
                .include_topics([channel.topic.clone()]);
            let result = file.indexed_messages(summary, options, |h, data| {
                if h.channel_id == *id {
                    first = Some(data.to_vec());
                    false
                } else {
                    true
                }
            });
            match (result, first) {
                (Ok(()), Some(data)) => match image_info(&mut decoder, schema, &data) {
                    Ok(info) => row.image = Some(info),
                    Err(e) => row.image_error = Some(error_chain(&e)),
                },
                (Ok(()), None) => {
                    row.image_error = Some("no message found through the index".into());
                }
                (Err(e), _) => row.image_error = Some(error_chain(&e)),
            }
        }
        channels.push(row);
    }
    let mut metadata_names = Vec::new();
    let mut episode = None;
    for index in &summary.metadata_indexes {
        metadata_names.push(index.name.clone());
        if index.name == EPISODE_METADATA_NAME && episode.is_none() {
            let metadata = file.read_metadata(index)?;
            episode = Some(episode_info(&metadata.metadata));
        }
    }
    Ok(InspectReport {
        path: file.path().to_owned(),
        file_size_bytes: file.len(),
        source: ReportSource::Summary,
        library: Some(header.library),
        profile: Some(header.profile),
        message_count: Some(stats.message_count),
        message_start_time_ns: (stats.message_count > 0).then_some(stats.message_start_time),
        message_end_time_ns: (stats.message_count > 0).then_some(stats.message_end_time),
        duration_ns,
        compression: codec_stats(summary.chunk_indexes.iter().map(|c| {
            (
                c.compression.as_str(),
                c.compressed_size,
                c.uncompressed_size,
            )
        })),
        chunks: chunk_stats(&summary.chunk_indexes),
        channels,
        schema_count: u64::from(stats.schema_count),
        channel_count: u64::from(stats.channel_count),
        attachment_count: u64::from(stats.attachment_count),
        metadata_count: u64::from(stats.metadata_count),
        attachments: summary
            .attachment_indexes
            .iter()
            .map(|a| AttachmentRow {
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                log_time_ns: a.log_time,
                data_bytes: a.data_size,
            })
            .collect(),
        metadata_names,
        episode,
        damage: Vec::new(),
    })
}

fn from_scan(file: &mut McapFile, reason: String) -> Result<InspectReport, InspectError> {
    let mut census = Census::default();
    file.scan(ScanOptions::STRICT, &mut census)?;
    let duration_ns = census.log_time_bounds_ns.map(|(a, b)| b - a);
    let mut decoder = Decoder::default();
    let channels = census
        .channels
        .iter()
        .map(|(id, c)| {
            let count = census.per_channel.get(id).map_or(0, |c| c.message_count);
            let schema = census.schemas.get(&c.schema_id);
            let mut row = ChannelRow {
                id: *id,
                topic: c.topic.clone(),
                message_count: Some(count),
                rate_hz: rate_hz(count, duration_ns),
                message_encoding: c.message_encoding.clone(),
                schema_id: c.schema_id,
                schema_name: schema.map(|s| s.name.clone()),
                schema_encoding: schema.map(|s| s.encoding.clone()),
                image: None,
                image_error: None,
            };
            if let (Some(s), Some(data)) = (schema, census.first_image_message.get(id)) {
                let schema = mcap::Schema {
                    id: c.schema_id,
                    name: s.name.clone(),
                    encoding: s.encoding.clone(),
                    data: std::borrow::Cow::Borrowed(&s.data),
                };
                match image_info(&mut decoder, &schema, data) {
                    Ok(info) => row.image = Some(info),
                    Err(e) => row.image_error = Some(error_chain(&e)),
                }
            }
            row
        })
        .collect();
    let episode = census
        .metadata
        .iter()
        .find(|m| m.name == EPISODE_METADATA_NAME)
        .map(|m| episode_info(&m.metadata));
    let chunk_indexes: Vec<ChunkIndex> = census
        .chunks
        .iter()
        .filter_map(|c| {
            let h = c.header.as_ref()?;
            Some(ChunkIndex {
                message_start_time: h.message_start_time,
                message_end_time: h.message_end_time,
                chunk_start_offset: c.offset,
                chunk_length: c.record_len,
                message_index_offsets: BTreeMap::new(),
                message_index_length: 0,
                compression: h.compression.clone(),
                compressed_size: h.compressed_size,
                uncompressed_size: h.uncompressed_size,
            })
        })
        .collect();
    Ok(InspectReport {
        path: file.path().to_owned(),
        file_size_bytes: file.len(),
        source: ReportSource::Scan { reason },
        library: census.header.as_ref().map(|h| h.library.clone()),
        profile: census.header.as_ref().map(|h| h.profile.clone()),
        message_count: Some(census.message_count),
        message_start_time_ns: census.log_time_bounds_ns.map(|b| b.0),
        message_end_time_ns: census.log_time_bounds_ns.map(|b| b.1),
        duration_ns,
        compression: codec_stats(chunk_indexes.iter().map(|c| {
            (
                c.compression.as_str(),
                c.compressed_size,
                c.uncompressed_size,
            )
        })),
        chunks: chunk_stats(&chunk_indexes),
        channels,
        schema_count: census.schemas.len() as u64,
        channel_count: census.channels.len() as u64,
        attachment_count: census.attachments.len() as u64,
        metadata_count: census.metadata.len() as u64,
        attachments: census
            .attachments
            .iter()
            .map(|a| AttachmentRow {
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                log_time_ns: a.log_time_ns,
                data_bytes: a.data_bytes,
            })
            .collect(),
        metadata_names: census.metadata.iter().map(|m| m.name.clone()).collect(),
        episode,
        damage: census.damage,
    })
}

fn rate_hz(count: u64, duration_ns: Option<u64>) -> Option<f64> {
    match duration_ns {
        Some(d) if d > 0 => Some(count as f64 / (d as f64 * 1e-9)),
        _ => None,
    }
}

/// Per-codec totals, sorted by codec name.
fn codec_stats<'a>(chunks: impl Iterator<Item = (&'a str, u64, u64)>) -> Vec<CodecStats> {
    let mut by: BTreeMap<String, (u64, u64, u64)> = BTreeMap::new();
    for (compression, compressed, uncompressed) in chunks {
        let name = if compression.is_empty() {
            "none"
        } else {
            compression
        };
        let e = by.entry(name.to_owned()).or_default();
        // Sizes come from the file: saturate rather than overflow on nonsense.
        e.0 += 1;
        e.1 = e.1.saturating_add(compressed);
        e.2 = e.2.saturating_add(uncompressed);
    }
    by.into_iter()
        .map(|(compression, (n, c, u))| CodecStats {
            compression,
            chunk_count: n,
            compressed_bytes: c,
            uncompressed_bytes: u,
            ratio: if c > 0 { u as f64 / c as f64 } else { 0.0 },
        })
        .collect()
}

/// Chunk sizes and log-time overlaps.
#[must_use]
pub(crate) fn chunk_stats(indexes: &[ChunkIndex]) -> ChunkStats {
    if indexes.is_empty() {
        return ChunkStats::default();
    }
    let sizes = indexes.iter().map(|c| c.uncompressed_size);
    let mut ranges: Vec<(u64, u64)> = indexes
        .iter()
        .map(|c| {
            (
                c.message_start_time,
                c.message_end_time.max(c.message_start_time),
            )
        })
        .collect();
    ranges.sort_unstable();
    let mut overlapping = 0;
    let mut max_end: Option<u64> = None;
    for &(start, end) in &ranges {
        if max_end.is_some_and(|m| start < m) {
            overlapping += 1;
        }
        max_end = Some(max_end.map_or(end, |m| m.max(end)));
    }
    // Sweep over range ends: +1 at a start, -1 after an end (closed ranges).
    let mut events: Vec<(u64, i8)> = Vec::with_capacity(ranges.len() * 2);
    for &(start, end) in &ranges {
        events.push((start, 0));
        events.push((end, 1));
    }
    events.sort_unstable();
    let (mut now, mut max_concurrent) = (0i64, 0i64);
    for (_, kind) in events {
        if kind == 0 {
            now += 1;
            max_concurrent = max_concurrent.max(now);
        } else {
            now -= 1;
        }
    }
    ChunkStats {
        count: indexes.len() as u64,
        min_uncompressed_bytes: sizes.clone().min().unwrap_or(0),
        max_uncompressed_bytes: sizes.clone().max().unwrap_or(0),
        mean_uncompressed_bytes: sizes.map(|s| s as f64).sum::<f64>() / indexes.len() as f64,
        overlapping,
        max_concurrent: max_concurrent as u64,
    }
}

fn episode_info(metadata: &BTreeMap<String, String>) -> EpisodeInfo {
    let get = |k: &str| metadata.get(k).cloned();
    let num = |k: &str| metadata.get(k).and_then(|v| v.parse::<u64>().ok());
    EpisodeInfo {
        episode_uid: get(metadata_keys::EPISODE_UID),
        episode_index: num(metadata_keys::EPISODE_INDEX),
        run_seed: num(metadata_keys::RUN_SEED),
        episode_seed: num(metadata_keys::EPISODE_SEED),
        fps: metadata
            .get(metadata_keys::FPS)
            .and_then(|v| v.parse::<f64>().ok()),
        snakefarm_version: get(metadata_keys::CRATE_VERSION),
        config: metadata.get(metadata_keys::CONFIG).map(|c| {
            serde_json::from_str(c).unwrap_or_else(|_| serde_json::Value::String(c.clone()))
        }),
        drawn: metadata
            .iter()
            .filter(|(k, _)| k.starts_with(crate::schema::drawn::PREFIX))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect(),
    }
}

/// Totals over several files.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct InspectTotal {
    pub file_count: u64,
    pub failed_file_count: u64,
    pub file_size_bytes: u64,
    pub message_count: u64,
    pub duration_ns: u64,
    pub attachment_count: u64,
    pub metadata_count: u64,
    /// Messages per topic over all files.
    pub topics: BTreeMap<String, u64>,
}

/// A file that could not be inspected.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct InspectFailure {
    pub path: PathBuf,
    pub error: String,
}

/// Reports of several files and their total.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InspectSet {
    pub files: Vec<InspectReport>,
    pub failures: Vec<InspectFailure>,
    pub total: InspectTotal,
    /// The rosbag2 bags among the files (directories with a `metadata.yaml`), each as a whole.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub bags: Vec<rosbag::BagReport>,
}

/// Inspects every file (in the order given), collecting failures instead of stopping at the first.
pub fn inspect_files(
    paths: &[PathBuf],
    config: &InspectConfig,
    mut on_done: impl FnMut(),
) -> InspectSet {
    let mut set = InspectSet {
        files: Vec::new(),
        failures: Vec::new(),
        total: InspectTotal::default(),
        bags: Vec::new(),
    };
    for path in paths {
        match inspect_file(path, config) {
            Ok(report) => {
                let t = &mut set.total;
                t.file_count += 1;
                // Counts come from the files' statistics: saturate rather than overflow on nonsense.
                t.file_size_bytes += report.file_size_bytes;
                t.message_count = t
                    .message_count
                    .saturating_add(report.message_count.unwrap_or(0));
                t.duration_ns = t
                    .duration_ns
                    .saturating_add(report.duration_ns.unwrap_or(0));
                t.attachment_count += report.attachment_count;
                t.metadata_count += report.metadata_count;
                for c in &report.channels {
                    let n = t.topics.entry(c.topic.clone()).or_default();
                    *n = n.saturating_add(c.message_count.unwrap_or(0));
                }
                set.files.push(report);
            }
            Err(e) => {
                set.total.failed_file_count += 1;
                set.failures.push(InspectFailure {
                    path: path.clone(),
                    error: error_chain(&e),
                });
            }
        }
        on_done();
    }
    set.bags = rosbag::bag_reports(&set.files);
    set
}

impl From<ReadError> for InspectError {
    fn from(e: ReadError) -> Self {
        InspectError::Read(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn index(start: u64, end: u64, size: u64) -> ChunkIndex {
        ChunkIndex {
            message_start_time: start,
            message_end_time: end,
            chunk_start_offset: 0,
            chunk_length: 0,
            message_index_offsets: BTreeMap::new(),
            message_index_length: 0,
            compression: "zstd".into(),
            compressed_size: size / 2,
            uncompressed_size: size,
        }
    }

    #[test]
    fn chunk_overlaps_and_sizes() {
        let s = chunk_stats(&[
            index(0, 10, 100),
            index(5, 20, 300),
            index(20, 30, 200),
            index(40, 50, 400),
        ]);
        assert_eq!(s.count, 4);
        assert_eq!(
            (s.min_uncompressed_bytes, s.max_uncompressed_bytes),
            (100, 400)
        );
        assert!((s.mean_uncompressed_bytes - 250.0).abs() < 1e-9);
        // [5,20] starts inside [0,10]; [20,30] starts exactly at 20 where [5,20] ends: not counted.
        assert_eq!(s.overlapping, 1);
        // At t=20 both [5,20] and [20,30] cover the instant.
        assert_eq!(s.max_concurrent, 2);
    }

    #[test]
    fn codecs_are_grouped_and_empty_is_none() {
        let v = codec_stats([("zstd", 10, 40), ("", 5, 5), ("zstd", 10, 20)].into_iter());
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].compression, "none");
        assert_eq!(v[1].chunk_count, 2);
        assert!((v[1].ratio - 3.0).abs() < 1e-12);
    }

    #[test]
    fn rates_need_a_duration() {
        assert_eq!(rate_hz(10, Some(2_000_000_000)), Some(5.0));
        assert_eq!(rate_hz(10, Some(0)), None);
    }
}
