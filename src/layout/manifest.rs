//! Layout, `manifest.json`: how a dataset was made (the verb's config, typed where a reader needs it) and what
//! is in it (counts per split, the join's counts, damaged inputs, every data file with its size). Written by
//! `convert` and `merge`, read by `check`, `merge` and the dataset reader. Fields: `docs/dataset-format.md`,
//! "manifest.json".

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::columns::FrameLayout;
use super::profile::Profile;
use super::split::Split;

/// What `manifest.json` holds: how the dataset was made and what is in it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub snakefarm_version: String,
    pub profile: Profile,
    pub fps: u32,
    pub layout: FrameLayout,
    pub config: RecordedConfig,
    pub total_frames: u64,
    pub total_episodes: u64,
    pub frames_per_split: BTreeMap<String, u64>,
    pub episodes_per_split: BTreeMap<String, u64>,
    pub counts: JoinCounts,
    pub damaged_inputs: Vec<(String, Damage)>,
    pub files: Vec<DataFile>,
}

/// A data file as written (an entry of `manifest.json` `files`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataFile {
    /// Relative to the dataset root, with `/`.
    pub path: String,
    pub split: Split,
    pub rows: u64,
    pub episodes: u64,
    pub bytes: u64,
}

/// Damage found in an input file (`manifest.json` `damaged_inputs`), read past by the salvage rules `recover`
/// uses: where the first damaged span starts, what it was, and every span with what it cost.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Damage {
    /// Where the first damaged span starts.
    pub offset: u64,
    /// The first damage, in the reader's words.
    pub error: String,
    /// Every damaged byte range and what it cost.
    #[serde(default)]
    pub spans: Vec<DamagedSpan>,
    /// Messages lost (in the spans, or without a channel), of every topic.
    #[serde(default)]
    pub messages_dropped: u64,
    /// Messages the input's statistics list beyond those read and those known to be lost.
    #[serde(default)]
    pub messages_unaccounted: u64,
    /// Messages of a wanted channel that were read but do not decode (skipped; the frames around them kept).
    #[serde(default)]
    pub messages_undecodable: u64,
}

impl Damage {
    /// Whether data was lost (not only an integrity check that failed with everything kept).
    #[must_use]
    pub fn dropped_anything(&self) -> bool {
        self.messages_dropped > 0
            || self.messages_unaccounted > 0
            || self.messages_undecodable > 0
            || self.spans.iter().any(|s| s.lost_data)
    }
}

/// One damaged byte range of an input, as `recover` reports it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DamagedSpan {
    /// First byte of the damaged record (or of the skipped bytes).
    pub start: u64,
    /// One past the last byte not read as trusted records (`start` for a fault that cost nothing).
    pub end: u64,
    /// The kind of damage, in snake case (`bad_chunk_crc`, `bad_record`, …).
    pub kind: String,
    /// The reader's own words.
    pub detail: String,
    /// Messages lost in the span.
    pub messages_dropped: u64,
    /// Messages kept from it (a chunk cut off by the end of the file, or one whose only fault is its CRC).
    pub messages_kept: u64,
    /// Whether data was lost here (not only an integrity check that failed).
    pub lost_data: bool,
}

/// What the as-of join did with the input frames (`manifest.json` `counts`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct JoinCounts {
    pub frames_in: u64,
    pub emitted: u64,
    /// A second frame in the same grid slot (camera faster than `--fps`): intended, not damage.
    pub resampled: u64,
    /// No value of some state stream at or before the frame within the tolerance: dropped (damage).
    pub no_state: u64,
    /// No frame at slot + horizon: not written (the end of a recording, or after a dropped frame).
    pub no_future: u64,
    /// In the gap between two pieces: intended.
    pub in_gap: u64,
    /// Rows that repeat the previous frame in an empty grid slot (upsampling); each also lands in one of the
    /// buckets above.
    #[serde(default)]
    pub held: u64,
    /// A mapping's grid frames before every stream of the episode had its first message: not written.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub lead_in: u64,
    /// A mapping's episodes shorter than `min_seconds`, dropped, and their frames.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub short_episodes: u64,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub short_frames: u64,
    /// A mapping's messages that arrived further out of time order than the reorder window: not used.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub late: u64,
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_zero(v: &u64) -> bool {
    *v == 0
}

impl JoinCounts {
    /// Adds another file's counts.
    pub fn add(&mut self, o: &JoinCounts) {
        self.frames_in += o.frames_in;
        self.emitted += o.emitted;
        self.resampled += o.resampled;
        self.no_state += o.no_state;
        self.no_future += o.no_future;
        self.in_gap += o.in_gap;
        self.held += o.held;
        self.lead_in += o.lead_in;
        self.short_episodes += o.short_episodes;
        self.short_frames += o.short_frames;
        self.late += o.late;
    }
}

