//! The dataset reader on real datasets: `generate` → `convert` (each profile) through the binary → `Dataset`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proptest::prelude::*;
use prost::Message as _;
use snakefarm::convert::Split;
use snakefarm::dataset::{
    Dataset, DatasetError, ImageScale, LoaderConfig, OrderedIter, ShuffleLoader, TensorSpec,
    int64_column, prefetch,
};
use snakefarm::layout::columns as cols;
use snakefarm::schema::messages::RawImage;
use snakefarm::schema::topics::{EPISODE_METADATA_NAME, Topic, metadata_keys};

use crate::common::{copy_dir, run_ok, scratch};

const EPISODES: usize = 6;
const FRAMES: usize = 40;

struct Fixture {
    _dir: tempfile::TempDir,
    src: PathBuf,
    out: PathBuf,
}

/// One generated run (6 episodes × 40 frames, 64×64 RawImage) converted into every profile, shared by the tests.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = scratch();
        let src = dir.path().join("src");
        let frames = FRAMES.to_string();
        let episodes = EPISODES.to_string();
        run_ok([
            "generate",
            "--out",
            src.to_str().unwrap(),
            "--episodes",
            &episodes,
            "--frames-per-episode",
            &frames,
            "--width",
            "64",
            "--height",
            "64",
            "--seed",
            "3",
            "-q",
        ]);
        let out = dir.path().join("out");
        for profile in ["lerobot", "hf", "arrow"] {
            run_ok([
                "convert",
                src.to_str().unwrap(),
                "--out",
                out.join(profile).to_str().unwrap(),
                "--profile",
                profile,
                "--validation-fraction",
                "0.3",
                "--frame-provenance",
                "-q",
            ]);
        }
        Fixture {
            src,
            out,
            _dir: dir,
        }
    })
}

fn open(profile: &str) -> Dataset {
    Dataset::open(fixture().out.join(profile)).expect("the converted dataset opens")
}

fn manifest_frames(profile: &str) -> BTreeMap<String, u64> {
    let text = std::fs::read_to_string(fixture().out.join(profile).join("manifest.json")).unwrap();
    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
    serde_json::from_value(m["frames_per_split"].clone()).unwrap()
}

#[test]
fn every_profile_opens_with_the_same_episode_table() {
    let lerobot = open("lerobot");
    assert_eq!(lerobot.profile(), snakefarm::convert::Profile::Lerobot);
    assert_eq!(lerobot.fps(), Some(20));
    assert_eq!(lerobot.episodes().len(), EPISODES);
    assert_eq!(lerobot.info().features[cols::IMAGE].shape, vec![64, 64, 3]);
    assert!(lerobot.stats().unwrap().0.contains_key(cols::ACTION));
    for profile in ["lerobot", "hf", "arrow"] {
        let ds = open(profile);
        // The same episodes; only the data file names differ (hf names files by split).
        let key = |d: &Dataset| -> Vec<_> {
            d.episodes()
                .iter()
                .map(|e| {
                    (
                        e.episode_index,
                        e.length,
                        e.split,
                        e.episode_uid.clone(),
                        e.dataset_from_index,
                        e.dataset_to_index,
                    )
                })
                .collect()
        };
        assert_eq!(key(&ds), key(&lerobot), "{profile}");
        assert!(ds.episodes().iter().all(|e| !e.episode_uid.is_empty()));
        assert_eq!(ds.fps(), Some(20), "{profile}");
        let frames = manifest_frames(profile);
        for split in Split::ALL {
            let table: u64 = ds.split_episodes(split).map(|e| e.length).sum();
            assert_eq!(ds.split_rows(split), table);
            assert_eq!(
                frames.get(split.as_str()).copied().unwrap_or(0),
                table,
                "{profile} {split:?}"
            );
            // The rows the data files of the split really hold.
            let streamed: usize = ds
                .stream(split, &[cols::INDEX], 17)
                .map(|b| b.unwrap().num_rows())
                .sum();
            assert_eq!(streamed as u64, table, "{profile} {split:?}");
            let files: u64 = ds
                .files()
                .iter()
                .filter(|f| f.split == split)
                .map(|f| f.rows)
                .sum();
            assert_eq!(files, table);
        }
        assert!(ds.split_rows(Split::Validation) > 0 && ds.split_rows(Split::Train) > 0);
    }
    assert!(open("hf").stats().is_none());
    assert_eq!(
        open("arrow").files()[0].format,
        snakefarm::dataset::Format::ArrowIpc
    );
}

