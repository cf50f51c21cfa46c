//! Fuzz target: arbitrary bytes → `convert`'s whole read path (the fast linear reader, the salvage path it
//! switches to on damage, decoding, the join and the Parquet writer), as `snakefarm convert` runs it. It may
//! fail with an error, never panic; a conversion that succeeds must name every damaged span it read past, and
//! its frames must be image messages `recover` keeps from the same bytes, and every image `recover` keeps must
//! be a frame or a message it counted as undecodable (`recover` keeps a message whose bytes are
//! damaged; `convert` cannot make a frame of it).
//!
//! Built and run by CI's short fuzz run (`.ci/fuzz`, the `fuzz` feature) and, for long runs, by the cargo-fuzz
//! crate in `fuzz/` (see its README).
#![no_main]

use libfuzzer_sys::fuzz_target;
use snakefarm::convert::{ConvertConfig, Profile, TopicMap, convert};
use snakefarm::inspect::{RecoverConfig, recover_file};

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("snakefarm-fuzz-convert-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let input = dir.join("in.mcap");
    std::fs::write(&input, data).expect("write input");
    let cfg = ConvertConfig {
        inputs: vec![input.clone()],
        out: dir.join("ds"),
        profile: Profile::Lerobot,
        topics: TopicMap::snakefarm(),
        fps: None,
        time_source: snakefarm::convert::TimeSource::LogTime,
        tolerance_ms: None,
        horizons: vec![],
        episode_seconds: None,
        validation_fraction: 0.1,
        max_file_bytes: 1 << 30,
        task: String::new(),
        zstd_level: 1,
        image_zstd_level: None,
        frame_provenance: false,
        row_group_bytes: None,
        mapping: None,
    };
    let Ok(report) = convert(&cfg, &|_| {}) else {
        return;
    };
    // Damage is a byte range read past, messages the summary lists that never came, or messages whose bytes
    // did not decode (counted, the first error named by topic and log time): never an empty entry.
    for (path, damage) in &report.damaged_inputs {
        assert!(
            !damage.spans.is_empty()
                || damage.messages_unaccounted > 0
                || damage.messages_undecodable > 0,
            "{path}: damage without a span: {damage:?}"
        );
    }
    let recovered = dir.join("r.mcap");
    let recover = RecoverConfig {
        input,
        output: recovered.clone(),
        zstd_level: 1,
        chunk_size_bytes: 64 * 1024,
    };
    if let Ok(r) = recover_file(&recover) {
        // `recover` and `convert` keep the same messages (one set of salvage rules), so every frame is an image
        // `recover` kept, and every image it kept is a frame or a message `convert` could not decode. (Two
        // copies of a frame at one log time are two images and one frame after the join, so frames are
        // counted as `convert` read them: `frames_in`.)
        let bytes = std::fs::read(&recovered).expect("recover's output reads back");
        let (mut images, mut times) = (0u64, std::collections::BTreeSet::new());
        for m in mcap::MessageStream::new(&bytes).expect("recover's output reads back") {
            let m = m.expect("recover's output reads back");
            if m.channel.topic == "/camera/image" {
                images += 1;
                times.insert(m.log_time);
            }
        }
        let undecodable: u64 = report
            .damaged_inputs
            .iter()
            .map(|(_, d)| d.messages_undecodable)
            .sum();
        let frames = report.counts.frames_in;
        assert!(
            frames <= images && images <= frames + undecodable,
            "recover kept {images} images at {} log times, convert {frames} frames and {undecodable} \
             undecodable messages ({:?})",
            times.len(),
            r.dropped
        );
    }
});
