//! `snakefarm convert`, `check` and `merge` through the binary: generated episodes → a dataset that passes
//! `check` in every profile; `check` catching each rule broken on purpose; merge of converted shards equal to one
//! conversion; damaged input (exit 3 + counts); a missing topic; no frame lost or duplicated (proptest).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use arrow_array::Array as _;
use arrow_array::cast::AsArray as _;
use arrow_array::types::Int64Type;
use arrow_array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use arrow_schema::Schema;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::properties::WriterProperties;
use proptest::prelude::*;
use serde_json::Value;

use snakefarm::check::Rule;

use crate::common::{copy_dir, run, run_ok, scratch};

const EPISODES: usize = 6;
const FRAMES: usize = 60;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp paths")
}

fn generate(out: &Path, extra: &[&str]) {
    let mut args = vec![
        "generate",
        "--out",
        s(out),
        "--episodes",
        "6",
        "--frames-per-episode",
        "60",
        "--width",
        "64",
        "--height",
        "64",
        "--seed",
        "5",
        "-q",
    ];
    args.extend_from_slice(extra);
    run_ok(args);
}

/// `convert` with the frame provenance columns (`episode_uid`, `sim_time_ns`), which these tests read the
/// rows by; `converted_datasets_pass_check_in_every_profile` also converts without them (the default).
fn convert(inputs: &[&Path], out: &Path, extra: &[&str]) -> Value {
    let mut args: Vec<&str> = vec!["convert"];
    args.extend(inputs.iter().map(|p| s(p)));
    args.extend(["--out", s(out), "-q", "--frame-provenance"]);
    args.extend_from_slice(extra);
    serde_json::from_slice(&run_ok(args).stdout).expect("convert prints JSON")
}

/// A fixture directory under Cargo's per-target scratch dir, made once per test binary run (cleared first).
fn fixture(name: &str, make: impl FnOnce(&Path)) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("convert-fixtures")
        .join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).unwrap();
    }
    std::fs::create_dir_all(dir.parent().unwrap()).unwrap();
    make(&dir);
    dir
}

/// Generated episodes shared by the tests.
fn raw() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| fixture("raw", |d| generate(d, &[])))
}

/// A converted dataset (lerobot, horizon 3) shared by the tests that only read it or copy it.
fn base() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        fixture("ds", |d| {
            convert(&[raw()], d, &["--horizons", "3"]);
        })
    })
}

fn check(root: &Path) -> (Option<i32>, Value, String) {
    let out = run(["check", s(root), "--json", "-q"]);
    let report: Value = serde_json::from_slice(&out.stdout).expect("check --json prints JSON");
    let text = String::from_utf8(run(["check", s(root), "-q"]).stdout).expect("utf-8");
    (out.status.code(), report, text)
}

/// Row groups of a Parquet file, each as one batch, and the file's Arrow schema (with its metadata).
fn read_groups(path: &Path) -> (Arc<Schema>, Vec<RecordBatch>) {
    let file = std::fs::File::open(path).unwrap();
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    let schema = builder.schema().clone();
    let groups = builder.metadata().num_row_groups();
    let batches = (0..groups)
        .map(|rg| {
            let file = std::fs::File::open(path).unwrap();
            let parts: Vec<RecordBatch> = ParquetRecordBatchReaderBuilder::try_new(file)
                .unwrap()
                .with_row_groups(vec![rg])
                .build()
                .unwrap()
                .map(Result::unwrap)
                .collect();
            arrow_select::concat::concat_batches(&parts[0].schema(), &parts).unwrap()
        })
        .collect();
    (schema, batches)
}

/// Writes `batches` as `path`, one row group per batch (or one in all when `one_group`).
fn write_groups(path: &Path, schema: &Arc<Schema>, batches: &[RecordBatch], one_group: bool) {
    let file = std::fs::File::create(path).unwrap();
    let props = WriterProperties::builder().build();
    let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props)).unwrap();
    for b in batches {
        let b = RecordBatch::try_new(schema.clone(), b.columns().to_vec()).unwrap();
        w.write(&b).unwrap();
        if !one_group {
            w.flush().unwrap();
        }
    }
    w.close().unwrap();
}

/// Replaces column `name` of a batch.
fn with_column(batch: &RecordBatch, name: &str, col: ArrayRef) -> RecordBatch {
    let mut cols = batch.columns().to_vec();
    cols[batch.schema().index_of(name).unwrap()] = col;
    RecordBatch::try_new(batch.schema(), cols).unwrap()
}

