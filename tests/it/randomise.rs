//! `snakefarm generate` with domain randomisation and more cameras: byte-identical across --jobs and shards,
//! every drawn value in the episode metadata (and shown by `inspect`), episodes that differ, extra camera
//! topics, `--print-config` and the contact sheet.

use std::collections::BTreeMap;
use std::path::Path;

use snakefarm::schema::drawn;

use crate::common::{files, run_ok, scratch};

/// 4 episodes × 12 frames at 64×48, every group on, three cameras, per-frame jitter.
const RANDOMISED: &[&str] = &[
    "--episodes",
    "4",
    "--frames-per-episode",
    "12",
    "--width",
    "64",
    "--height",
    "48",
    "--seed",
    "5",
    "--randomise",
    "all",
    "--cameras",
    "overhead,oblique,head",
    "--camera-jitter-px",
    "0.4",
    "-q",
];

fn generate(out: &Path, extra: &[&str]) {
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(RANDOMISED);
    args.extend_from_slice(extra);
    run_ok(args);
}

fn mcap_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    files(dir)
        .into_iter()
        .filter(|(name, _)| Path::new(name).extension().is_some_and(|e| e == "mcap"))
        .collect()
}

/// The `snakefarm.episode` metadata record of a file.
fn episode_metadata(bytes: &[u8]) -> BTreeMap<String, String> {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "snakefarm.episode")
        .expect("an episode record");
    mcap::read::metadata(bytes, index).unwrap().metadata
}

#[test]
fn randomised_runs_are_byte_identical_across_jobs_and_shards() {
    let (one, two, s0, s1) = (scratch(), scratch(), scratch(), scratch());
    generate(one.path(), &["--jobs", "1"]);
    generate(two.path(), &["--jobs", "2"]);
    assert!(
        files(one.path()) == files(two.path()),
        "--jobs 1 and --jobs 2 differ"
    );
    generate(s0.path(), &["--shard-index", "0", "--shard-count", "2"]);
    generate(s1.path(), &["--shard-index", "1", "--shard-count", "2"]);
    let mut union = mcap_files(s0.path());
    union.extend(mcap_files(s1.path()));
    assert_eq!(union.len(), 4);
    assert!(
        union == mcap_files(one.path()),
        "the shards' union differs from the unsharded run"
    );
}

#[test]
fn every_drawn_value_is_recorded_and_episodes_differ() {
    let dir = scratch();
    generate(dir.path(), &[]);
    let mut drawn_sets = Vec::new();
    for (name, bytes) in mcap_files(dir.path()) {
        let metadata = episode_metadata(&bytes);
        let drawn: BTreeMap<&String, &String> = metadata
            .iter()
            .filter(|(k, _)| k.starts_with(drawn::PREFIX))
            .collect();
        for (key, value) in &drawn {
            let ty = drawn::value_type(key).unwrap_or_else(|| panic!("{name}: unknown key {key}"));
            assert!(ty.parses(value), "{name}: {key} = {value} is not {ty:?}");
        }
        for key in [
            "rand.appearance.texture",
            "rand.appearance.colour_temperature_k",
            "rand.appearance.noise_std",
            "rand.camera.overhead.height_m",
            "rand.camera.oblique.pitch_rad",
            "rand.camera.head.fov_rad",
            "rand.scene.distractor_count",
            "rand.physics.friction_tangential_n_s_per_m",
            "rand.physics.friction_normal_n_s_per_m",
            "rand.physics.link_mass_kg",
            "rand.physics.joint_stiffness_per_s2",
            "rand.physics.joint_damping_per_s",
        ] {
            assert!(drawn.contains_key(&key.to_owned()), "{name}: no {key}");
        }
        let count: usize = drawn[&"rand.scene.distractor_count".to_owned()]
            .parse()
            .unwrap();
        assert!((1..=4).contains(&count), "{count}");
        assert!(drawn.contains_key(&format!("rand.scene.distractor.{}.kind", count - 1)));
        assert!(!drawn.contains_key(&format!("rand.scene.distractor.{count}.kind")));
        // Three cameras, each its own topic with the same schema.
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let mut topics: Vec<(&str, &str)> = summary
            .channels
            .values()
            .filter(|c| c.topic.starts_with("/camera/"))
            .map(|c| {
                (
                    c.topic.as_str(),
                    c.schema.as_ref().map_or("", |s| s.name.as_str()),
                )
            })
            .collect();
        topics.sort_unstable();
        assert_eq!(
            topics,
            [
                ("/camera/head/image", "foxglove.RawImage"),
                ("/camera/image", "foxglove.RawImage"),
                ("/camera/oblique/image", "foxglove.RawImage"),
            ]
        );
        assert_eq!(summary.stats.unwrap().message_count, 12 * 7);
        drawn_sets.push(
            drawn
                .into_iter()
                .filter(|(k, _)| !k.ends_with("_seed"))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect::<BTreeMap<_, _>>(),
        );
    }
    for (i, a) in drawn_sets.iter().enumerate() {
        for b in &drawn_sets[..i] {
            for key in [
                "rand.appearance.floor_r",
                "rand.camera.overhead.x_m",
                "rand.physics.link_mass_kg",
            ] {
                assert_ne!(a[key], b[key], "two episodes drew the same {key}");
            }
        }
    }
}

