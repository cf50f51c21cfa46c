//! Fuzz target: arbitrary bytes → the read path of all four verbs (inspect, doctor, cat, recover). None may
//! panic; recover must always write a file that reads back as written (a `Verify` error is a bug).
#![no_main]

use libfuzzer_sys::fuzz_target;
use snakefarm::inspect::{
    CatConfig, DoctorConfig, InspectConfig, InspectError, RecoverConfig, cat_file, doctor_file, inspect_file,
    recover_file,
};

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("snakefarm-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let input = dir.join("in.mcap");
    let output = dir.join("out.mcap");
    std::fs::write(&input, data).expect("write input");
    let _ = inspect_file(&input, &InspectConfig::default());
    let _ = inspect_file(&input, &InspectConfig { force_scan: true });
    let _ = doctor_file(&input, &DoctorConfig::default());
    let _ = cat_file(&input, &CatConfig::default(), &mut std::io::sink());
    let _ = std::fs::remove_file(&output);
    let config = RecoverConfig {
        input: input.clone(),
        output: output.clone(),
        zstd_level: 1,
        chunk_size_bytes: 64 * 1024,
    };
    match recover_file(&config) {
        Ok(report) => assert_eq!(report.verified, report.kept),
        Err(e @ InspectError::Verify { .. }) => panic!("recover wrote an output that does not read back: {e}"),
        Err(_) => {}
    }
});