fn edit_json(path: &Path, f: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn i64s(batch: &RecordBatch, name: &str) -> Vec<i64> {
    batch
        .column_by_name(name)
        .unwrap()
        .as_primitive::<Int64Type>()
        .values()
        .to_vec()
}

/// All frame rows of a dataset: (episode_index, index, frame_index, uid, sim_time_ns) in file order.
fn rows(root: &Path) -> Vec<(i64, i64, i64, String, i64)> {
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("manifest.json")).unwrap())
            .unwrap();
    let mut out = Vec::new();
    for f in manifest["files"].as_array().unwrap() {
        let (_, groups) = read_groups(&root.join(f["path"].as_str().unwrap()));
        for b in groups {
            let uid = b.column_by_name("episode_uid").unwrap().as_string::<i32>();
            let (e, i, fr, t) = (
                i64s(&b, "episode_index"),
                i64s(&b, "index"),
                i64s(&b, "frame_index"),
                i64s(&b, "sim_time_ns"),
            );
            for r in 0..b.num_rows() {
                out.push((e[r], i[r], fr[r], uid.value(r).to_owned(), t[r]));
            }
        }
    }
    out
}

#[test]
fn converted_datasets_pass_check_in_every_profile() {
    let dir = scratch();
    for (profile, default) in [
        ("lerobot", false),
        ("hf", false),
        ("arrow", false),
        ("lerobot", true),
        ("arrow", true),
    ] {
        let out = dir.path().join(format!("{profile}-{default}"));
        let report = if default {
            // Without `--frame-provenance`: the uid is in meta/episodes only.
            let args = [
                "convert",
                s(raw()),
                "--out",
                s(&out),
                "-q",
                "--profile",
                profile,
                "--horizons",
                "3",
            ];
            serde_json::from_slice(&run_ok(args).stdout).unwrap()
        } else {
            convert(&[raw()], &out, &["--profile", profile, "--horizons", "3"])
        };
        // 6 episodes × 60 frames, minus 3 frames without a future per episode.
        assert_eq!(
            report["frames"],
            (EPISODES * (FRAMES - 3)) as u64,
            "{profile}"
        );
        assert_eq!(report["counts"]["no_future"], (EPISODES * 3) as u64);
        let (code, check, text) = check(&out);
        assert_eq!(code, Some(0), "{profile}: {text}");
        assert_eq!(check["problems"], serde_json::json!([]));
        assert_eq!(check["episodes"], EPISODES as u64);
        assert_eq!(check["frames"], report["frames"]);
        assert_eq!(check["profile"], profile);
    }
}

/// The quantiles of `stats.json` are summarised by the workers as they write the episodes that hash into train;
/// when the split assignment moves an episode (every uid hashed into one split), they come from the train files
/// read back. Either way they must be exactly the train files' quantiles (`check` only asks them to be close).
#[test]
fn stats_quantiles_are_the_train_files_whether_or_not_an_episode_moved() {
    use snakefarm::convert::split::provisional_split;
    use snakefarm::layout::Manifest;
    let dir = scratch();
    // 0.5: the six uids hash into both splits; 0.001: all into train, and one is moved to validation.
    for (fraction, moves) in [("0.5", false), ("0.001", true)] {
        let out = dir.path().join(format!("ds-{fraction}"));
        convert(&[raw()], &out, &["--validation-fraction", fraction]);
        let read = |f: &str| std::fs::read_to_string(out.join(f)).unwrap();
        let manifest: Manifest = serde_json::from_str(&read("manifest.json")).unwrap();
        let stats: Value = serde_json::from_str(&read("meta/stats.json")).unwrap();
        let (_, g) = read_groups(&out.join("meta/episodes/chunk-000/file-000.parquet"));
        let uid = g[0]
            .column_by_name("episode_uid")
            .unwrap()
            .as_string::<i32>();
        let split = g[0].column_by_name("split").unwrap().as_string::<i32>();
        let moved = (0..g[0].num_rows()).any(|r| {
            provisional_split(uid.value(r), fraction.parse().unwrap()).as_str() != split.value(r)
        });
        assert_eq!(moved, moves, "--validation-fraction {fraction}");
        let read_back = snakefarm::convert::readback::sketch_train_split(
            &out,
            &manifest.files,
            &manifest.layout,
        )
        .unwrap();
        let columns = manifest.layout.float_columns();
        assert!(columns.len() >= 3, "{columns:?}");
        for (name, _, _) in columns {
            let quantiles = read_back.quantiles(&name).unwrap();
            assert_eq!(quantiles.len(), 5);
            for (key, values) in quantiles {
                assert_eq!(
                    stats[&name][key],
                    serde_json::json!(values),
                    "--validation-fraction {fraction}: {name}.{key}"
                );
            }
        }
    }
}

/// A broken copy of the base dataset and the file `check` must name.
struct Breakage {
    file: &'static str,
    breaks: fn(&Path),
}

