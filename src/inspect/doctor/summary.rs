//! inspect, doctor: the checks that need the whole file — message and chunk indexes, statistics,
//! attachment and metadata indexes, the footer, the summary's repeated records.

use std::collections::{BTreeMap, HashMap};

use crate::recording::reader::{Location, opcode_name};

use super::{Check, Doctor};

impl Doctor {
    /// Checks that need the whole file: indexes, statistics, footer.
    pub(super) fn finish(&mut self) {
        if let Some(chunk) = self.last_chunk {
            self.check_message_indexes_of(chunk);
        }
        self.check_chunk_indexes();
        self.check_statistics();
        self.check_attachment_and_metadata_indexes();
        self.check_footer();
        self.check_summary_repeats();
    }

    /// Compares the message index records after `chunk` with its messages, then forgets both (memory stays
    /// bounded by one chunk; only the index records' offsets are kept for the chunk index check).
    pub(super) fn check_message_indexes_of(&mut self, chunk: u64) {
        let actual = self.chunk_messages.remove(&chunk);
        let Some(indexes) = self.message_indexes.get_mut(&chunk) else {
            return;
        };
        let mut problems = Vec::new();
        if let Some(actual) = actual {
            for index in indexes.iter() {
                let mut expected: Vec<(u64, u64)> =
                    actual.get(&index.channel_id).cloned().unwrap_or_default();
                let mut got = index.entries.clone();
                expected.sort_unstable();
                got.sort_unstable();
                if expected != got {
                    problems.push((index.at, format!("message index for channel {} lists {} messages that do not match the {} in chunk at byte offset {chunk}", index.channel_id, got.len(), expected.len())));
                }
            }
        }
        for index in indexes.iter_mut() {
            index.entries = Vec::new();
        }
        for (at, message) in problems {
            self.error(Check::MessageIndex, Some(Location::file(at)), message);
        }
    }

    fn check_chunk_indexes(&mut self) {
        let chunks: HashMap<u64, &crate::inspect::census::ChunkSeen> =
            self.census.chunks.iter().map(|c| (c.offset, c)).collect();
        let mut problems = Vec::new();
        for (at, index) in &self.chunk_indexes {
            let Some(chunk) = chunks.get(&index.chunk_start_offset) else {
                problems.push((
                    *at,
                    format!(
                        "chunk index points to byte offset {}, where no chunk was read",
                        index.chunk_start_offset
                    ),
                ));
                continue;
            };
            if let Some(h) = &chunk.header {
                let agrees = index.chunk_length == chunk.record_len
                    && index.compression == h.compression
                    && index.compressed_size == h.compressed_size
                    && index.uncompressed_size == h.uncompressed_size
                    && index.message_start_time == h.message_start_time
                    && index.message_end_time == h.message_end_time;
                if !agrees {
                    problems.push((*at, format!("chunk index for the chunk at byte offset {} disagrees with the chunk's header", index.chunk_start_offset)));
                }
            }
            let listed: Vec<u64> = self
                .message_indexes
                .get(&index.chunk_start_offset)
                .map(|v| v.iter().map(|m| m.at).collect())
                .unwrap_or_default();
            for (channel, offset) in &index.message_index_offsets {
                if !listed.contains(offset) {
                    problems.push((*at, format!("chunk index says the message index of channel {channel} is at byte offset {offset}, where there is none")));
                }
            }
        }
        if !self.chunk_indexes.is_empty() {
            let indexed: Vec<u64> = self
                .chunk_indexes
                .iter()
                .map(|(_, i)| i.chunk_start_offset)
                .collect();
            for c in &self.census.chunks {
                if !indexed.contains(&c.offset) {
                    problems.push((c.offset, "chunk has no chunk index in the summary".into()));
                }
            }
        }
        for (at, message) in problems {
            self.error(Check::ChunkIndex, Some(Location::file(at)), message);
        }
    }