#[test]
fn inspect_shows_the_drawn_values() {
    let dir = scratch();
    generate(dir.path(), &["--episodes", "1"]);
    let file = dir.path().join("episode-000000.mcap");
    let out = run_ok(["inspect", file.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("drawn:"), "{text}");
    assert!(text.contains("rand.physics.link_mass_kg = "), "{text}");
    let out = run_ok(["inspect", "--json", file.to_str().unwrap()]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let report = if json.is_array() { &json[0] } else { &json };
    let drawn = &report["episode"]["drawn"];
    let mass: f64 = drawn["rand.physics.link_mass_kg"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        (0.8 * 7.5 / 9.0..=1.25 * 7.5 / 9.0).contains(&mass),
        "{mass}"
    );
}

#[test]
fn without_randomisation_nothing_new_is_written() {
    let dir = scratch();
    run_ok([
        "generate",
        "--out",
        dir.path().to_str().unwrap(),
        "--episodes",
        "1",
        "--frames-per-episode",
        "2",
        "-q",
    ]);
    let bytes = &mcap_files(dir.path())["episode-000000.mcap"];
    let metadata = episode_metadata(bytes);
    assert!(metadata.keys().all(|k| !k.starts_with(drawn::PREFIX)));
    let config: serde_json::Value = serde_json::from_str(&metadata["config"]).unwrap();
    assert!(config.get("randomisation").is_none() && config.get("cameras").is_none());
}

#[test]
fn print_config_shows_every_range_and_the_cameras() {
    let dir = scratch();
    let out = run_ok([
        "generate",
        "--print-config",
        "--randomise",
        "physics,scene",
        "--distractors",
        "2..5",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    let resolved: toml::Table = toml::from_str(&text).unwrap();
    let r = &resolved["randomisation"];
    assert_eq!(r["physics"]["enabled"].as_bool(), Some(true));
    assert_eq!(r["appearance"]["enabled"].as_bool(), Some(false));
    assert_eq!(r["scene"]["count"].as_array().unwrap().len(), 2);
    assert_eq!(r["scene"]["count"][1].as_integer(), Some(5));
    assert!(r["camera"]["fov_scale"].is_array());
    assert_eq!(resolved["cameras"][0]["name"].as_str(), Some("overhead"));
    // The printed config is a valid --config file.
    let path = dir.path().join("printed.toml");
    std::fs::write(&path, text.as_bytes()).unwrap();
    let again = run_ok([
        "generate",
        "--print-config",
        "--config",
        path.to_str().unwrap(),
    ]);
    assert_eq!(String::from_utf8_lossy(&again.stdout), text);
}

#[test]
fn contact_sheet_is_a_grid_of_sixteen_different_first_frames() {
    let dir = scratch();
    let sheet = dir.path().join("sheet.png");
    run_ok([
        "generate",
        "--preset",
        "randomised",
        "--width",
        "64",
        "--height",
        "64",
        "--contact-sheet",
        sheet.to_str().unwrap(),
        "-q",
    ]);
    let image = image::open(&sheet).unwrap().to_rgb8();
    // 4 × 4 cells of 64 px with 6 px gaps around.
    assert_eq!(image.dimensions(), (4 * 64 + 5 * 6, 4 * 64 + 5 * 6));
    let cell = |i: u32| -> Vec<u8> {
        let (x0, y0) = (6 + (i % 4) * 70, 6 + (i / 4) * 70);
        (0..64)
            .flat_map(|y| (0..64).map(move |x| (x0 + x, y0 + y)))
            .flat_map(|(x, y)| image.get_pixel(x, y).0)
            .collect()
    };
    let cells: Vec<Vec<u8>> = (0..16).map(cell).collect();
    for (i, a) in cells.iter().enumerate() {
        for b in &cells[..i] {
            assert_ne!(a, b, "two cells are the same image");
        }
    }
    // Nothing but the sheet was written.
    assert_eq!(files(dir.path()).len(), 1);
}

/// The head camera looking along the body: a link just past its near plane projects far below the image.
/// tiny-skia used to be handed that as a path collapsed onto one line and warned on stderr (even with `-q`);
/// such a link is now left out of the path, which changes no pixel.
#[test]
fn the_head_camera_renders_without_a_renderer_warning() {
    let dir = scratch();
    let out = crate::common::run([
        "-q",
        "generate",
        "--out",
        dir.path().join("runs").to_str().unwrap(),
        "--preset",
        "randomised",
        "--episodes",
        "2",
        "--frames-per-episode",
        "40",
        "--width",
        "32",
        "--height",
        "32",
        "--cameras",
        "overhead,head",
    ]);
    assert_eq!(out.status.code(), Some(0));
    assert_eq!(
        String::from_utf8_lossy(&out.stderr),
        "",
        "nothing on stderr"
    );
}

/// (compression, count) of the chunks of a file, from its summary.
fn chunk_compressions(bytes: &[u8]) -> BTreeMap<String, usize> {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let mut out = BTreeMap::new();
    for chunk in &summary.chunk_indexes {
        *out.entry(chunk.compression.clone()).or_insert(0) += 1;
    }
    out
}

#[test]
fn noisy_episodes_store_their_chunks_uncompressed_and_read_back_whole() {
    let (noisy, quiet) = (scratch(), scratch());
    let config = quiet.path().join("quiet.toml");
    std::fs::write(
        &config,
        "[randomisation.appearance]\nnoise_std = [0.0, 0.0]\n",
    )
    .unwrap();
    let noise = noisy.path().join("noise.toml");
    std::fs::write(
        &noise,
        "[randomisation.appearance]\nnoise_std = [3.0, 4.0]\n",
    )
    .unwrap();
    let common = [
        "--episodes",
        "2",
        "--frames-per-episode",
        "40",
        "--preset",
        "randomised",
        "-q",
    ];
    for (dir, toml) in [(&noisy, &noise), (&quiet, &config)] {
        let out = dir.path().join("run");
        let mut args = vec!["generate", "--out", out.to_str().unwrap()];
        args.extend_from_slice(&common);
        args.extend_from_slice(&["--config", toml.to_str().unwrap()]);
        run_ok(args);
    }
    for (name, bytes) in mcap_files(&noisy.path().join("run")) {
        let compressions = chunk_compressions(&bytes);
        assert_eq!(compressions.keys().collect::<Vec<_>>(), [""], "{name}");
        // Every message is there and every frame whole (the reader checks the chunk CRCs).
        let images: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.topic == "/camera/image")
            .collect();
        assert_eq!(images.len(), 40, "{name}");
        assert!(images.iter().all(|m| m.data.len() > 128 * 128 * 3));
    }
    for (name, bytes) in mcap_files(&quiet.path().join("run")) {
        let compressions = chunk_compressions(&bytes);
        assert_eq!(compressions.keys().collect::<Vec<_>>(), ["zstd"], "{name}");
    }
    run_ok([
        "inspect",
        "--scan",
        noisy
            .path()
            .join("run/episode-000000.mcap")
            .to_str()
            .unwrap(),
    ]);
}