#[test]
fn stream_projects_columns_in_the_order_asked() {
    let ds = open("lerobot");
    let batches: Vec<_> = ds
        .stream(Split::Train, &[cols::FRAME_INDEX, cols::HEAD_POSE], 1000)
        .collect::<Result<_, _>>()
        .unwrap();
    let names: Vec<String> = batches[0]
        .schema()
        .fields()
        .iter()
        .map(|f| f.name().clone())
        .collect();
    assert_eq!(names, [cols::FRAME_INDEX, cols::HEAD_POSE]);
    let err = ds
        .stream(Split::Train, &["nope"], 10)
        .next()
        .unwrap()
        .unwrap_err();
    assert!(
        matches!(err, DatasetError::MissingColumn { ref column, .. } if column == "nope"),
        "{err}"
    );
}

#[test]
fn an_episode_is_its_rows_in_frame_order() {
    for profile in ["lerobot", "hf", "arrow"] {
        let ds = open(profile);
        for e in ds.episodes() {
            let b = ds
                .episode(
                    e.episode_index,
                    &[
                        cols::EPISODE_INDEX,
                        cols::FRAME_INDEX,
                        cols::INDEX,
                        cols::EPISODE_UID,
                    ],
                )
                .unwrap();
            assert_eq!(b.num_rows() as u64, e.length);
            assert!(
                int64_column(&b, cols::EPISODE_INDEX)
                    .unwrap()
                    .iter()
                    .all(|&i| i == e.episode_index)
            );
            let frames = int64_column(&b, cols::FRAME_INDEX).unwrap();
            assert_eq!(
                frames,
                (0..e.length as i64).collect::<Vec<_>>(),
                "{profile}"
            );
            let index = int64_column(&b, cols::INDEX).unwrap();
            assert_eq!(
                index,
                (e.dataset_from_index..e.dataset_to_index).collect::<Vec<_>>()
            );
        }
        assert!(matches!(
            ds.episode(99, &[]),
            Err(DatasetError::NoSuchEpisode {
                episode_index: 99,
                count: EPISODES
            })
        ));
    }
}

/// The source frame of an episode: its MCAP file (by the uid in the metadata), the RawImage at `frame`.
fn source_frame(episode_uid: &str, frame: usize) -> RawImage {
    for entry in std::fs::read_dir(&fixture().src).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "mcap") {
            continue;
        }
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let uid = summary
            .metadata_indexes
            .iter()
            .filter(|m| m.name == EPISODE_METADATA_NAME)
            .map(|m| mcap::read::metadata(&bytes, m).unwrap())
            .find_map(|m| m.metadata.get(metadata_keys::EPISODE_UID).cloned());
        if uid.as_deref() != Some(episode_uid) {
            continue;
        }
        let msg = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.topic == Topic::Camera.name())
            .nth(frame)
            .unwrap();
        return RawImage::decode(&*msg.data).unwrap();
    }
    panic!("no MCAP file has episode uid {episode_uid}");
}

