//! `convert` of a randomised run with several cameras: one `observation.images.<name>` feature per camera (in
//! `info.json`, `stats.json`, the frames and `meta/episodes` statistics), the drawn values of every episode as
//! typed `meta/episodes` columns equal to its MCAP metadata, `check` passing, and `check` catching a drawn
//! column of the wrong type.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::cast::AsArray as _;
use arrow_array::types::{Float64Type, UInt64Type};
use arrow_array::{Array as _, ArrayRef, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value;
use snakefarm::schema::drawn::{self, ValueType};

use crate::common::{run, run_ok, scratch};

const FRAMES: usize = 10;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp paths")
}

/// 3 randomised episodes × 10 frames at 48×32 with an overhead and a head camera.
fn generate(out: &Path) {
    run_ok([
        "generate",
        "--out",
        s(out),
        "--episodes",
        "3",
        "--frames-per-episode",
        &FRAMES.to_string(),
        "--width",
        "48",
        "--height",
        "32",
        "--seed",
        "9",
        "--randomise",
        "all",
        "--cameras",
        "overhead,head",
        "-q",
    ]);
}

fn read_table(path: &Path) -> RecordBatch {
    let file = std::fs::File::open(path).unwrap();
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap();
    let batches: Vec<RecordBatch> = reader.map(Result::unwrap).collect();
    arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap()
}

/// A key of a Parquet file's key-value metadata.
fn parquet_key(path: &Path, key: &str) -> String {
    let file = std::fs::File::open(path).unwrap();
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .unwrap()
        .iter()
        .find(|kv| kv.key == key)
        .and_then(|kv| kv.value.clone())
        .unwrap_or_else(|| panic!("no {key} in {}", path.display()))
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The `snakefarm.episode` metadata record of an MCAP file.
fn episode_metadata(path: &Path) -> BTreeMap<String, String> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "snakefarm.episode")
        .expect("an episode record");
    mcap::read::metadata(&bytes, index).unwrap().metadata
}

