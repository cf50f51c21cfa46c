//! Conformance: our reader against the upstream MCAP conformance suite (`tests/fixtures/mcap-conformance`, or
//! `SNAKEFARM_CONFORMANCE_DIR`): every file in streamed mode, every indexed file in indexed mode, compared with
//! the expected JSON as the suite's README describes.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::IndexedReaderOptions;
use serde_json::{Value, json};
use snakefarm::recording::reader::{
    ChunkInfo, ChunkItem, ChunkStatus, Damage, McapFile, ScanOptions, ScanVisitor,
};

fn suite_dir() -> PathBuf {
    let dir = std::env::var_os("SNAKEFARM_CONFORMANCE_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mcap-conformance"),
        PathBuf::from,
    );
    assert!(
        dir.join("data").is_dir(),
        "the MCAP conformance suite is missing at {} (it ships in tests/fixtures/mcap-conformance; SNAKEFARM_CONFORMANCE_DIR overrides it)",
        dir.display()
    );
    dir
}

fn suite_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    for base in std::fs::read_dir(suite_dir().join("data")).unwrap() {
        let base = base.unwrap().path();
        for f in std::fs::read_dir(&base).unwrap() {
            let f = f.unwrap().path();
            if f.extension().is_some_and(|e| e == "mcap") {
                files.push(f);
            }
        }
    }
    files.sort();
    files
}

fn b2s(bytes: &[u8]) -> Vec<String> {
    bytes.iter().map(u8::to_string).collect()
}

fn m2s<K: ToString, V: ToString>(map: &BTreeMap<K, V>) -> BTreeMap<String, String> {
    map.iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// A record in the suite's JSON form.
fn as_json(rec: &Record<'_>) -> Value {
    let (name, fields) = match rec {
        Record::Header(h) => (
            "Header",
            json!([["library", h.library], ["profile", h.profile]]),
        ),
        Record::Footer(f) => (
            "Footer",
            json!([
                ["summary_crc", f.summary_crc.to_string()],
                ["summary_offset_start", f.summary_offset_start.to_string()],
                ["summary_start", f.summary_start.to_string()]
            ]),
        ),
        Record::Schema { header, data } => (
            "Schema",
            json!([
                ["data", b2s(data)],
                ["encoding", header.encoding],
                ["id", header.id.to_string()],
                ["name", header.name]
            ]),
        ),
        Record::Channel(c) => (
            "Channel",
            json!([
                ["id", c.id.to_string()],
                ["message_encoding", c.message_encoding],
                ["metadata", c.metadata],
                ["schema_id", c.schema_id.to_string()],
                ["topic", c.topic]
            ]),
        ),
        Record::Message { header, data } => (
            "Message",
            json!([
                ["channel_id", header.channel_id.to_string()],
                ["data", b2s(data)],
                ["log_time", header.log_time.to_string()],
                ["publish_time", header.publish_time.to_string()],
                ["sequence", header.sequence.to_string()]
            ]),
        ),
        Record::ChunkIndex(i) => (
            "ChunkIndex",
            json!([
                ["chunk_length", i.chunk_length.to_string()],
                ["chunk_start_offset", i.chunk_start_offset.to_string()],
                ["compressed_size", i.compressed_size.to_string()],
                ["compression", i.compression],
                ["message_end_time", i.message_end_time.to_string()],
                ["message_index_length", i.message_index_length.to_string()],
                ["message_index_offsets", m2s(&i.message_index_offsets)],
                ["message_start_time", i.message_start_time.to_string()],
                ["uncompressed_size", i.uncompressed_size.to_string()]
            ]),
        ),
        Record::Attachment { header, data, .. } => (
            "Attachment",
            json!([
                ["create_time", header.create_time.to_string()],
                ["data", b2s(data)],
                ["log_time", header.log_time.to_string()],
                ["media_type", header.media_type],
                ["name", header.name]
            ]),
        ),
        Record::AttachmentIndex(i) => (
            "AttachmentIndex",
            json!([
                ["create_time", i.create_time.to_string()],
                ["data_size", i.data_size.to_string()],
                ["length", i.length.to_string()],
                ["log_time", i.log_time.to_string()],
                ["media_type", i.media_type],
                ["name", i.name],
                ["offset", i.offset.to_string()]
            ]),
        ),
        Record::Statistics(s) => (
            "Statistics",
            json!([
                ["attachment_count", s.attachment_count.to_string()],
                ["channel_count", s.channel_count.to_string()],
                ["channel_message_counts", m2s(&s.channel_message_counts)],
                ["chunk_count", s.chunk_count.to_string()],
                ["message_count", s.message_count.to_string()],
                ["message_end_time", s.message_end_time.to_string()],
                ["message_start_time", s.message_start_time.to_string()],
                ["metadata_count", s.metadata_count.to_string()],
                ["schema_count", s.schema_count.to_string()]
            ]),
        ),
        Record::Metadata(m) => (
            "Metadata",
            json!([["metadata", m.metadata], ["name", m.name]]),
        ),
        Record::MetadataIndex(i) => (
            "MetadataIndex",
            json!([
                ["length", i.length.to_string()],
                ["name", i.name],
                ["offset", i.offset.to_string()]
            ]),
        ),
        Record::SummaryOffset(s) => (
            "SummaryOffset",
            json!([
                ["group_length", s.group_length.to_string()],
                ["group_opcode", s.group_opcode.to_string()],
                ["group_start", s.group_start.to_string()]
            ]),
        ),
        Record::DataEnd(d) => (
            "DataEnd",
            json!([["data_section_crc", d.data_section_crc.to_string()]]),
        ),
        Record::Chunk { .. } | Record::MessageIndex(_) | Record::Unknown { .. } => {
            panic!("not expected in the suite's JSON: opcode {}", rec.opcode())
        }
    };
    json!({ "type": name, "fields": fields })
}

/// Collects the streamed records: chunks replaced by their records, message indexes left out.
#[derive(Default)]
struct Streamed {
    records: Vec<Value>,
    damage: Vec<String>,
}

impl ScanVisitor for Streamed {
    fn record(&mut self, _offset: u64, _len: u64, record: &Record<'_>) {
        if !matches!(record, Record::MessageIndex(_)) {
            self.records.push(as_json(record));
        }
    }

    fn chunk(&mut self, info: &ChunkInfo, items: &[ChunkItem], status: &ChunkStatus) {
        if *status != ChunkStatus::Ok {
            self.damage
                .push(format!("chunk at {}: {status:?}", info.offset));
        }
        for item in items {
            self.records.push(as_json(&item.record));
        }
    }

    fn damage(&mut self, damage: &Damage) {
        self.damage.push(format!("{damage:?}"));
    }
}

fn expected(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path.with_extension("json")).unwrap()).unwrap()
}