/// The settings of the verb that made a dataset which its readers use: the data file cap, the split fraction,
/// the page codecs and the task. `convert` records its whole config, `merge` its own plus each input's
/// (`sources`); the keys below are common to both.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct DatasetSettings {
    /// Data files are closed before they pass this size.
    #[serde(default)]
    pub max_file_bytes: Option<u64>,
    /// The fraction of episodes (by uid hash) in validation; `None` when the verb did not record one.
    #[serde(default)]
    pub validation_fraction: Option<f64>,
    /// zstd level of the Parquet pages.
    #[serde(default)]
    pub zstd_level: Option<i32>,
    /// zstd level of the PNG bytes.
    #[serde(default, deserialize_with = "image_level")]
    pub image_zstd_level: ImageZstdLevel,
    /// Text of the single task.
    #[serde(default)]
    pub task: Option<String>,
}

/// The recorded `image_zstd_level`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ImageZstdLevel {
    /// No such key: a dataset older than it, whose PNG bytes were compressed at `zstd_level`.
    #[default]
    Absent,
    /// `null`: the PNG bytes are not compressed.
    Uncompressed,
    /// This zstd level.
    Zstd(i32),
}

fn image_level<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ImageZstdLevel, D::Error> {
    Ok(Option::<i32>::deserialize(d)?.map_or(ImageZstdLevel::Uncompressed, ImageZstdLevel::Zstd))
}

/// The `config` object of `manifest.json`: kept as it was read (so a merge records its inputs' configs byte for
/// byte), with the settings readers use parsed once, typed.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedConfig {
    raw: serde_json::Map<String, serde_json::Value>,
    settings: DatasetSettings,
}

impl RecordedConfig {
    /// Records a verb's config (any serializable struct or JSON object).
    ///
    /// # Panics
    /// If `config` does not serialize to a JSON object with well-typed settings (a bug of the verb).
    #[must_use]
    pub fn of(config: &impl Serialize) -> RecordedConfig {
        let value = serde_json::to_value(config).expect("invariant: the config serializes");
        RecordedConfig::from_value(value).expect("invariant: a verb's config is a JSON object")
    }

    /// Parses a JSON object.
    pub fn from_value(value: serde_json::Value) -> Result<RecordedConfig, serde_json::Error> {
        let settings = DatasetSettings::deserialize(&value)?;
        let serde_json::Value::Object(raw) = value else {
            return Err(serde::de::Error::custom("the config is not a JSON object"));
        };
        Ok(RecordedConfig { raw, settings })
    }

    /// The typed settings.
    #[must_use]
    pub fn settings(&self) -> &DatasetSettings {
        &self.settings
    }

    /// The config as recorded.
    #[must_use]
    pub fn to_value(&self) -> serde_json::Value {
        serde_json::Value::Object(self.raw.clone())
    }
}

impl Serialize for RecordedConfig {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.raw.serialize(s)
    }
}

impl<'de> Deserialize<'de> for RecordedConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let value = serde_json::Value::deserialize(d)?;
        RecordedConfig::from_value(value).map_err(serde::de::Error::custom)
    }
}

/// Frames per split, episodes per split (keyed by split name) and total frames of placed episodes.
#[must_use]
pub fn split_totals(
    episodes: &[super::episodes::EpisodeRow],
) -> (BTreeMap<String, u64>, BTreeMap<String, u64>, u64) {
    let mut frames_per_split = BTreeMap::new();
    let mut episodes_per_split = BTreeMap::new();
    for e in episodes {
        *frames_per_split
            .entry(e.split.as_str().to_owned())
            .or_insert(0) += e.length as u64;
        *episodes_per_split
            .entry(e.split.as_str().to_owned())
            .or_insert(0) += 1;
    }
    let frames = episodes.iter().map(|e| e.length as u64).sum();
    (frames_per_split, episodes_per_split, frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorded_config_keeps_its_bytes_and_types_its_settings() {
        let text = r#"{"zstd_level":3,"image_zstd_level":null,"task":"t","other":{"b":1,"a":[2]}}"#;
        let c: RecordedConfig = serde_json::from_str(text).unwrap();
        assert_eq!(c.settings().zstd_level, Some(3));
        assert_eq!(c.settings().image_zstd_level, ImageZstdLevel::Uncompressed);
        assert_eq!(c.settings().task.as_deref(), Some("t"));
        assert_eq!(c.settings().max_file_bytes, None);
        let back = serde_json::to_string(&c).unwrap();
        assert_eq!(
            back,
            r#"{"image_zstd_level":null,"other":{"a":[2],"b":1},"task":"t","zstd_level":3}"#
        );
        let old: RecordedConfig = serde_json::from_str(r#"{"zstd_level":1}"#).unwrap();
        assert_eq!(old.settings().image_zstd_level, ImageZstdLevel::Absent);
        assert!(serde_json::from_str::<RecordedConfig>(r#"{"zstd_level":"x"}"#).is_err());
        assert!(serde_json::from_str::<RecordedConfig>("[1]").is_err());
    }
}