fn first_data(root: &Path) -> PathBuf {
    root.join("data/chunk-000/file-000.parquet")
}

fn rewrite_first_data(
    root: &Path,
    f: impl Fn(usize, &RecordBatch) -> RecordBatch,
    one_group: bool,
) {
    let path = first_data(root);
    let (schema, groups) = read_groups(&path);
    let groups: Vec<RecordBatch> = groups.iter().enumerate().map(|(i, b)| f(i, b)).collect();
    write_groups(&path, &schema, &groups, one_group);
}

/// The breakages of each rule `check` knows. The match is exhaustive: a rule added to `check` does not compile
/// here until it has its breakage.
#[allow(clippy::too_many_lines)]
fn breakages(rule: Rule) -> Vec<Breakage> {
    match rule {
        Rule::Card => vec![Breakage {
            file: "README.md",
            breaks: |root| {
                let text = std::fs::read_to_string(root.join("README.md")).unwrap();
                let body = text.split("\n---\n").nth(1).unwrap();
                std::fs::write(
                    root.join("README.md"),
                    format!("---\ntags:\n- LeRobot\n---\n{body}"),
                )
                .unwrap();
            },
        }],
        Rule::Tasks => vec![Breakage {
            file: "meta/tasks.parquet",
            breaks: |root| {
                let path = root.join("meta/tasks.parquet");
                let (schema, groups) = read_groups(&path);
                let plain = Arc::new(Schema::new(schema.fields().clone()));
                write_groups(&path, &plain, &groups, false);
            },
        }],
        Rule::Info => vec![Breakage {
            file: "meta/info.json",
            breaks: |root| {
                edit_json(&root.join("meta/info.json"), |v| {
                    v["features"]["observation.state"]["dtype"] = "float16".into();
                });
            },
        }],
        Rule::Timestamp => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| {
                rewrite_first_data(
                    root,
                    |_, b| {
                        let n = b.num_rows();
                        let ts: Vec<f32> = (0..n).map(|i| i as f32 * 0.05 + 1e-3).collect();
                        with_column(
                            b,
                            "timestamp",
                            Arc::new(arrow_array::Float32Array::from(ts)),
                        )
                    },
                    false,
                );
            },
        }],
        Rule::Indices => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| {
                rewrite_first_data(
                    root,
                    |i, b| {
                        if i != 1 {
                            return b.clone();
                        }
                        let idx: Vec<i64> = i64s(b, "index").iter().map(|x| x + 1).collect();
                        with_column(b, "index", Arc::new(Int64Array::from(idx)))
                    },
                    false,
                );
            },
        }],
        Rule::RowGroups => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| rewrite_first_data(root, |_, b| b.clone(), true),
        }],
        Rule::Schema => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| {
                let path = first_data(root);
                let (schema, groups) = read_groups(&path);
                let mut meta = schema.metadata().clone();
                meta.remove("huggingface");
                let schema = Arc::new(Schema::new_with_metadata(schema.fields().clone(), meta));
                write_groups(&path, &schema, &groups, false);
            },
        }],
        Rule::Image => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| {
                rewrite_first_data(
                    root,
                    |_, b| {
                        let img = b.column_by_name("observation.image").unwrap().as_struct();
                        let n = b.num_rows();
                        let bytes = arrow_array::BinaryArray::from_iter_values(
                            (0..n).map(|_| b"\xff\xd8\xff\xe0 a JPEG, not a PNG".as_slice()),
                        );
                        let s = arrow_array::StructArray::new(
                            img.fields().clone(),
                            vec![Arc::new(bytes), img.column(1).clone()],
                            None,
                        );
                        with_column(b, "observation.image", Arc::new(s))
                    },
                    false,
                );
            },
        }],
        Rule::FileSize => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| {
                edit_json(&root.join("manifest.json"), |v| {
                    v["config"]["max_file_bytes"] = 1000.into();
                });
            },
        }],
        Rule::SplitAlignment => vec![Breakage {
            file: "data/chunk-000/file-000.parquet",
            breaks: |root| {
                let path = root.join("meta/episodes/chunk-000/file-000.parquet");
                let (schema, groups) = read_groups(&path);
                let b = &groups[0];
                let split = b.column_by_name("split").unwrap().as_string::<i32>();
                let mut v: Vec<String> = (0..b.num_rows())
                    .map(|r| split.value(r).to_owned())
                    .collect();
                v[0] = "validation".into();
                let b = with_column(b, "split", Arc::new(StringArray::from(v)));
                write_groups(&path, &schema, &[b], false);
            },
        }],
        Rule::SplitLeak => vec![Breakage {
            file: "data/chunk-000/file-001.parquet",
            breaks: |root| {
                let train_uid = {
                    let (_, g) = read_groups(&first_data(root));
                    g[0].column_by_name("episode_uid")
                        .unwrap()
                        .as_string::<i32>()
                        .value(0)
                        .to_owned()
                };
                let path = root.join("data/chunk-000/file-001.parquet");
                let (schema, groups) = read_groups(&path);
                let groups: Vec<RecordBatch> = groups
                    .iter()
                    .enumerate()
                    .map(|(i, b)| {
                        if i > 0 {
                            return b.clone();
                        }
                        let uid = StringArray::from_iter_values(std::iter::repeat_n(
                            train_uid.as_str(),
                            b.num_rows(),
                        ));
                        with_column(b, "episode_uid", Arc::new(uid))
                    })
                    .collect();
                write_groups(&path, &schema, &groups, false);
            },
        }],
        Rule::EpisodesMeta => vec![Breakage {
            file: "meta/episodes/chunk-000/file-000.parquet",
            breaks: |root| {
                let path = root.join("meta/episodes/chunk-000/file-000.parquet");
                let (schema, groups) = read_groups(&path);
                let len: Vec<i64> = i64s(&groups[0], "length").iter().map(|l| l + 1).collect();
                let b = with_column(&groups[0], "length", Arc::new(Int64Array::from(len)));
                write_groups(&path, &schema, &[b], false);
            },
        }],
        Rule::Stats => vec![
            Breakage {
                file: "meta/stats.json",
                breaks: |root| {
                    edit_json(&root.join("meta/stats.json"), |v| {
                        let m = &mut v["observation.state"]["mean"][0];
                        *m = (m.as_f64().unwrap() + 0.5).into();
                    });
                },
            },
            Breakage {
                file: "meta/stats.json",
                breaks: |root| {
                    edit_json(&root.join("meta/stats.json"), |v| {
                        let q = &mut v["observation.state"]["q50"][1];
                        *q = (q.as_f64().unwrap() + 1e-3).into();
                    });
                },
            },
            Breakage {
                file: "meta/stats.json",
                breaks: |root| {
                    edit_json(&root.join("meta/stats.json"), |v| {
                        let q = &mut v["observation.image"]["q90"][2][0][0];
                        *q = (q.as_f64().unwrap() - 1.0 / 255.0).into();
                    });
                },
            },
            Breakage {
                file: "meta/stats.json",
                breaks: |root| {
                    edit_json(&root.join("meta/stats.json"), |v| {
                        v["observation.head_pose"]
                            .as_object_mut()
                            .unwrap()
                            .remove("q01");
                    });
                },
            },
        ],
        Rule::Manifest => vec![Breakage {
            file: "manifest.json",
            breaks: |root| {
                edit_json(&root.join("manifest.json"), |v| {
                    v["total_frames"] = (v["total_frames"].as_u64().unwrap() + 1).into();
                });
            },
        }],
        Rule::Layout => vec![Breakage {
            file: "meta/stats.json",
            breaks: |root| std::fs::remove_file(root.join("meta/stats.json")).unwrap(),
        }],
    }
}

