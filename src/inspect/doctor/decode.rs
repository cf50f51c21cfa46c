//! Inspect, decode check (`doctor --decode`): one MCAP file → one problem per channel whose messages do not all
//! decode with the channel's schema (ROS 2 CDR and ROS 1 through [`crate::ros`], protobuf through the embedded
//! descriptor, JSON), at the first such message, with the byte offset in its payload where decoding stopped.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use mcap::read::ChannelAccumulator;
use mcap::records::Record;
use prost_reflect::{DynamicMessage, MessageDescriptor};

use crate::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, Location, McapFile, ScanOptions, ScanVisitor,
};
use crate::ros;

use super::super::InspectError;
use super::super::decode::{JSON, PROTOBUF, descriptor_of};
use super::{Check, Problem, Severity};

/// How the messages of one channel are checked.
enum Checker {
    Ros(Arc<Result<ros::Codec, String>>),
    Protobuf(Arc<Result<MessageDescriptor, String>>),
    Json,
    /// Encodings without a decoder here (raw bytes, unknown): not checked.
    Unchecked,
}

impl Checker {
    /// Why `data` does not decode, if it does not.
    fn check(&self, data: &[u8]) -> Option<String> {
        match self {
            Checker::Ros(codec) => match &**codec {
                Ok(c) => c.check(data).err().map(|e| e.to_string()),
                Err(e) => Some(e.clone()),
            },
            Checker::Protobuf(d) => match &**d {
                Ok(d) => DynamicMessage::decode(d.clone(), data)
                    .err()
                    .map(|e| format!("not a valid {} message: {e}", d.full_name())),
                Err(e) => Some(e.clone()),
            },
            Checker::Json => serde_json::from_slice::<serde::de::IgnoredAny>(data)
                .err()
                .map(|e| format!("not valid JSON: {e}")),
            Checker::Unchecked => None,
        }
    }
}

/// Messages of one channel.
struct ChannelTally {
    topic: String,
    schema: String,
    checked: u64,
    failed: u64,
    first: Option<(Location, String)>,
}

#[derive(Default)]
struct DecodeCheck {
    channels: ChannelAccumulator<'static>,
    checkers: HashMap<u16, Checker>,
    /// Codecs by schema id and message encoding, shared by channels.
    ros_codecs: HashMap<(u16, String), Arc<Result<ros::Codec, String>>>,
    descriptors: HashMap<u16, Arc<Result<MessageDescriptor, String>>>,
    tallies: BTreeMap<u16, ChannelTally>,
}

impl DecodeCheck {
    fn take(&mut self, at: Location, record: &Record<'_>) {
        match record {
            Record::Schema { header, data } => {
                let _ = self.channels.add_schema_from_slice(header.clone(), data);
            }
            Record::Channel(c) => {
                let _ = self.channels.add_channel(c.clone());
            }
            Record::Message { header, data } => self.message(at, header.channel_id, data),
            _ => {}
        }
    }

    fn checker(&mut self, id: u16) -> Option<&Checker> {
        if !self.checkers.contains_key(&id) {
            let channel = self.channels.get(id)?;
            let schema = channel.schema.as_deref();
            let encoding = channel.message_encoding.as_str();
            let checker = match schema {
                Some(s) if ros::is_ros_schema(&s.encoding) => Checker::Ros(
                    self.ros_codecs
                        .entry((s.id, encoding.to_owned()))
                        .or_insert_with(|| {
                            Arc::new(
                                ros::Codec::new(&s.name, &s.encoding, &s.data, encoding)
                                    .map_err(|e| format!("schema {} ({}): {e}", s.id, s.name)),
                            )
                        })
                        .clone(),
                ),
                Some(s) if encoding == PROTOBUF && s.encoding == PROTOBUF => Checker::Protobuf(
                    self.descriptors
                        .entry(s.id)
                        .or_insert_with(|| Arc::new(descriptor_of(s).map_err(|e| e.to_string())))
                        .clone(),
                ),
                _ if encoding == JSON => Checker::Json,
                _ => Checker::Unchecked,
            };
            self.tallies.insert(
                id,
                ChannelTally {
                    topic: channel.topic.clone(),
                    schema: schema.map_or_else(String::new, |s| s.name.clone()),
                    checked: 0,
                    failed: 0,
                    first: None,
                },
            );
            self.checkers.insert(id, checker);
        }
        self.checkers.get(&id)
    }

    fn message(&mut self, at: Location, channel_id: u16, data: &[u8]) {
        let Some(checker) = self.checker(channel_id) else {
            // A message on an unknown channel is doctor's own problem.
            return;
        };
        if matches!(checker, Checker::Unchecked) {
            return;
        }
        let error = checker.check(data);
        let tally = self
            .tallies
            .get_mut(&channel_id)
            .expect("invariant: a checker has a tally");
        tally.checked += 1;
        if let Some(e) = error {
            tally.failed += 1;
            tally.first.get_or_insert((at, e));
        }
    }
}

impl ScanVisitor for DecodeCheck {
    fn record(&mut self, offset: u64, _len: u64, record: &Record<'_>) {
        self.take(Location::file(offset), record);
    }

    fn chunk(&mut self, _info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        if !matches!(status, ChunkStatus::Bad(_)) {
            for item in items {
                self.take(item.at, &item.record);
            }
        }
    }

    fn damage(&mut self, _damage: &Damage) {}
}

/// One error per channel whose messages do not all decode, at its first such message.
pub(crate) fn decode_problems(path: &Path) -> Result<Vec<Problem>, InspectError> {
    let mut check = DecodeCheck::default();
    McapFile::open(path)?.scan(ScanOptions::STRICT, &mut check)?;
    Ok(check
        .tallies
        .into_iter()
        .filter_map(|(id, t)| {
            let (at, first) = t.first?;
            Some(Problem {
                severity: Severity::Error,
                check: Check::Decode,
                at: Some(at),
                message: format!(
                    "channel {id} `{}` ({}): {} of {} messages do not decode; the first: {first}",
                    t.topic, t.schema, t.failed, t.checked
                ),
            })
        })
        .collect())
}