#[test]
fn every_suite_file_reads_as_expected_in_streamed_mode() {
    let files = suite_files();
    assert_eq!(files.len(), 416, "the suite has 416 files");
    let mut failures = Vec::new();
    for path in &files {
        let mut file = McapFile::open(path).unwrap();
        let mut streamed = Streamed::default();
        let end = file.scan(ScanOptions::STRICT, &mut streamed).unwrap();
        let want = &expected(path)["records"];
        if !end.clean
            || !streamed.damage.is_empty()
            || Value::Array(streamed.records.clone()) != *want
        {
            failures.push(format!(
                "{}: clean={} damage={:?}",
                path.display(),
                end.clean,
                streamed.damage
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{}/{} files differ:\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
}

fn field<'a>(record: &'a Value, name: &str) -> &'a Value {
    record["fields"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f[0] == name)
        .map(|f| &f[1])
        .unwrap()
}

/// The indexed-mode expectation derived from the records, as the README says.
fn indexed_expectation(records: &[Value]) -> Value {
    let by_id = |kind: &str| {
        let mut m: BTreeMap<u64, Value> = BTreeMap::new();
        for r in records.iter().filter(|r| r["type"] == kind) {
            let id: u64 = field(r, "id").as_str().unwrap().parse().unwrap();
            m.entry(id).or_insert_with(|| r.clone());
        }
        m.into_values().collect::<Vec<_>>()
    };
    let mut messages: Vec<&Value> = records.iter().filter(|r| r["type"] == "Message").collect();
    messages.sort_by_key(|m| {
        field(m, "log_time")
            .as_str()
            .unwrap()
            .parse::<u64>()
            .unwrap()
    });
    let statistics: Vec<&Value> = records
        .iter()
        .filter(|r| r["type"] == "Statistics")
        .collect();
    json!({ "schemas": by_id("Schema"), "channels": by_id("Channel"), "messages": messages, "statistics": statistics })
}

#[test]
fn every_indexed_suite_file_reads_as_expected_in_indexed_mode() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for path in suite_files() {
        let want = expected(&path);
        let features: Vec<&str> = want["meta"]["variant"]["features"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f.as_str().unwrap())
            .collect();
        let records = want["records"].as_array().unwrap();
        let has_messages = records.iter().any(|r| r["type"] == "Message");
        if !has_messages
            || !["ch", "chx", "rch", "rsh"]
                .iter()
                .all(|f| features.contains(f))
        {
            continue;
        }
        checked += 1;
        let mut file = McapFile::open(&path).unwrap();
        let summary = file
            .read_summary()
            .unwrap()
            .summary
            .expect("indexed files have a summary");
        let mut messages = Vec::new();
        file.indexed_messages(&summary, IndexedReaderOptions::new(), |header, data| {
            messages.push(as_json(&Record::Message {
                header: *header,
                data: Cow::Borrowed(data),
            }));
            true
        })
        .unwrap();
        let mut schemas: Vec<_> = summary.schemas.values().collect();
        schemas.sort_by_key(|s| s.id);
        let mut channels: Vec<_> = summary.channels.values().collect();
        channels.sort_by_key(|c| c.id);
        let got = json!({
            "schemas": schemas.iter().map(|s| as_json(&Record::Schema {
                header: mcap::records::SchemaHeader { id: s.id, name: s.name.clone(), encoding: s.encoding.clone() },
                data: Cow::Borrowed(&s.data),
            })).collect::<Vec<_>>(),
            "channels": channels.iter().map(|c| as_json(&Record::Channel(mcap::records::Channel {
                id: c.id,
                schema_id: c.schema.as_ref().map_or(0, |s| s.id),
                topic: c.topic.clone(),
                message_encoding: c.message_encoding.clone(),
                metadata: c.metadata.clone(),
            }))).collect::<Vec<_>>(),
            "messages": messages,
            "statistics": summary.stats.iter().map(|s| as_json(&Record::Statistics(s.clone()))).collect::<Vec<_>>(),
        });
        if got != indexed_expectation(records) {
            failures.push(path.display().to_string());
        }
    }
    assert_eq!(checked, 32, "the suite has 32 indexed files with messages");
    assert!(
        failures.is_empty(),
        "{} files differ:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn doctor_finds_no_errors_in_the_suite() {
    let mut failures = Vec::new();
    for path in suite_files() {
        let report =
            snakefarm::inspect::doctor_file(&path, &snakefarm::inspect::DoctorConfig::default())
                .unwrap();
        if !report.is_healthy() {
            failures.push(format!("{}: {:?}", path.display(), report.problems));
        }
    }
    assert!(
        failures.is_empty(),
        "{} files:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