#[test]
fn check_names_each_rule_broken_on_purpose_and_its_file() {
    let dir = scratch();
    for &rule in Rule::ALL {
        let list = breakages(rule);
        assert!(!list.is_empty(), "{rule:?} has no breakage");
        for (i, b) in list.iter().enumerate() {
            let copy = dir.path().join(format!("{}-{i}", rule.as_str()));
            copy_dir(base(), &copy);
            (b.breaks)(&copy);
            let (code, report, text) = check(&copy);
            assert_eq!(code, Some(1), "{rule:?}: check passed a broken copy");
            let problems = report["problems"].as_array().unwrap();
            assert!(
                problems
                    .iter()
                    .any(|p| p["rule"] == rule.as_str() && p["file"] == b.file),
                "{rule:?}: expected a problem in {}, got:\n{text}",
                b.file
            );
            assert!(
                text.contains(&format!("{}: [{}]", b.file, rule.as_str())),
                "{text}"
            );
        }
    }
}

/// An image whose PNG header is fine but whose data do not decode, in a frame the statistics do not sample
/// (`frame_index` 7; the stats decode every 50th): only decoding every image finds it, with its file and row.
#[test]
fn check_finds_undecodable_png_outside_stats_sample() {
    let dir = scratch();
    let copy = dir.path().join("undecodable");
    copy_dir(base(), &copy);
    rewrite_first_data(
        &copy,
        |g, b| {
            if g != 0 {
                return b.clone();
            }
            assert_eq!(i64s(b, "frame_index")[7], 7);
            let img = b.column_by_name("observation.image").unwrap().as_struct();
            let bytes = img.column(0).as_binary::<i32>();
            let mut broken = bytes.value(7)[..33].to_vec(); // signature + IHDR (size and CRC intact)
            broken.extend_from_slice(b"\0\0\0\x10IDATnot zlib data at all");
            let values: Vec<&[u8]> = (0..b.num_rows())
                .map(|r| {
                    if r == 7 {
                        broken.as_slice()
                    } else {
                        bytes.value(r)
                    }
                })
                .collect();
            let s = arrow_array::StructArray::new(
                img.fields().clone(),
                vec![
                    Arc::new(arrow_array::BinaryArray::from(values)),
                    img.column(1).clone(),
                ],
                None,
            );
            with_column(b, "observation.image", Arc::new(s))
        },
        false,
    );
    // The rewritten file has another size: list it, so that only the image can break a rule.
    let bytes = std::fs::metadata(first_data(&copy)).unwrap().len();
    edit_json(&copy.join("manifest.json"), |v| {
        for f in v["files"].as_array_mut().unwrap() {
            if f["path"] == "data/chunk-000/file-000.parquet" {
                f["bytes"] = bytes.into();
            }
        }
    });
    let (code, report, text) = check(&copy);
    assert_eq!(code, Some(1), "{text}");
    let problems = report["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 1, "{text}");
    assert_eq!(problems[0]["rule"], "image");
    assert_eq!(problems[0]["file"], "data/chunk-000/file-000.parquet");
    let detail = problems[0]["detail"].as_str().unwrap();
    assert!(
        detail.starts_with("row 7 (index 7): the PNG does not decode"),
        "{detail}"
    );
}

/// Issue 20: an episode seed above `i64::MAX` (about half of them: seeds are any `u64`) was written as null in
/// `meta/episodes`; every seed must be there as generated, in a `uint64` column.
#[test]
fn episode_seeds_above_i64_max_survive_into_meta_episodes() {
    let generated: Value =
        serde_json::from_str(&std::fs::read_to_string(raw().join("manifest.json")).unwrap())
            .unwrap();
    let want: BTreeMap<String, u64> = generated["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["episode_uid"].as_str().unwrap().to_owned(),
                e["episode_seed"].as_u64().unwrap(),
            )
        })
        .collect();
    assert!(
        want.values().any(|&s| s > i64::MAX as u64),
        "the fixture has no seed above i64::MAX: {want:?}"
    );
    let (_, g) = read_groups(&base().join("meta/episodes/chunk-000/file-000.parquet"));
    let uid = g[0]
        .column_by_name("episode_uid")
        .unwrap()
        .as_string::<i32>();
    let seed = g[0]
        .column_by_name("seed")
        .unwrap()
        .as_primitive::<arrow_array::types::UInt64Type>();
    let got: BTreeMap<String, u64> = (0..g[0].num_rows())
        .map(|r| {
            assert!(seed.is_valid(r), "row {r}: null seed");
            (uid.value(r).to_owned(), seed.value(r))
        })
        .collect();
    assert_eq!(got, want);
}

