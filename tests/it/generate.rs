//! `snakefarm generate`: determinism across --jobs and shards, the golden digest, crash safety under SIGKILL
//! and resumption, bad input.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use sha2::Digest as _;

use crate::common::{bin, files, run, run_ok, scratch};

/// A small run: 4 episodes × 30 frames at 64×48, fast enough to repeat in many tests.
const SMALL: &[&str] = &[
    "--episodes",
    "4",
    "--frames-per-episode",
    "30",
    "--width",
    "64",
    "--height",
    "48",
    "--seed",
    "7",
    "-q",
];

fn generate(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(SMALL);
    args.extend_from_slice(extra);
    run(args)
}

fn mcap_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    files(dir)
        .into_iter()
        .filter(|(name, _)| Path::new(name).extension().is_some_and(|e| e == "mcap"))
        .collect()
}

/// sha256 over (topic, log time, payload) of every message of every file, in file order.
fn payload_digest(dir: &Path) -> String {
    let mut hasher = sha2::Sha256::new();
    for (_, bytes) in mcap_files(dir) {
        for message in mcap::MessageStream::new(&bytes).expect("readable MCAP") {
            let message = message.expect("readable message");
            hasher.update(message.channel.topic.as_bytes());
            hasher.update(message.log_time.to_le_bytes());
            hasher.update(&message.data);
        }
    }
    hex::encode(hasher.finalize())
}

#[test]
fn jobs_do_not_change_a_byte() {
    let (a, b) = (scratch(), scratch());
    assert!(generate(a.path(), &["--jobs", "1"]).status.success());
    assert!(generate(b.path(), &["--jobs", "2"]).status.success());
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(
        fa.iter().map(|f| &f.0).collect::<Vec<_>>(),
        [
            "episode-000000.mcap",
            "episode-000001.mcap",
            "episode-000002.mcap",
            "episode-000003.mcap",
            "manifest.json"
        ]
    );
    for ((name, x), (_, y)) in fa.iter().zip(&fb) {
        assert!(x == y, "{name} differs between --jobs 1 and --jobs 2");
    }
}

#[test]
fn shards_union_equals_the_unsharded_run() {
    let (all, s0, s1) = (scratch(), scratch(), scratch());
    assert!(generate(all.path(), &[]).status.success());
    assert!(
        generate(s0.path(), &["--shard-index", "0", "--shard-count", "2"])
            .status
            .success()
    );
    assert!(
        generate(s1.path(), &["--shard-index", "1", "--shard-count", "2"])
            .status
            .success()
    );
    let mut union: BTreeMap<String, Vec<u8>> = mcap_files(s0.path()).into_iter().collect();
    let shard1 = mcap_files(s1.path());
    assert_eq!(
        shard1.iter().map(|f| f.0.as_str()).collect::<Vec<_>>(),
        ["episode-000001.mcap", "episode-000003.mcap"]
    );
    union.extend(shard1);
    let unsharded: BTreeMap<String, Vec<u8>> = mcap_files(all.path()).into_iter().collect();
    assert!(
        union == unsharded,
        "the union of the shards differs from the unsharded run"
    );
}

/// The digest of the message payloads of a fixed small run. It changes whenever the simulation, the renderer
/// or the message encoding changes. To update it deliberately: run this test, check that the change in
/// behaviour is intended, and paste the digest it prints. Last renewed when the simulation moved to portable
/// math (rapier2d's `enhanced-determinism`, `libm` in `sim::portable`): the trajectories are now the same bits on
/// every IEEE 754 machine, so this digest is a promise across machines of one architecture (the rendered
/// pixels go through tiny-skia's SIMD code), not only on the one that wrote it.
const GOLDEN_PAYLOAD_DIGEST: &str =
    "5b2a09c9b7163112cb659eae6d9e1c5789902e321e4a1125b8551af462e7cc35";

#[test]
fn golden_payload_digest() {
    let dir = scratch();
    assert!(generate(dir.path(), &["--jobs", "2"]).status.success());
    let digest = payload_digest(dir.path());
    assert_eq!(
        digest, GOLDEN_PAYLOAD_DIGEST,
        "the payloads of the golden run changed; if intended, update GOLDEN_PAYLOAD_DIGEST"
    );
}

#[test]
fn manifest_lists_every_file_with_size_and_digest() {
    let dir = scratch();
    assert!(generate(dir.path(), &[]).status.success());
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["complete"], true);
    assert_eq!(manifest["episodes"], 4);
    assert_eq!(manifest["frames"], 120);
    assert_eq!(manifest["config"]["seed"], 7);
    let entries = manifest["files"].as_array().unwrap();
    assert_eq!(entries.len(), 4);
    for entry in entries {
        let bytes = std::fs::read(dir.path().join(entry["file"].as_str().unwrap())).unwrap();
        assert_eq!(entry["bytes"], bytes.len());
        assert_eq!(entry["sha256"], hex::encode(sha2::Sha256::digest(&bytes)));
        assert_eq!(entry["frames"], 30);
        // Each file holds 5 messages per frame and the metadata needed to reproduce it.
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let stats = summary.stats.expect("statistics");
        assert_eq!(stats.message_count, 30 * 5);
        assert_eq!(stats.channel_count, 5);
        assert_eq!(stats.metadata_count, 1);
        assert_eq!(stats.message_start_time, 0);
        assert_eq!(stats.message_end_time, 29 * 50_000_000);
    }
}