    fn check_statistics(&mut self) {
        let Some((at, s)) = self.statistics.clone() else {
            return;
        };
        let c = &self.census;
        let mut wrong = Vec::new();
        let mut cmp = |name: &str, said: u64, read: u64| {
            if said != read {
                wrong.push(format!("{name}: says {said}, read {read}"));
            }
        };
        cmp("message_count", s.message_count, c.message_count);
        cmp(
            "schema_count",
            u64::from(s.schema_count),
            c.schemas.len() as u64,
        );
        cmp(
            "channel_count",
            u64::from(s.channel_count),
            c.channels.len() as u64,
        );
        cmp(
            "attachment_count",
            u64::from(s.attachment_count),
            c.attachments.len() as u64,
        );
        cmp(
            "metadata_count",
            u64::from(s.metadata_count),
            c.metadata.len() as u64,
        );
        cmp(
            "chunk_count",
            u64::from(s.chunk_count),
            c.chunks.len() as u64,
        );
        if let Some((start, end)) = c.log_time_bounds_ns {
            cmp("message_start_time", s.message_start_time, start);
            cmp("message_end_time", s.message_end_time, end);
        }
        let read: BTreeMap<u16, u64> = c
            .per_channel
            .iter()
            .map(|(k, v)| (*k, v.message_count))
            .collect();
        let said: BTreeMap<u16, u64> = s
            .channel_message_counts
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(k, v)| (*k, *v))
            .collect();
        if said != read {
            wrong.push(format!(
                "channel_message_counts: says {said:?}, read {read:?}"
            ));
        }
        for w in wrong {
            self.error(
                Check::Statistics,
                Some(Location::file(at)),
                format!("statistics disagree with the data: {w}"),
            );
        }
    }

    fn check_attachment_and_metadata_indexes(&mut self) {
        let mut problems = Vec::new();
        for (at, index) in &self.attachment_indexes {
            match self.attachment_offsets.get(&index.offset) {
                Some((name, len)) if *name == index.name && *len == index.length => {}
                _ => problems.push((Check::Attachment, *at, format!("attachment index `{}` does not point to that attachment (byte offset {}, {} bytes)", index.name, index.offset, index.length))),
            }
        }
        for (at, index) in &self.metadata_indexes {
            match self.metadata_offsets.get(&index.offset) {
                Some((name, len)) if *name == index.name && *len == index.length => {}
                _ => problems.push((Check::MetadataIndex, *at, format!("metadata index `{}` does not point to that metadata record (byte offset {}, {} bytes)", index.name, index.offset, index.length))),
            }
        }
        for (check, at, message) in problems {
            self.error(check, Some(Location::file(at)), message);
        }
    }

    fn check_footer(&mut self) {
        let Some((at, footer)) = self.footer else {
            return;
        };
        let loc = Some(Location::file(at));
        let expected_start = self.summary_start.unwrap_or(0);
        if footer.summary_start != expected_start
            && !(footer.summary_start == 0 && self.summary_start.is_none())
        {
            self.error(Check::SummaryOffset, loc, format!("footer says the summary starts at byte offset {}, it starts at {expected_start}", footer.summary_start));
        }
        let first_offset_record = self.summary_offsets.first().map_or(0, |(o, _)| *o);
        if footer.summary_offset_start != first_offset_record {
            self.error(Check::SummaryOffset, loc, format!("footer says the summary offsets start at byte offset {}, they start at {first_offset_record}", footer.summary_offset_start));
        }
        let mut problems = Vec::new();
        for (o, s) in &self.summary_offsets {
            match self.summary_groups.get(&s.group_opcode) {
                Some(&(start, len)) if start == s.group_start && len == s.group_length => {}
                // An empty group (some writers, e.g. Python's, list those too).
                None if s.group_length == 0 => {}
                _ => problems.push((*o, format!("summary offset for {} records says {} bytes at byte offset {}, which is not where that group is", opcode_name(s.group_opcode), s.group_length, s.group_start))),
            }
        }
        for (o, m) in problems {
            self.error(Check::SummaryOffset, Some(Location::file(o)), m);
        }
    }

    fn check_summary_repeats(&mut self) {
        // The spec asks a schema to be in the data section before any channel that uses it, and a channel
        // before any message on it; one that nothing in the data section uses may be in the summary only
        // (rosbag2 lists every type it knows). Absent and used is an error, absent and unused a warning,
        // present but different an error.
        let mut problems = Vec::new();
        let mut summary_only = Vec::new();
        for (id, (name, encoding, data)) in &self.summary_schemas {
            match self.census.schemas.get(id) {
                Some(s) if s.name == *name && s.encoding == *encoding && s.data == *data => {}
                Some(_) => problems.push((
                    Check::SchemaIds,
                    format!("schema {id} of the summary differs from the data section's"),
                )),
                None => {
                    let users: Vec<u16> = self
                        .census
                        .channels
                        .iter()
                        .filter(|(_, c)| c.schema_id == *id)
                        .map(|(cid, _)| *cid)
                        .collect();
                    if users.is_empty() {
                        summary_only.push((
                            Check::SchemaIds,
                            format!("schema {id} ({name:?}) is in the summary only: no channel of the data section uses it, which the spec allows"),
                        ));
                    } else {
                        problems.push((
                            Check::SchemaIds,
                            format!("schema {id} ({name:?}) of the summary is absent from the data section, where channels {users:?} use it"),
                        ));
                    }
                }
            }
        }
        for (id, c) in &self.summary_channels {
            match self.census.channels.get(id) {
                Some(s)
                    if s.topic == c.topic
                        && s.schema_id == c.schema_id
                        && s.message_encoding == c.message_encoding
                        && s.metadata == c.metadata => {}
                Some(_) => problems.push((
                    Check::ChannelIds,
                    format!("channel {id} of the summary differs from the data section's"),
                )),
                None if self.census.per_channel.get(id).is_none_or(|n| n.message_count == 0) => {
                    summary_only.push((
                        Check::ChannelIds,
                        format!("channel {id} ({:?}) is in the summary only: no message of the data section is on it, which the spec allows", c.topic),
                    ));
                }
                None => problems.push((
                    Check::ChannelIds,
                    format!("channel {id} ({:?}) of the summary is absent from the data section, which has messages on it", c.topic),
                )),
            }
        }
        let at = self.summary_start.map(Location::file);
        for (check, m) in problems {
            self.error(check, at, m);
        }
        for (check, m) in summary_only {
            self.warn(check, at, m);
        }
    }
}