/// At 0.5 each shard holds a validation episode by its hash alone (seed 5: e000000 and e000001 hash below 0.5),
/// so the "at least one episode per split" rule never moves an episode and a shard's splits are the global ones.
const SHARD_FLAGS: &[&str] = &["--horizons", "3", "--validation-fraction", "0.5"];

#[test]
fn merge_of_converted_shards_equals_one_conversion() {
    let dir = scratch();
    let mut shard_dirs = Vec::new();
    for i in 0..2 {
        let raw = dir.path().join(format!("raw-{i}"));
        generate(
            &raw,
            &["--shard-index", &i.to_string(), "--shard-count", "2"],
        );
        let ds = dir.path().join(format!("ds-{i}"));
        convert(&[&raw], &ds, SHARD_FLAGS);
        shard_dirs.push((raw, ds));
    }
    // Every data file of the shards, to see that merging leaves its inputs as they were (the converter frees
    // its own temporary files as it copies them; a merge must never do that to its inputs).
    let data_files = |shards: &[(PathBuf, PathBuf)]| -> Vec<(PathBuf, Vec<u8>)> {
        let mut files = Vec::new();
        for (_, ds) in shards {
            for chunk in std::fs::read_dir(ds.join("data")).unwrap() {
                for f in std::fs::read_dir(chunk.unwrap().path()).unwrap() {
                    let path = f.unwrap().path();
                    let bytes = std::fs::read(&path).unwrap();
                    files.push((path, bytes));
                }
            }
        }
        files.sort();
        files
    };
    let before = data_files(&shard_dirs);
    let merged = dir.path().join("merged");
    let out = run_ok([
        "merge",
        s(&shard_dirs[0].1),
        s(&shard_dirs[1].1),
        "--out",
        s(&merged),
        "-q",
    ]);
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["episodes"], EPISODES as u64);
    assert!(!before.is_empty());
    assert!(
        data_files(&shard_dirs) == before,
        "merge changed an input's data files"
    );
    let once = dir.path().join("once");
    convert(&[&shard_dirs[0].0, &shard_dirs[1].0], &once, SHARD_FLAGS);
    let (code, _, text) = check(&merged);
    assert_eq!(code, Some(0), "{text}");
    // Same rows in the same order: renumbered episodes and indices, same uid → episode, same split per uid.
    let (rm, ro) = (rows(&merged), rows(&once));
    assert_eq!(rm.len(), EPISODES * (FRAMES - 3));
    assert!(rm == ro, "merged rows differ from one conversion's");
    assert_eq!(
        rm.iter().map(|r| r.1).collect::<Vec<_>>(),
        (0..rm.len() as i64).collect::<Vec<_>>()
    );
    let read = |root: &Path, f: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(root.join(f)).unwrap()).unwrap()
    };
    for f in ["meta/stats.json", "meta/info.json"] {
        assert_eq!(read(&merged, f), read(&once, f), "{f}");
    }
    let (mm, mo) = (read(&merged, "manifest.json"), read(&once, "manifest.json"));
    for key in [
        "total_frames",
        "total_episodes",
        "frames_per_split",
        "episodes_per_split",
        "counts",
    ] {
        assert_eq!(mm[key], mo[key], "{key}");
    }
    let episodes = |root: &Path| -> Vec<(i64, String, String)> {
        let (_, g) = read_groups(&root.join("meta/episodes/chunk-000/file-000.parquet"));
        let b = &g[0];
        let uid = b.column_by_name("episode_uid").unwrap().as_string::<i32>();
        let split = b.column_by_name("split").unwrap().as_string::<i32>();
        (0..b.num_rows())
            .map(|r| {
                (
                    i64s(b, "episode_index")[r],
                    uid.value(r).to_owned(),
                    split.value(r).to_owned(),
                )
            })
            .collect()
    };
    assert_eq!(episodes(&merged), episodes(&once));
    // The split of each uid is the one its shard had (each shard has both splits by hash alone here).
    let mut shard_split = BTreeMap::new();
    for (_, ds) in &shard_dirs {
        for (_, uid, split) in episodes(ds) {
            shard_split.insert(uid, split);
        }
    }
    for (_, uid, split) in episodes(&merged) {
        assert_eq!(shard_split[&uid], split);
    }
}

