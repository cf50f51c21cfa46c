//! Episodes above the row group bytes (`layout::parquet::ROW_GROUP_BYTES`; lowered here by the hidden
//! `convert --row-group-bytes`): each goes on over several row groups of its one data file, and everything that
//! reads our datasets reads what it reads from the dataset of one row group per episode — `check` passes, the
//! frames, `meta/episodes` (per-episode stats, file and index ranges), `stats.json` and `info.json` are the
//! same, the dataset reader's episodes, streams and shuffle loader give the same rows, `merge` gives the same
//! frames, and so do the `arrow` profile and the mapping path.

use std::path::Path;

use arrow_array::RecordBatch;
use arrow_array::cast::AsArray as _;
use arrow_array::types::Int64Type;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::reader::{FileReader as _, SerializedFileReader};
use snakefarm::convert::Split;
use snakefarm::dataset::{Dataset, LoaderConfig, ShuffleLoader};

use crate::common::{check_passes, data_files, run_ok, scratch};

/// Frames per episode: above the snake converter's 256-row batches, so that a low bound cuts an episode.
const FRAMES: usize = 600;
/// The lowered bound: a row group is closed after its first batch.
const LOW: &str = "4096";

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 paths")
}

fn generate(out: &Path, seed: &str) {
    run_ok([
        "generate",
        "--out",
        s(out),
        "--episodes",
        "2",
        "--frames-per-episode",
        &FRAMES.to_string(),
        "--width",
        "32",
        "--height",
        "32",
        "--seed",
        seed,
        "-q",
    ]);
}

/// Rows per row group of every Parquet data file, in file order.
fn row_groups(root: &Path) -> Vec<Vec<i64>> {
    data_files(root)
        .iter()
        .map(|f| {
            let r = SerializedFileReader::new(std::fs::File::open(f).unwrap()).unwrap();
            r.metadata()
                .row_groups()
                .iter()
                .map(parquet::file::metadata::RowGroupMetaData::num_rows)
                .collect()
        })
        .collect()
}

fn table(path: &Path) -> RecordBatch {
    let r = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(path).unwrap())
        .unwrap()
        .build()
        .unwrap();
    let batches: Vec<RecordBatch> = r.map(Result::unwrap).collect();
    arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap()
}

/// Every frame of the dataset, in dataset order.
fn frames(root: &Path) -> RecordBatch {
    let batches: Vec<RecordBatch> = data_files(root).iter().map(|f| table(f)).collect();
    arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap()
}