#[test]
fn images_decode_to_the_source_frame() {
    let ds = open("lerobot");
    let e = ds.split_episodes(Split::Validation).next().unwrap().clone();
    let spec = TensorSpec {
        image: Some(ImageScale::Full),
        image_column: None,
        floats: vec![
            cols::HEAD_POSE.into(),
            cols::LINK_POSES.into(),
            cols::ACTION.into(),
        ],
    };
    let b = ds.episode(e.episode_index, &spec.columns()).unwrap();
    let t = spec.tensors(&b).unwrap();
    let images = t.images.as_ref().unwrap();
    assert_eq!(images.shape(), &[e.length as usize, 3, 64, 64]);
    assert_eq!(t.floats[cols::HEAD_POSE].shape(), &[e.length as usize, 3]);
    assert_eq!(t.floats[cols::LINK_POSES].shape()[0], e.length as usize);
    assert_eq!(t.floats[cols::ACTION].shape(), &[e.length as usize, 8]);
    let frame = 7;
    let raw = source_frame(&e.episode_uid, frame);
    assert_eq!(
        (raw.width, raw.height, raw.encoding.as_str()),
        (64, 64, "rgb8")
    );
    let mut max_err = 0f32;
    for y in 0..64 {
        for x in 0..64 {
            for c in 0..3 {
                let want = f32::from(raw.data[y * raw.step as usize + 3 * x + c]) / 255.0;
                max_err = max_err.max((images[[frame, c, y, x]] - want).abs());
            }
        }
    }
    assert!(
        max_err <= 0.0,
        "PNG is lossless: the frame must match the RawImage"
    );
    // 2×2 area average of the same frame.
    let half = TensorSpec {
        image: Some(ImageScale::Half),
        image_column: None,
        floats: vec![],
    }
    .tensors(&b)
    .unwrap();
    let half = half.images.unwrap();
    assert_eq!(half.shape(), &[e.length as usize, 3, 32, 32]);
    let px = |x: usize, y: usize| f32::from(raw.data[y * raw.step as usize + 3 * x + 1]);
    let want = (px(20, 10) + px(21, 10) + px(20, 11) + px(21, 11)) / (4.0 * 255.0);
    assert!((half[[frame, 1, 5, 10]] - want).abs() < 1e-6);
}

fn epoch_indices(
    ds: &Dataset,
    batch_size: usize,
    buffer_rows: usize,
    seed: u64,
    epoch: u64,
    drop_last: bool,
) -> Vec<Vec<i64>> {
    let loader = ShuffleLoader::new(
        ds,
        Split::Train,
        LoaderConfig {
            batch_size,
            buffer_rows,
            seed,
            drop_last,
            columns: vec![cols::INDEX.into()],
        },
    )
    .unwrap();
    let out: Vec<Vec<i64>> = loader
        .epoch(epoch)
        .map(|b| int64_column(&b.unwrap(), cols::INDEX).unwrap())
        .collect();
    assert_eq!(out.len(), loader.batches_per_epoch());
    out
}

fn train_index(ds: &Dataset) -> BTreeSet<i64> {
    ds.split_episodes(Split::Train)
        .flat_map(|e| e.dataset_from_index..e.dataset_to_index)
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
    #[test]
    fn shuffle_yields_every_row_once_per_epoch(
        batch_size in 1usize..100,
        buffer_rows in 1usize..300,
        seed in any::<u64>(),
        epoch in 0u64..4,
    ) {
        let ds = open("lerobot");
        let batches = epoch_indices(&ds, batch_size, buffer_rows, seed, epoch, false);
        prop_assert!(batches[..batches.len() - 1].iter().all(|b| b.len() == batch_size));
        let all: Vec<i64> = batches.concat();
        let set: BTreeSet<i64> = all.iter().copied().collect();
        prop_assert_eq!(all.len(), set.len(), "no row twice");
        prop_assert_eq!(set, train_index(&ds));
        let dropped = epoch_indices(&ds, batch_size, buffer_rows, seed, epoch, true);
        prop_assert!(dropped.iter().all(|b| b.len() == batch_size));
        prop_assert_eq!(dropped.len(), ds.split_rows(Split::Train) as usize / batch_size);
    }
}