#[test]
fn merge_of_one_episode_shards_still_has_both_splits() {
    let dir = scratch();
    let mut shards = Vec::new();
    let mut raws = Vec::new();
    for i in 0..2 {
        let raw = dir.path().join(format!("raw-{i}"));
        run_ok([
            "generate",
            "--out",
            s(&raw),
            "--episodes",
            "2",
            "--shard-index",
            &i.to_string(),
            "--shard-count",
            "2",
            "--frames-per-episode",
            "30",
            "--width",
            "32",
            "--height",
            "32",
            "--seed",
            "5",
            "-q",
        ]);
        let ds = dir.path().join(format!("ds-{i}"));
        let report = convert(&[&raw], &ds, &[]);
        assert_eq!(report["episodes"], 1);
        shards.push(ds);
        raws.push(raw);
    }
    let merged = dir.path().join("merged");
    run_ok([
        "merge",
        s(&shards[0]),
        s(&shards[1]),
        "--out",
        s(&merged),
        "-q",
    ]);
    let (code, _, text) = check(&merged);
    assert_eq!(code, Some(0), "{text}");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(merged.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["episodes_per_split"]["train"], 1, "{manifest}");
    assert_eq!(
        manifest["episodes_per_split"]["validation"], 1,
        "{manifest}"
    );
    // The same assignment as one conversion of both shards' episodes.
    let once = dir.path().join("once");
    convert(&[&raws[0], &raws[1]], &once, &[]);
    let read = |root: &Path| -> Value {
        let m: Value =
            serde_json::from_str(&std::fs::read_to_string(root.join("manifest.json")).unwrap())
                .unwrap();
        m["frames_per_split"].clone()
    };
    assert_eq!(read(&merged), read(&once));
    assert!(
        rows(&merged) == rows(&once),
        "merged rows differ from one conversion's"
    );
}