fn read(root: &Path, rel: &str) -> Vec<u8> {
    std::fs::read(root.join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn convert(src: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec!["convert", s(src), "--out", s(out), "-q"];
    args.extend_from_slice(extra);
    run_ok(args);
}

#[test]
fn an_episode_above_the_row_group_bytes_spans_row_groups_and_reads_as_one() {
    let dir = scratch();
    let src = dir.path().join("src");
    generate(&src, "4");
    let (one, many) = (dir.path().join("one"), dir.path().join("many"));
    convert(&src, &one, &[]);
    convert(&src, &many, &["--row-group-bytes", LOW]);

    // One row group per episode by default; with the low bound, one per 256-row batch, in the one file.
    assert_eq!(row_groups(&one), vec![vec![FRAMES as i64]; 2]);
    let cut = vec![256, 256, (FRAMES - 512) as i64];
    assert_eq!(row_groups(&many), vec![cut.clone(), cut]);
    check_passes(&many);

    // The same frames, episodes (stats, files, index ranges), statistics and features.
    assert_eq!(frames(&one), frames(&many));
    let episodes = "meta/episodes/chunk-000/file-000.parquet";
    assert_eq!(table(&one.join(episodes)), table(&many.join(episodes)));
    for rel in ["meta/stats.json", "meta/info.json", "meta/tasks.parquet"] {
        assert!(read(&one, rel) == read(&many, rel), "{rel} differs");
    }

    // The dataset reader: each episode whole, the split streamed a row group at a time, the shuffle
    // loader's epoch every row once.
    let (a, b) = (Dataset::open(&one).unwrap(), Dataset::open(&many).unwrap());
    for e in a.episodes() {
        let i = e.episode_index;
        assert_eq!(a.episode(i, &[]).unwrap(), b.episode(i, &[]).unwrap());
    }
    for split in [Split::Train, Split::Validation] {
        let whole: Vec<RecordBatch> = a.stream(split, &[], 10_000).map(Result::unwrap).collect();
        let pieces: Vec<RecordBatch> = b.stream(split, &[], 10_000).map(Result::unwrap).collect();
        assert_eq!(whole.len(), a.split_episodes(split).count());
        assert_eq!(pieces.len(), 3 * whole.len(), "a batch per row group");
        let schema = whole[0].schema();
        assert_eq!(
            arrow_select::concat::concat_batches(&schema, &whole).unwrap(),
            arrow_select::concat::concat_batches(&schema, &pieces).unwrap()
        );
    }
    let cfg = LoaderConfig {
        batch_size: 64,
        buffer_rows: 300,
        seed: 9,
        drop_last: false,
        columns: vec!["index".into()],
    };
    let mut seen: Vec<i64> = ShuffleLoader::new(&b, Split::Train, cfg)
        .unwrap()
        .epoch(0)
        .flat_map(|batch| {
            let batch = batch.unwrap();
            batch
                .column(0)
                .as_primitive::<Int64Type>()
                .values()
                .to_vec()
        })
        .collect();
    seen.sort_unstable();
    let train: Vec<i64> = b
        .split_episodes(Split::Train)
        .flat_map(|e| e.dataset_from_index..e.dataset_to_index)
        .collect();
    assert_eq!(seen, train);

    // The arrow profile reads the row groups one by one.
    let arrow = dir.path().join("arrow");
    convert(
        &src,
        &arrow,
        &["--profile", "arrow", "--row-group-bytes", LOW],
    );
    check_passes(&arrow);
    let c = Dataset::open(&arrow).unwrap();
    for e in a.episodes() {
        let i = e.episode_index;
        assert_eq!(
            a.episode(i, &[]).unwrap().columns(),
            c.episode(i, &[]).unwrap().columns()
        );
    }

    // merge copies the row groups: the same frames as the merge of one row group per episode.
    let other_src = dir.path().join("other-src");
    generate(&other_src, "5");
    let other = dir.path().join("other");
    convert(&other_src, &other, &[]);
    let (m1, m2) = (dir.path().join("m1"), dir.path().join("m2"));
    run_ok(["merge", s(&one), s(&other), "--out", s(&m1), "-q"]);
    run_ok(["merge", s(&many), s(&other), "--out", s(&m2), "-q"]);
    check_passes(&m2);
    assert_eq!(frames(&m1), frames(&m2));
    assert_eq!(table(&m1.join(episodes)), table(&m2.join(episodes)));
    let groups: usize = row_groups(&m2).iter().map(Vec::len).sum();
    assert_eq!(groups, 2 * 3 + 2, "ours cut in three, the other's whole");
}

#[test]
fn a_mapped_recording_above_the_row_group_bytes_spans_row_groups_and_reads_as_one() {
    let arm = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ros2/sensors/arm");
    let mapping = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/mappings/arm.toml");
    let dir = scratch();
    let (one, many) = (dir.path().join("one"), dir.path().join("many"));
    // 50 fps over the 4 s bag: about 200 frames, above the mapping worker's 128-row batches.
    let args = [
        "--mapping",
        s(&mapping),
        "--fps",
        "50",
        "--tolerance-ms",
        "100",
    ];
    convert(&arm, &one, &args);
    let mut low = args.to_vec();
    low.extend(["--row-group-bytes", LOW]);
    convert(&arm, &many, &low);
    let groups = row_groups(&many);
    assert_eq!(row_groups(&one).len(), 1);
    assert_eq!(row_groups(&one)[0].len(), 1);
    assert_eq!(groups.len(), 1);
    assert_eq!(groups[0].len(), 2, "{groups:?}");
    assert_eq!(groups[0][0], 128);
    check_passes(&many);
    assert_eq!(frames(&one), frames(&many));
    let episodes = "meta/episodes/chunk-000/file-000.parquet";
    assert_eq!(table(&one.join(episodes)), table(&many.join(episodes)));
    assert!(read(&one, "meta/stats.json") == read(&many, "meta/stats.json"));
}