/// A file under a final name must be complete: its summary reads and it holds every frame.
fn assert_final_files_complete(dir: &Path, frames: u64) {
    for (name, bytes) in mcap_files(dir) {
        let summary = mcap::Summary::read(&bytes)
            .unwrap_or_else(|e| panic!("{name} is not a complete MCAP file: {e}"))
            .unwrap_or_else(|| panic!("{name} has no summary"));
        assert_eq!(summary.stats.unwrap().message_count, frames * 5, "{name}");
    }
}

#[test]
fn sigkill_leaves_only_complete_files_and_a_rerun_finishes_identically() {
    let args = [
        "--episodes",
        "6",
        "--frames-per-episode",
        "400",
        "--seed",
        "3",
        "--jobs",
        "2",
        "-q",
    ];
    let reference = scratch();
    let mut cmd = vec!["generate", "--out", reference.path().to_str().unwrap()];
    cmd.extend_from_slice(&args);
    run_ok(&cmd);

    let dir = scratch();
    let out = dir.path().join("run");
    let mut cmd = vec!["generate", "--out", out.to_str().unwrap()];
    cmd.extend_from_slice(&args);
    // Kill at several moments: before any file, while the first files complete, and later.
    for delay_ms in [150, 600, 1200] {
        let mut child = bin().args(&cmd).spawn().unwrap();
        let started = Instant::now();
        while started.elapsed() < Duration::from_millis(delay_ms) {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        // SIGKILL: no chance to clean up.
        let _ = child.kill();
        child.wait().unwrap();
        assert_final_files_complete(&out, 400);
    }
    run_ok(&cmd);
    assert_eq!(
        files(&out),
        files(reference.path()),
        "a resumed run must end with the same bytes as an uninterrupted one"
    );
}

#[test]
fn refuses_to_mix_configs_in_one_directory() {
    let dir = scratch();
    assert!(generate(dir.path(), &[]).status.success());
    let before = files(dir.path());
    let out = generate(dir.path(), &["--seed", "8"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("different config"), "{stderr}");
    assert_eq!(files(dir.path()), before, "nothing may change");
    // The same config again is a no-op resume.
    assert!(generate(dir.path(), &[]).status.success());
    assert_eq!(files(dir.path()), before);
}

#[test]
fn bad_input_is_a_usage_error_naming_the_problem() {
    let dir = scratch();
    let out_dir = dir.path().join("out");
    let o = out_dir.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--episodes=-3"], "--episodes"),
        (vec!["--seed", "seven"], "--seed"),
        (vec!["--width", "0"], "--width"),
        (vec!["--frames-per-episode", "0"], "--frames-per-episode"),
        (vec!["--shard-index", "2", "--shard-count", "2"], "shard"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["generate", "--out", o];
        args.extend(extra.iter());
        let out = run(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(
            stderr.contains(needle),
            "{extra:?} should mention {needle}: {stderr}"
        );
        assert!(
            !out_dir.join("manifest.json").exists(),
            "{extra:?} wrote a manifest"
        );
    }

    let config = dir.path().join("bad.toml");
    std::fs::write(&config, "episodes = 2\n[sim.snake]\nlegs = 4\n").unwrap();
    let out = run(["generate", "--out", o, "--config", config.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("legs") && stderr.contains("bad.toml"),
        "{stderr}"
    );

    let not_a_dir = dir.path().join("a-file");
    std::fs::write(&not_a_dir, "x").unwrap();
    let out = run(["generate", "--out", not_a_dir.to_str().unwrap(), "-q"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("a-file"), "{stderr}");
}

#[test]
fn config_file_is_layered_under_the_flags() {
    let dir = scratch();
    let config = dir.path().join("farm.toml");
    std::fs::write(
        &config,
        "episodes = 2\nframes_per_episode = 10\n[sim.camera]\nwidth_px = 32\n",
    )
    .unwrap();
    let out = run_ok([
        "generate",
        "--out",
        dir.path().join("o").to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--episodes",
        "3",
        "--print-config",
    ]);
    let resolved: toml::Table = toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
    assert_eq!(resolved["episodes"].as_integer(), Some(3), "the flag wins");
    assert_eq!(resolved["frames_per_episode"].as_integer(), Some(10));
    assert_eq!(resolved["sim"]["camera"]["width_px"].as_integer(), Some(32));
}

/// A full disk: the run fails with a clear error and leaves no file under a final name that is incomplete.
/// Needs a tiny tmpfs, so it runs where mounting is allowed (root, as in CI).
#[test]
fn full_disk_fails_cleanly() {
    let dir = scratch();
    let mnt = dir.path().join("tiny");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = std::process::Command::new("mount")
        .args([
            "-t",
            "tmpfs",
            "-o",
            "size=256k",
            "tmpfs",
            mnt.to_str().unwrap(),
        ])
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("full_disk_fails_cleanly: cannot mount a tmpfs here (not root?); not run");
        return;
    }
    let out = run([
        "generate",
        "--out",
        mnt.to_str().unwrap(),
        "--episodes",
        "4",
        "--frames-per-episode",
        "400",
        "-q",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let leftover = files(&mnt);
    let _ = std::process::Command::new("umount").arg(&mnt).status();
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    for (name, bytes) in leftover {
        assert!(
            name == "manifest.json" || mcap::Summary::read(&bytes).is_ok_and(|s| s.is_some()),
            "{name} is under a final name but incomplete"
        );
        assert!(!name.ends_with(".partial"), "{name} was left behind");
    }
}