#[test]
fn merge_refuses_different_layouts_and_existing_outputs() {
    let dir = scratch();
    let other = dir.path().join("no-horizons");
    convert(&[raw()], &other, &[]);
    let out = run([
        "merge",
        s(base()),
        s(&other),
        "--out",
        s(&dir.path().join("m")),
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("frame layout") && err.contains("no-horizons"),
        "{err}"
    );
    assert!(!dir.path().join("m").exists());
    let fps = dir.path().join("fps10");
    convert(&[raw()], &fps, &["--fps", "10", "--horizons", "3"]);
    let out = run([
        "merge",
        s(base()),
        s(&fps),
        "--out",
        s(&dir.path().join("m")),
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("fps"));
    let out = run(["merge", s(base()), "--out", s(base()), "-q"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn truncated_input_is_converted_up_to_the_damage_with_exit_3() {
    let dir = scratch();
    let raw_copy = dir.path().join("raw");
    copy_dir(raw(), &raw_copy);
    let victim = raw_copy.join("episode-000002.mcap");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out_dir = dir.path().join("ds");
    let out = run(["convert", s(&raw_copy), "--out", s(&out_dir), "-q"]);
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    let damaged = report["damaged_inputs"].as_array().unwrap();
    assert_eq!(damaged.len(), 1);
    assert!(
        damaged[0][0]
            .as_str()
            .unwrap()
            .ends_with("episode-000002.mcap")
    );
    assert!(damaged[0][1]["offset"].as_u64().unwrap() <= bytes.len() as u64 * 2 / 3);
    let frames = report["frames"].as_u64().unwrap();
    assert!(
        frames < (EPISODES * FRAMES) as u64 && frames >= ((EPISODES - 1) * FRAMES) as u64,
        "{frames}"
    );
    assert_eq!(report["counts"]["emitted"], frames);
    let (code, _, text) = check(&out_dir);
    assert_eq!(code, Some(0), "{text}");
}

#[test]
fn a_missing_topic_lists_the_topics_there_are() {
    let dir = scratch();
    let out = run([
        "convert",
        s(&raw().join("episode-000000.mcap")),
        "--out",
        s(&dir.path().join("ds")),
        "--image-topic",
        "/cam/front",
        "-q",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/cam/front"), "{err}");
    for topic in ["/camera/image", "/snake/head_pose", "/snake/joint_states"] {
        assert!(err.contains(topic), "{topic} missing in: {err}");
    }
    assert!(!dir.path().join("ds").exists());
}

/// Every file of a dataset, relative path → bytes.
fn tree_bytes(root: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

#[test]
fn jobs_do_not_change_a_byte_on_many_files_and_on_one_large_file() {
    let dir = scratch();
    // One large recording (its reading runs on its own thread when --jobs > 1) cut into pieces.
    let big = dir.path().join("big");
    run_ok([
        "generate",
        "--out",
        s(&big),
        "--episodes",
        "1",
        "--frames-per-episode",
        "1500",
        "--width",
        "32",
        "--height",
        "32",
        "--seed",
        "9",
        "-q",
    ]);
    for (name, inputs, extra) in [
        ("many", raw().to_owned(), vec!["--horizons", "3"]),
        (
            "one",
            big,
            vec!["--horizons", "2,5", "--episode-seconds", "7"],
        ),
    ] {
        let out = dir.path().join(format!("ds-{name}"));
        let mut trees = Vec::new();
        for jobs in ["1", "2", "3"] {
            let mut flags = extra.clone();
            flags.extend(["--jobs", jobs]);
            convert(&[&inputs], &out, &flags);
            trees.push(tree_bytes(&out));
            std::fs::remove_dir_all(&out).unwrap();
        }
        assert!(trees[0].len() > 5, "{name}: {:?}", trees[0].keys());
        // stats.json (moments and quantiles) is among the files compared.
        assert!(trees[0].contains_key("meta/stats.json"), "{name}");
        for (jobs, tree) in [("2", &trees[1]), ("3", &trees[2])] {
            assert_eq!(
                trees[0].keys().collect::<Vec<_>>(),
                tree.keys().collect::<Vec<_>>()
            );
            for (k, v) in &trees[0] {
                assert!(
                    *v == tree[k],
                    "{name}: {k} differs between --jobs 1 and --jobs {jobs}"
                );
            }
        }
    }
}

#[test]
fn upsampling_with_horizons_holds_frames_instead_of_dropping_them_all() {
    let dir = scratch();
    let out = dir.path().join("ds");
    // Our episodes are 20 fps; a 40 fps grid leaves every other slot to be held.
    let report = convert(&[raw()], &out, &["--fps", "40", "--horizons", "3,20"]);
    let c = &report["counts"];
    let get = |k: &str| c[k].as_u64().unwrap();
    let episodes = EPISODES as u64;
    let frames = episodes * FRAMES as u64;
    assert_eq!(get("frames_in"), frames);
    // Between consecutive frames one slot: FRAMES − 1 held per episode; the last 20 slots have no future.
    assert_eq!(get("held"), episodes * (FRAMES as u64 - 1));
    assert_eq!(get("no_future"), episodes * 20);
    assert_eq!(get("emitted"), episodes * (2 * FRAMES as u64 - 1 - 20));
    let (code, _, text) = check(&out);
    assert_eq!(code, Some(0), "{text}");
    // Held rows repeat the previous frame's provenance time; timestamps follow the 40 fps grid.
    let r = rows(&out);
    assert_eq!(r.len() as u64, get("emitted"));
    let first: Vec<i64> = r
        .iter()
        .filter(|x| x.3 == r[0].3)
        .take(4)
        .map(|x| x.4)
        .collect();
    assert_eq!(first, vec![0, 0, 50_000_000, 50_000_000]);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 6, ..ProptestConfig::default() })]

    /// Every input frame is written once or counted: frames_in = emitted + resampled + no_state + no_future +
    /// in_gap; the rows are unique (uid, sim_time_ns) pairs taken from the input's frame times.
    #[test]
    fn no_frame_is_lost_or_duplicated_except_those_counted(
        horizons in proptest::collection::btree_set(1u32..8, 0..3),
        episode_seconds in proptest::option::of(0.4f64..2.0),
        fps in proptest::option::of(prop_oneof![Just(10u32), Just(20)]),
        cut in proptest::option::of(0.3f64..0.95),
    ) {
        let dir = scratch();
        let raw_copy = dir.path().join("raw");
        copy_dir(raw(), &raw_copy);
        if let Some(c) = cut {
            let victim = raw_copy.join("episode-000001.mcap");
            let bytes = std::fs::read(&victim).unwrap();
            std::fs::write(&victim, &bytes[..(bytes.len() as f64 * c) as usize]).unwrap();
        }
        let h: Vec<String> = horizons.iter().map(u32::to_string).collect();
        let mut args = vec!["convert".to_owned(), s(&raw_copy).to_owned(), "--out".into(),
            s(&dir.path().join("ds")).to_owned(), "-q".into(), "--frame-provenance".into()];
        if !h.is_empty() {
            args.extend(["--horizons".into(), h.join(",")]);
        }
        if let Some(e) = episode_seconds {
            args.extend(["--episode-seconds".into(), e.to_string()]);
        }
        if let Some(f) = fps {
            args.extend(["--fps".into(), f.to_string()]);
        }
        let out = run(&args);
        let code = out.status.code();
        prop_assert!(code == Some(0) || code == Some(3), "{}", String::from_utf8_lossy(&out.stderr));
        let report: Value = serde_json::from_slice(&out.stdout).unwrap();
        let c = &report["counts"];
        let get = |k: &str| c[k].as_u64().unwrap();
        prop_assert_eq!(get("frames_in") + get("held"), get("emitted") + get("resampled") + get("no_state") + get("no_future") + get("in_gap"));
        prop_assert_eq!(get("held"), 0, "our 20 fps episodes have no empty slot at 10 or 20 fps");
        if cut.is_none() {
            prop_assert_eq!(get("frames_in"), (EPISODES * FRAMES) as u64);
        }
        let rows = rows(&dir.path().join("ds"));
        prop_assert_eq!(rows.len() as u64, get("emitted"));
        let unique: BTreeSet<(String, i64)> = rows.iter().map(|r| (r.3.clone(), r.4)).collect();
        prop_assert_eq!(unique.len(), rows.len());
        for r in &rows {
            prop_assert!(r.4 % 50_000_000 == 0 && r.4 < (FRAMES as i64) * 50_000_000, "{:?}", r);
        }
    }
}

#[test]
fn timings_print_each_phase_as_its_span_closes_and_the_stage_totals() {
    let dir = scratch();
    let out = dir.path().join("ds");
    let quiet = run_ok(["convert", s(raw()), "--out", s(&out), "-q"]);
    assert!(
        !String::from_utf8_lossy(&quiet.stderr).contains("time.busy"),
        "no timings unless asked for"
    );
    let out = dir.path().join("timed");
    let timed = run_ok(["--timings", "convert", s(raw()), "--out", s(&out), "-q"]);
    let err = String::from_utf8(timed.stderr).expect("utf-8");
    for phase in ["inputs", "data files", "write files", "quantiles", "meta"] {
        let line = err
            .lines()
            .find(|l| l.contains(&format!("phase{{name=\"{phase}\"}}: close")))
            .unwrap_or_else(|| panic!("no close of phase {phase} in:\n{err}"));
        assert!(line.contains("time.busy="), "{line}");
    }
    for stage in ["read+decompress", "png", "parquet encode+zstd"] {
        assert!(
            err.contains(&format!("stage=\"{stage}\" thread_s=")),
            "stage {stage} missing in:\n{err}"
        );
    }
}