#[test]
fn cameras_become_image_features_and_drawn_values_land_in_meta_episodes() {
    let dir = scratch();
    let (runs, ds) = (dir.path().join("runs"), dir.path().join("ds"));
    generate(&runs);
    run_ok(["convert", s(&runs), "--out", s(&ds), "-q"]);

    // Two image features, no `observation.image`.
    let info = json(&ds.join("meta/info.json"));
    let features = info["features"].as_object().unwrap();
    assert!(!features.contains_key("observation.image"));
    for cam in ["observation.images.head", "observation.images.overhead"] {
        assert_eq!(features[cam]["dtype"], "image", "{cam}");
        assert_eq!(
            features[cam]["shape"],
            serde_json::json!([32, 48, 3]),
            "{cam}"
        );
    }
    let stats = json(&ds.join("meta/stats.json"));
    for cam in ["observation.images.head", "observation.images.overhead"] {
        assert_eq!(stats[cam]["mean"].as_array().unwrap().len(), 3, "{cam}");
    }

    // Every frame has both images, PNGs of the camera size, and the head camera sees something else.
    let manifest = json(&ds.join("manifest.json"));
    let mut frames = 0;
    let mut differ = 0;
    for f in manifest["files"].as_array().unwrap() {
        let path = ds.join(f["path"].as_str().unwrap());
        let b = read_table(&path);
        let hf: Value = serde_json::from_str(&parquet_key(&path, "huggingface")).unwrap();
        let png = |cam: &str| {
            let col = b.column_by_name(cam).unwrap().as_struct();
            assert_eq!(col.null_count(), 0);
            col.column_by_name("bytes")
                .unwrap()
                .as_binary::<i32>()
                .clone()
        };
        let (head, overhead) = (
            png("observation.images.head"),
            png("observation.images.overhead"),
        );
        for cam in ["observation.images.head", "observation.images.overhead"] {
            assert_eq!(hf["info"]["features"][cam]["_type"], "Image");
        }
        for r in 0..b.num_rows() {
            for bytes in [head.value(r), overhead.value(r)] {
                let img = image::load_from_memory(bytes).unwrap();
                assert_eq!((img.width(), img.height()), (48, 32));
            }
            differ += usize::from(head.value(r) != overhead.value(r));
        }
        frames += b.num_rows();
    }
    assert_eq!(frames as u64, manifest["total_frames"].as_u64().unwrap());
    assert_eq!(frames, 3 * FRAMES);
    assert_eq!(differ, frames);

    // meta/episodes: per-camera statistics, and every drawn value of each episode's recording, typed.
    let episodes = read_table(&ds.join("meta/episodes/chunk-000/file-000.parquet"));
    let schema = episodes.schema();
    for cam in ["observation.images.head", "observation.images.overhead"] {
        let count = episodes
            .column_by_name(&format!("stats/{cam}/count"))
            .unwrap()
            .as_list::<i32>()
            .value(0);
        assert_eq!(
            count
                .as_primitive::<arrow_array::types::Int64Type>()
                .value(0),
            1
        );
    }
    let sources = episodes
        .column_by_name("source")
        .unwrap()
        .as_string::<i32>();
    let mut keys_seen = 0;
    for row in 0..episodes.num_rows() {
        let metadata = episode_metadata(&runs.join(sources.value(row)));
        let drawn_keys: Vec<&String> = metadata
            .keys()
            .filter(|k| k.starts_with(drawn::PREFIX))
            .collect();
        assert!(drawn_keys.len() > 30, "{}", drawn_keys.len());
        for key in drawn_keys {
            let text = &metadata[key];
            let col = episodes
                .column_by_name(key)
                .unwrap_or_else(|| panic!("no column {key}"));
            assert!(col.is_valid(row), "{key} is null in row {row}");
            match drawn::value_type(key).unwrap() {
                ValueType::U64 => {
                    assert_eq!(col.data_type(), &DataType::UInt64, "{key}");
                    let v = col.as_primitive::<UInt64Type>().value(row);
                    assert_eq!(v, text.parse::<u64>().unwrap(), "{key}");
                }
                ValueType::F64 => {
                    assert_eq!(col.data_type(), &DataType::Float64, "{key}");
                    let v = col.as_primitive::<Float64Type>().value(row);
                    assert_eq!(v.to_bits(), text.parse::<f64>().unwrap().to_bits(), "{key}");
                }
                ValueType::Word => {
                    assert_eq!(col.data_type(), &DataType::Utf8, "{key}");
                    assert_eq!(col.as_string::<i32>().value(row), text, "{key}");
                }
            }
            keys_seen += 1;
        }
        // A distractor the episode did not draw is null, not a made-up value.
        let count: usize = metadata["rand.scene.distractor_count"].parse().unwrap();
        if let Ok(i) = schema.index_of(&format!("rand.scene.distractor.{count}.kind")) {
            assert!(episodes.column(i).is_null(row));
        }
    }
    assert!(keys_seen > 90);

    let out = run(["check", s(&ds), "-q"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );

    // A drawn column of the wrong type is caught.
    let path = ds.join("meta/episodes/chunk-000/file-000.parquet");
    let key = "rand.physics.link_mass_kg";
    let i = schema.index_of(key).unwrap();
    let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    fields[i] = Field::new(key, DataType::Utf8, true);
    let mut columns = episodes.columns().to_vec();
    let as_text: Vec<String> = columns[i]
        .as_primitive::<Float64Type>()
        .values()
        .iter()
        .map(ToString::to_string)
        .collect();
    columns[i] = Arc::new(StringArray::from(as_text)) as ArrayRef;
    let broken = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap();
    let mut w =
        ArrowWriter::try_new(std::fs::File::create(&path).unwrap(), broken.schema(), None).unwrap();
    w.write(&broken).unwrap();
    w.close().unwrap();
    let out = run(["check", s(&ds), "--json", "-q"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("drawn-value column rand.physics.link_mass_kg is Utf8, expected Float64"),
        "{text}"
    );
}

#[test]
fn a_fixed_arena_run_has_no_drawn_columns_and_one_image() {
    let dir = scratch();
    let (runs, ds) = (dir.path().join("runs"), dir.path().join("ds"));
    run_ok([
        "generate",
        "--out",
        s(&runs),
        "--episodes",
        "2",
        "--frames-per-episode",
        "4",
        "--width",
        "32",
        "--height",
        "32",
        "-q",
    ]);
    run_ok(["convert", s(&runs), "--out", s(&ds), "-q"]);
    let episodes = read_table(&ds.join("meta/episodes/chunk-000/file-000.parquet"));
    assert!(
        episodes
            .schema()
            .fields()
            .iter()
            .all(|f| !f.name().starts_with("rand.")),
    );
    let info = json(&ds.join("meta/info.json"));
    let images: Vec<&String> = info["features"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, f)| f["dtype"] == "image")
        .map(|(k, _)| k)
        .collect();
    assert_eq!(images, ["observation.image"]);
}

#[test]
fn print_mapping_shows_the_cameras_of_its_input_and_converts_to_the_same_dataset() {
    let dir = scratch();
    let runs = dir.path().join("runs");
    generate(&runs);
    let out = run_ok(["convert", s(&runs), "--print-mapping", "-q"]);
    let text = String::from_utf8(out.stdout).unwrap();
    for (feature, topic) in [
        ("observation.images.head", "/camera/head/image"),
        ("observation.images.overhead", "/camera/image"),
    ] {
        assert!(
            text.contains(&format!("[features.\"{feature}\"]\ntopic = \"{topic}\"\n")),
            "{text}"
        );
    }
    assert!(!text.contains("[features.\"observation.image\"]"), "{text}");
    assert_eq!(String::from_utf8_lossy(&out.stderr), "");
    // Without an input: our one camera.
    let one = String::from_utf8(run_ok(["convert", "--print-mapping"]).stdout).unwrap();
    assert!(
        one.contains("[features.\"observation.image\"]\ntopic = \"/camera/image\"\n"),
        "{one}"
    );
    assert!(!one.contains("observation.images."), "{one}");

    // The printed mapping gives the dataset a plain convert gives, byte for byte.
    let printed = dir.path().join("printed.toml");
    std::fs::write(&printed, &text).unwrap();
    // The same --out for both (the dataset records it).
    let out = dir.path().join("ds");
    let tree = crate::mapping::tree;
    run_ok(["convert", s(&runs), "--out", s(&out), "-q"]);
    let plain = tree(&out);
    std::fs::remove_dir_all(&out).unwrap();
    run_ok([
        "convert",
        s(&runs),
        "--out",
        s(&out),
        "--mapping",
        s(&printed),
        "-q",
    ]);
    assert!(plain.contains_key("meta/info.json"));
    crate::mapping::assert_same_tree(&plain, &tree(&out), "the printed mapping");
}

#[test]
fn print_mapping_warns_when_a_topics_file_s_cameras_are_not_in_name_order() {
    let dir = scratch();
    let topics = dir.path().join("topics.toml");
    std::fs::write(
        &topics,
        "image = \"/camera/image\"\npose = \"/snake/head_pose\"\n\
         [[cameras]]\nname = \"overhead\"\ntopic = \"/camera/image\"\n\
         [[cameras]]\nname = \"head\"\ntopic = \"/camera/head/image\"\n",
    )
    .unwrap();
    let out = run_ok(["convert", "--topics", s(&topics), "--print-mapping"]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("[features.\"observation.images.head\"]")
            && text.contains("[features.\"observation.images.overhead\"]"),
        "{text}"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(
            "the printed mapping puts the cameras in name order on the grid of /camera/image"
        ),
        "{err}"
    );
}