#[test]
fn shuffle_is_deterministic_for_a_seed_and_reshuffles_per_epoch() {
    for profile in ["lerobot", "arrow"] {
        let ds = open(profile);
        let a = epoch_indices(&ds, 32, 100, 5, 0, false);
        assert_eq!(a, epoch_indices(&ds, 32, 100, 5, 0, false));
        assert_ne!(
            a,
            epoch_indices(&ds, 32, 100, 5, 1, false),
            "epoch 1 is another order"
        );
        assert_ne!(
            a,
            epoch_indices(&ds, 32, 100, 6, 0, false),
            "another seed, another order"
        );
        // Mixed: the first batch draws from more than one episode.
        let first = &ds.episodes()[0];
        assert!(
            a[0].iter()
                .any(|&i| i < first.dataset_from_index || i >= first.dataset_to_index)
        );
    }
    // The same order whatever the profile (same episodes, same rows).
    assert_eq!(
        epoch_indices(&open("lerobot"), 32, 100, 5, 2, false),
        epoch_indices(&open("hf"), 32, 100, 5, 2, false)
    );
}

#[test]
fn ordered_batches_cover_the_split_in_order_and_prefetch_changes_nothing() {
    let ds = open("arrow");
    let spec = TensorSpec {
        image: Some(ImageScale::Half),
        image_column: None,
        floats: vec![cols::ACTION.into()],
    };
    let columns = spec.columns();
    let batches: Vec<_> = OrderedIter::new(&ds, Split::Validation, &columns, 25, false)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let n = ds.split_rows(Split::Validation) as usize;
    assert_eq!(batches.len(), n.div_ceil(25));
    assert!(
        batches[..batches.len() - 1]
            .iter()
            .all(|b| b.num_rows() == 25)
    );
    let index: Vec<i64> = batches
        .iter()
        .flat_map(|b| int64_column(b, cols::INDEX).unwrap())
        .collect();
    let want: Vec<i64> = ds
        .split_episodes(Split::Validation)
        .flat_map(|e| e.dataset_from_index..e.dataset_to_index)
        .collect();
    assert_eq!(index, want);

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let direct: Vec<_> = batches
        .iter()
        .map(|b| pool.install(|| spec.tensors(b)).unwrap())
        .collect();
    let it = OrderedIter::new(&ds, Split::Validation, &columns, 25, false).unwrap();
    let spec2 = spec.clone();
    let fetched: Vec<_> = prefetch(it.map(move |b| b.and_then(|b| spec2.tensors(&b))), &pool)
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(fetched, direct);
    assert_eq!(direct[0].images.as_ref().unwrap().shape(), &[25, 3, 32, 32]);
}

#[test]
fn broken_datasets_are_refused_with_the_file() {
    let dir = scratch();
    let err = Dataset::open(dir.path()).unwrap_err();
    assert!(matches!(err, DatasetError::UnknownLayout { .. }), "{err}");

    let broken = |name: &str, damage: &dyn Fn(&Path)| -> String {
        let root = dir.path().join(name);
        copy_dir(&fixture().out.join("lerobot"), &root);
        damage(&root);
        format!(
            "{:#}",
            anyhow::Error::from(Dataset::open(&root).unwrap_err())
        )
    };
    let e = broken("info", &|r| {
        std::fs::write(r.join("meta/info.json"), "{").unwrap();
    });
    assert!(e.contains("meta/info.json"), "{e}");
    let e = broken("missing", &|r| {
        std::fs::remove_file(r.join("data/chunk-000/file-001.parquet")).unwrap();
    });
    assert!(
        e.contains("data/chunk-000/file-001.parquet") && e.contains("episode"),
        "{e}"
    );
    let e = broken("truncated", &|r| {
        let p = r.join("data/chunk-000/file-000.parquet");
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    });
    assert!(e.contains("file-000.parquet"), "{e}");
    let e = broken("stats", &|r| {
        std::fs::write(
            r.join("meta/stats.json"),
            r#"{"action": {"mean": [1], "count": [3]}}"#,
        )
        .unwrap();
    });
    assert!(
        e.contains("stats.json") && e.contains("`action`") && e.contains("`max`"),
        "{e}"
    );
}
